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


TINY_TRAIN = """# a train config: sections of a sweep YAML
ppo: {train_batch_size: 200, minibatch_size: 100, num_epochs: 1, num_envs_per_env_runner: 2,
      evaluation_interval: 1, evaluation_episodes: 2}
redistribution: {warmup_episodes: 8, fit_every: 4, trans_steps: 2, inv_steps: 2}
"""
FAST_SETS = ["--set", "redistribution.fit_every=1", "--set", "redistribution.fit_batch_size=16"]


def test_train_config_set_mlflow_checkpoint_and_resume(tmp_path, capsys) -> None:
    """``train --config --set --mlflow-uri``: two iterations with checkpoints, then --resume to
    four; one JSON row per iteration, one MLflow run named, tagged and logged like a trial."""
    import yaml
    from mlflow.tracking import MlflowClient

    import cast_rllib.training as training
    from cast_rllib.tracking import CONFIG_ARTIFACT
    from cast_rllib.tracking.metadata import MLFLOW_PARENT_RUN_ID

    config = tmp_path / "train.yaml"
    config.write_text(TINY_TRAIN)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    ckpt = str(tmp_path / "run")
    common = ["train", "--method", "cast", "--checkpoint-dir", ckpt, "--checkpoint-every", "1",
              "--output", "json", "--config", str(config), *FAST_SETS, "--mlflow-uri", uri]
    assert main(common + ["--iterations", "2"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    assert rows[-1]["decomposition/loss_trans"] is not None
    assert rows[-1]["decomposition/num_fits"] == 1  # fit_every=1 from --set, not the file's 4
    assert main(common + ["--iterations", "2"]) == 2  # refuses to overwrite without --resume
    assert "already holds a checkpoint" in capsys.readouterr().err
    state = (tmp_path / "run" / training.STATE_FILE).read_text()
    assert main(common + ["--iterations", "4", "--resume", "--variant", "linear", "--seed",
                          "5"]) == 2
    err = capsys.readouterr().err
    assert "--variant 'linear' (checkpoint: 'nonlinear')" in err and "--seed 5" in err
    assert main(common + ["--iterations", "4", "--resume", "--set",
                          "redistribution.fit_every=2"]) == 2
    assert "redistribution.fit_every: 1 -> 2 (checkpoint -> now)" in capsys.readouterr().err
    assert (tmp_path / "run" / training.STATE_FILE).read_text() == state  # left untouched
    assert main(common + ["--iterations", "4", "--resume"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["iteration"] for r in rows] == [3, 4]
    assert main(["train", "--resume", "--checkpoint-dir", str(tmp_path / "none")]) == 2

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("train")
    (run,) = client.search_runs([exp.experiment_id])  # the resume logged into the same run
    assert run.info.run_name == "cast N=3 nonlinear seed 0 sign +1"
    assert run.info.status == "FINISHED" and MLFLOW_PARENT_RUN_ID not in run.data.tags
    assert run.data.tags["checkpoint"] == str(tmp_path / "run" / "checkpoint")
    assert run.data.tags["method"] == "cast" and run.data.tags["trial_id"].startswith("train_")
    params = run.data.params
    assert params["ppo.train_batch_size"] == "200" and params["ppo.lr"] == "0.0001"
    assert params["redistribution.fit_every"] == "1" and params["redistribution.trans_steps"] == "2"
    assert params["redistribution.fit_batch_size"] == "16"
    assert params["decomposer.lr_trans"] == "0.001"
    assert params["env_config.seed"] == "0" and params["env_config.prey_policy"] == "flee"
    history = client.get_metric_history(run.info.run_id, "eval/episode_return_mean")
    assert sorted(m.step for m in history) == [1, 2, 3, 4]
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert artifacts == {CONFIG_ARTIFACT, "causal_mask.json"}
    resolved = yaml.safe_load(open(client.download_artifacts(run.info.run_id, CONFIG_ARTIFACT,
                                                             str(tmp_path))))
    assert resolved["redistribution"]["fit_batch_size"] == 16
    assert "batch_size" not in resolved["decomposer"] and resolved["run"]["method"] == "cast"

    # explain: the train checkpoint's credits, logged to the run found by its trial id
    out = tmp_path / "explain"
    assert main(["explain", ckpt, "--episodes", "2", "--out", str(out), "--mlflow-uri",
                 uri]) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["mlflow_run_id"] == run.info.run_id and summary["episodes"] == 2
    logged = {a.path for a in client.list_artifacts(run.info.run_id, "explain")}
    assert {f"explain/{name}" for name in summary["files"]} == logged
    assert "explain/credits.json" in logged and "explain/episode_0.png" in logged
    assert main(["explain", ckpt, "--episodes", "0", "--out", str(out)]) == 2
    assert "--episodes must be >= 1" in capsys.readouterr().err


def test_train_a_baseline_and_bad_flags(capsys) -> None:
    sets = ["--set", "ppo.train_batch_size=200", "--set", "ppo.num_envs_per_env_runner=2",
            "--set", "ppo.evaluation_episodes=2", "--set", "baselines.qmix.batch_episodes=8",
            "--set", "baselines.qmix.learning_starts_episodes=8"]
    code = main(["train", "--method", "qmix", "--iterations", "2", "--output", "json", *sets])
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
    import cast_rllib.ray_session as ray_session

    def no_ray(*args, **kwargs):
        raise AssertionError("the flags should have been refused before Ray starts")

    monkeypatch.setattr(ray_session, "ensure_ray", no_ray)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    sweep_keys = tmp_path / "sweep_keys.yaml"
    sweep_keys.write_text("grid: {method: [cast]}\nppo: {lr: 0.001}\n")
    owned = tmp_path / "owned.yaml"
    owned.write_text("env_config: {n_predators: 6}\n")
    for flags, messages in (
            (["--checkpoint-every", "0"], ["--checkpoint-every must be a positive integer"]),
            (["--iterations", "0"], ["--iterations must be a positive integer"]),
            (["--iterations", "-3"], ["--iterations must be a positive integer"]),
            (["--n-predators", "0"], ["n_predators must be an integer >= 1"]),
            (["--checkpoint-dir", str(a_file)], ["is a file, not a folder"]),
            (["--resume"], ["--resume needs --checkpoint-dir"]),
            (["--set", "ppo.lr_pi=1"], ["--set ppo.lr_pi=1", "unknown PPO setting(s) ['lr_pi']"]),
            (["--set", "ppo.lr=fast"], ["--set ppo.lr=fast", "setting 'lr' must be a number"]),
            (["--set", "colour.red=1"], ["unknown section 'colour'"]),
            (["--set", "ppo.lr"], ["expected SECTION.KEY=VALUE"]),
            (["--set", "redistribution.decomposer.batchsize=8"],
             ["unknown CASTConfig key(s) ['batchsize']"]),
            (["--config", str(sweep_keys)], [str(sweep_keys), "unknown key(s) ['grid']"]),
            (["--config", str(owned)], [str(owned), "env_config sets ['n_predators']",
                                        "--n-predators"]),
            (["--config", str(tmp_path / "missing.yaml")], ["no such train config"]),
            (["--mlflow-uri", f"sqlite:///{tmp_path / 'no' / 'dir' / 'mlflow.db'}"],
             ["is not writable"])):
        assert main(["train", *flags]) == 2, flags
        err = capsys.readouterr().err
        for message in messages:
            assert message in err, (flags, message, err)
    for override, message in (("[1, 2]", "--override must be a JSON object"),
                              ("{oops", "--override: not valid JSON")):
        smoke = str(Path(__file__).resolve().parents[1] / "tune_configs" / "smoke.yaml")
        assert main(["sweep", smoke, "--override", override,
                     "--storage", str(tmp_path / "runs")]) == 2
        assert message in capsys.readouterr().err


def test_every_flag_of_every_subcommand_has_help() -> None:
    import argparse

    from cast_rllib.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert set(sub.choices) >= {"train", "sweep", "submit", "report", "demo"}
    helps = {c.dest: c.help for c in sub._choices_actions}
    for name, subparser in sub.choices.items():
        assert helps.get(name), name
        for action in subparser._actions:
            assert action.help and action.help.strip(), (name, action.dest)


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


def test_set_values_are_json_else_yaml_and_nest() -> None:
    from cast_rllib.tune.overrides import apply_sets
    from cast_rllib.tune.schema import SECTIONS

    data = apply_sets({"ppo": {"lr": 1e-4, "hidden": [64, 64]}},
                      ["ppo.lr=3e-4", "ppo.hidden=[128,128]", "env_config.prey_policy=random",
                       "redistribution.ready_r2=null", "redistribution.decomposer.batch_size=16",
                       "ppo.batched_sampling=false"], SECTIONS, sections_only=True)
    assert data == {"ppo": {"lr": 3e-4, "hidden": [128, 128], "batched_sampling": False},
                    "env_config": {"prey_policy": "random"},
                    "redistribution": {"ready_r2": None, "decomposer": {"batch_size": 16}}}
