"""The ``cast-rllib`` command line."""

from __future__ import annotations

import json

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
