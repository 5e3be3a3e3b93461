"""The ``cast-rllib`` command line."""

from __future__ import annotations

import json
from pathlib import Path

from cast_rllib.cli import main


def test_demo_json(capsys) -> None:
    assert main(["demo", "--episodes", "5", "--output", "json", "--n-predators", "6"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 5 and out["n_predators"] == 6
    assert out["env_steps_per_second"] > 0


def test_demo_bad_input(capsys) -> None:
    assert main(["demo", "--n-predators", "0"]) == 2
    assert "n_predators must be an integer >= 1" in capsys.readouterr().err


def test_train_json_checkpoint_and_resume(tmp_path, monkeypatch, capsys) -> None:
    """Two iterations with checkpoints, then --resume to four: one JSON row per iteration."""
    import cast_rllib.training as training
    from rllib_helpers import TINY_PPO

    real = training.build_config
    monkeypatch.setattr(training, "build_config", lambda *a, **k: real(
        *a, ppo={**TINY_PPO, "evaluation_interval": 1, "evaluation_episodes": 2},
        redistribution={"warmup_episodes": 8, "fit_every": 1, "trans_steps": 2, "inv_steps": 2,
                        "decomposer": {"batch_size": 16}}, **k))
    ckpt = str(tmp_path / "run")
    common = ["train", "--method", "cast", "--checkpoint-dir", ckpt, "--checkpoint-every", "1",
              "--output", "json"]
    assert main(common + ["--iterations", "2"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    assert rows[-1]["decomposition/loss_trans"] is not None
    assert main(common + ["--iterations", "2"]) == 2  # refuses to overwrite without --resume
    assert "already holds a checkpoint" in capsys.readouterr().err
    state = (tmp_path / "run" / training.STATE_FILE).read_text()
    assert main(common + ["--iterations", "4", "--resume", "--variant", "linear", "--seed",
                          "5"]) == 2
    err = capsys.readouterr().err
    assert "--variant 'linear' (checkpoint: 'nonlinear')" in err and "--seed 5" in err
    assert (tmp_path / "run" / training.STATE_FILE).read_text() == state  # left untouched
    assert main(common + ["--iterations", "4", "--resume"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["iteration"] for r in rows] == [3, 4]
    assert main(["train", "--resume", "--checkpoint-dir", str(tmp_path / "none")]) == 2


def test_train_a_baseline_and_bad_flags(monkeypatch, capsys) -> None:
    import cast_rllib.training as training
    from rllib_helpers import TINY_PPO

    real = training.build_config
    monkeypatch.setattr(training, "build_config", lambda *a, **k: real(
        *a, ppo={**TINY_PPO, "evaluation_interval": 1, "evaluation_episodes": 2},
        baselines={"qmix": {"batch_episodes": 8, "learning_starts_episodes": 8}}, **k))
    code = main(["train", "--method", "qmix", "--iterations", "2", "--output", "json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    rows = [json.loads(line) for line in captured.out.splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    assert rows[-1]["eval/episode_return_mean"] is not None
    assert rows[-1]["decomposition/loss_trans"] is None  # no reward model in QMIX
    assert main(["train", "--method", "qmix", "--sign", "-1", "--iterations", "1"]) == 2
    assert "sign applies to learned reward decompositions only" in capsys.readouterr().err


def test_bad_train_and_sweep_flags_are_refused_before_ray_starts(tmp_path, monkeypatch,
                                                                   capsys) -> None:
    import cast_rllib.training as training

    def no_ray(*args, **kwargs):
        raise AssertionError("the flags should have been refused before building a config")

    monkeypatch.setattr(training, "build_config", no_ray)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for flags, message in (
            (["--checkpoint-every", "0"], "--checkpoint-every must be a positive integer"),
            (["--iterations", "0"], "--iterations must be a positive integer"),
            (["--iterations", "-3"], "--iterations must be a positive integer"),
            (["--n-predators", "0"], "n_predators must be an integer >= 1"),
            (["--checkpoint-dir", str(a_file)], "is a file, not a folder"),
            (["--resume"], "--resume needs --checkpoint-dir")):
        assert main(["train", *flags]) == 2, flags
        assert message in capsys.readouterr().err, flags
    for override, message in (("[1, 2]", "--override must be a JSON object"),
                              ("{oops", "--override: not valid JSON")):
        smoke = str(Path(__file__).resolve().parents[1] / "tune_configs" / "smoke.yaml")
        assert main(["sweep", smoke, "--override", override,
                     "--storage", str(tmp_path / "runs")]) == 2
        assert message in capsys.readouterr().err


def test_same_seed_same_run() -> None:
    """Two `cast-rllib train` processes, same flags, no PYTHONHASHSEED set by the caller:
    identical metrics (RLlib's agent order follows the string-hash seed, which the command
    fixes; decision "hash-seed")."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PYTHONHASHSEED"}
    cli = Path(sys.executable).parent / "cast-rllib"
    runs = []
    for _ in range(2):
        out = subprocess.run([str(cli), "train", "--method", "gt", "--iterations", "2",
                              "--output", "json"], env=env, capture_output=True, text=True,
                             timeout=300, check=True).stdout
        rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
        runs.append([{k: v for k, v in row.items() if k.split("/")[0] != "perf"}
                     for row in rows])
    assert len(runs[0]) == 2 and runs[0][-1]["eval/episode_return_mean"] is not None
    assert runs[0] == runs[1]
