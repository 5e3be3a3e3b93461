"""``--set``: one override language for ``train``, ``sweep`` and ``submit``, checked before
Ray starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from cast_rllib.cli import main
from cast_rllib.tune import SweepConfigError, load_sweep

SMOKE = str(Path(__file__).resolve().parents[1] / "tune_configs" / "smoke.yaml")


def test_sweep_set_items_apply_over_the_file_and_the_json_form() -> None:
    sweep = load_sweep(SMOKE, {"iterations": 9, "name": "json"},
                       ["iterations=7", "grid.seed=[4]", "redistribution.fit_every=3",
                        "ppo.hidden=[32,32]"])
    assert (sweep.name, sweep.iterations) == ("json", 7)  # --set after --override
    assert {t["seed"] for t in sweep.trials()} == {4}
    assert sweep.redistribution["fit_every"] == 3 and sweep.ppo["hidden"] == [32, 32]
    assert "--set iterations=7" in sweep.source


@pytest.mark.parametrize("item, messages", [
    ("ppo.lr_pi=1", ["--set ppo.lr_pi=1", "unknown PPO setting(s) ['lr_pi']"]),
    ("ppo.lr=fast", ["--set ppo.lr=fast", "setting 'lr' must be a number"]),
    ("colour.red=1", ["--set 'colour.red=1'", "unknown key 'colour'"]),
    ("ppo.lr", ["expected KEY[.KEY...]=VALUE"]),
    ("redistribution.decomposer.batchsize=8", ["unknown CASTConfig key(s) ['batchsize']"]),
    ("grid.seeds=[1]", ["unknown grid axis/axes ['seeds']"]),
])
def test_sweep_and_submit_refuse_bad_set_items_before_ray_starts(item, messages, capsys,
                                                                  monkeypatch, tmp_path) -> None:
    from cast_rllib import ray_session

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray was started for a bad --set")

    monkeypatch.setattr(ray_session, "ensure_ray", no_ray)
    for command in (["sweep", SMOKE, "--storage", str(tmp_path / "runs")],
                    ["submit", SMOKE, "--address", "http://127.0.0.1:9",
                     "--mlflow-uri", "http://127.0.0.1:9"]):
        assert main([*command, "--set", item]) == 2, (command, item)
        err = capsys.readouterr().err
        for message in messages:
            assert message in err, (command, message, err)
    assert not (tmp_path / "runs").exists()


def test_train_set_keeps_its_sections_only_form() -> None:
    from cast_rllib.tune.train_config import load_train_sections

    sections, source = load_train_sections(None, ["ppo.lr=0.001"])
    assert sections == {"ppo": {"lr": 0.001}} and source == "--set ppo.lr=0.001"
    for item, message in (("iterations=3", "expected SECTION.KEY=VALUE"),
                          ("grid.seed=[1]", "unknown section 'grid'")):
        with pytest.raises(SweepConfigError, match=message.replace("[", r"\[")):
            load_train_sections(None, [item])
