"""Ray Tune sweeps tracked in MLflow, resumed after SIGKILL, and the report built from them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image as mpimg
import pytest
from mlflow.tracking import MlflowClient

from cast_rllib.report import build_report
from cast_rllib.tune import SweepConfigError, load_sweep, run_sweep
from cast_rllib.tune.schema import parse_sweep

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "tune_configs" / "smoke.yaml"
TINY = {"ppo": {"train_batch_size": 500, "minibatch_size": 250, "evaluation_episodes": 4,
                "num_envs_per_env_runner": 10},
        "redistribution": {"warmup_episodes": 10, "fit_every": 1, "trans_steps": 3,
                           "inv_steps": 3, "fit_batch_size": 32}}


def _runs(workdir: Path, experiment: str):
    client = MlflowClient(f"sqlite:///{workdir / 'mlflow.db'}")
    exp = client.get_experiment_by_name(experiment)
    return client, client.search_runs([exp.experiment_id], filter_string="tags.trial_id != ''")


@pytest.fixture(scope="module")
def smoke_store(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("smoke")
    sweep = load_sweep(SMOKE, {**TINY, "iterations": 2})
    summary = run_sweep(sweep, storage_path=workdir / "cast_runs", workdir=workdir, verbose=0)
    return workdir, sweep, summary


def _parent(client, experiment: str):
    exp = client.get_experiment_by_name(experiment)
    (parent,) = client.search_runs([exp.experiment_id],
                                   filter_string="tags.sweep_parent = 'true'")
    return parent


def test_smoke_sweep_tracks_every_trial(smoke_store, tmp_path) -> None:
    import ray
    import yaml

    from cast_rllib.algorithms.ppo import PPOSettings
    from cast_rllib.connectors.learner import STATE_KEY
    from cast_rllib.tracking import CONFIG_ARTIFACT, flat_params
    from cast_rllib.tracking.metadata import MLFLOW_GIT_COMMIT, MLFLOW_PARENT_RUN_ID, plain
    from cast_rllib.tune.resolved import resolved_config
    from cast_rllib.tune.trainable import build_trial_config

    workdir, sweep, summary = smoke_store
    assert summary["trials"] == 4 and summary["errors"] == []
    client, runs = _runs(workdir, "smoke")
    assert len(runs) == 4
    parent = _parent(client, "smoke")
    assert parent.info.run_id == summary["parent_run_id"] and parent.info.status == "FINISHED"
    assert parent.info.run_name == "smoke"
    seen = set()
    for run in runs:
        tags, params = run.data.tags, run.data.params
        assert run.info.status == "FINISHED"
        for key in ("method", "n_predators", "variant", "seed", "sign", MLFLOW_GIT_COMMIT):
            assert tags[key], key
        assert tags[MLFLOW_PARENT_RUN_ID] == parent.info.run_id  # nested under the sweep
        assert tags["ray_version"] == ray.__version__ and tags["cast_rllib_version"]
        assert run.info.run_name == (f"{tags['method']} N=3 nonlinear seed {tags['seed']} "
                                     "sign +1")
        # the resolved config, as the trial built it from its axes and the sweep's settings
        trial = {"trial": {"method": tags["method"], "n_predators": 3, "variant": "nonlinear",
                           "seed": int(tags["seed"]), "sign": 1},
                 "settings": sweep.trial_settings()}
        resolved = resolved_config(trial)
        assert params == flat_params(resolved)
        built = build_trial_config(trial)
        assert params["ppo.train_batch_size"] == str(built.train_batch_size_per_learner) == "500"
        assert params["ppo.lr"] == str(PPOSettings.lr) == str(built.lr)
        assert params["run.iterations"] == "2" and params["run.method"] == tags["method"]
        assert params["env_config.seed"] == tags["seed"] == str(built.env_config["seed"])
        assert params["redistribution.fit_every"] == \
            str(built.learner_config_dict[STATE_KEY]["fit_every"]) == "1"
        config_file = client.download_artifacts(run.info.run_id, CONFIG_ARTIFACT,
                                                 str(tmp_path / run.info.run_id))
        assert yaml.safe_load(open(config_file)) == plain(resolved)
        assert Path(tags["checkpoint"]).is_dir()
        assert Path(tags["checkpoint"]).is_relative_to(workdir / "cast_runs" / "smoke")
        seen.add((tags["method"], tags["seed"]))
        for key in ("eval/episode_return_mean", "decomposition/spearman_individual",
                    "train/episode_return_mean", "perf/env_steps_per_second"):
            history = client.get_metric_history(run.info.run_id, key)
            assert sorted(m.step for m in history) == [1, 2], key
    assert seen == {("cast", "0"), ("cast", "1"), ("episodic", "0"), ("episodic", "1")}
    cast_run = next(r for r in runs if r.data.tags["method"] == "cast")
    assert "causal_mask.json" in [a.path for a in client.list_artifacts(cast_run.info.run_id)]
    assert cast_run.data.params["redistribution.fit_batch_size"] == "32"  # TINY's budget
    assert "decomposer.lr_trans" in cast_run.data.params  # a default, resolved


def test_report_writes_every_file(smoke_store, tmp_path) -> None:
    workdir, _, _ = smoke_store
    out = build_report("smoke", tmp_path / "report", workdir=workdir)
    for name in ("learning_curves.png", "spearman.md", "spearman.csv",
                 "causal_structure_N3.png", "summary.md"):
        assert (tmp_path / "report" / name).exists(), name
    for name in ("learning_curves.png", "causal_structure_N3.png"):
        assert mpimg.imread(tmp_path / "report" / name).ndim == 3
    # the smoke sweep is N=3 nonlinear only: one panel of 5 x 4 inches at 90 dpi, no empty ones
    assert mpimg.imread(tmp_path / "report" / "learning_curves.png").shape[:2] == (360, 450)
    csv_rows = (tmp_path / "report" / "spearman.csv").read_text().strip().splitlines()
    assert [r.split(",")[0] for r in csv_rows] == ["method", "cast", "episodic"]
    assert "—" in (tmp_path / "report" / "spearman.md").read_text()  # N=6/15: marked gaps
    assert "Runs: 4 finished runs used;" in (tmp_path / "report" / "summary.md").read_text()
    assert out["runs"] == out["runs_used"] == 4 and out["duplicates"] == 0
    client, runs = _runs(workdir, "smoke")
    assert len(runs) == 4  # the report's own run is not a trial run
    exp = client.get_experiment_by_name("smoke")
    parent = _parent(client, "smoke")
    report_runs = client.search_runs([exp.experiment_id], filter_string="tags.report = 'true'")
    assert [r.info.run_id for r in report_runs] == [parent.info.run_id]  # no sibling run
    logged = {a.path for a in client.list_artifacts(parent.info.run_id, "report")}
    assert {f"report/{name}" for name in out["files"]} <= logged


def test_report_errors_name_the_problem(tmp_path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        build_report("smoke", tmp_path / "r", tracking_uri=f"sqlite:///{tmp_path}/missing.db")
    with pytest.raises(ValueError, match="file stores"):
        build_report("smoke", tmp_path / "r", tracking_uri=f"file://{tmp_path}/mlruns")


def _sweep_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _sweep_cmd(workdir: Path, *extra: str) -> list[str]:
    override = json.dumps({**TINY, "name": "resume", "iterations": 3})
    return [sys.executable, "-m", "cast_rllib.cli", "sweep", str(SMOKE), "--override", override,
            *extra]


def _start_and_signal_at_first_checkpoint(tmp_path: Path, signum: int,
                                          group: bool) -> subprocess.Popen:
    """Start the ``resume`` sweep; send ``signum`` once its first trial has checkpointed.

    Any ``checkpoint_*`` counts: ``checkpoint_000000`` alone lives under a second before
    ``num_to_keep=2`` prunes it, so a 1 s poll could miss it. The first checkpoint comes
    ~20 s before the sweep's end (three more trials start after it), the poll takes 0.2 s.
    ``group`` signals the sweep's whole process group, else the CLI's process alone.
    """
    with (tmp_path / "first_run.out").open("w") as out, \
            (tmp_path / "first_run.log").open("w") as err:
        proc = subprocess.Popen(_sweep_cmd(tmp_path), cwd=tmp_path, env=_sweep_env(),
                                start_new_session=True, stdout=out, stderr=err)
    try:
        deadline = time.time() + 300
        while not list((tmp_path / "cast_runs" / "resume").glob("*/checkpoint_*")):
            assert proc.poll() is None, ("the sweep ended before its first checkpoint:\n"
                                         + (tmp_path / "first_run.log").read_text()[-3000:])
            assert time.time() < deadline, "no checkpoint within 300 s"
            time.sleep(0.2)
        assert proc.poll() is None, "the sweep ended before it could be signalled"
        (os.killpg if group else os.kill)(proc.pid, signum)
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    return proc


def test_an_interrupted_sweep_says_so_and_exits_130(tmp_path) -> None:
    """SIGINT (Ctrl-C) after the first checkpoint: Tune saves its state and returns; the CLI
    names the unfinished trials, exits 130 and marks the parent run KILLED."""
    proc = _start_and_signal_at_first_checkpoint(tmp_path, signal.SIGINT, group=False)
    try:
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    stdout, log = ((tmp_path / name).read_text() for name in ("first_run.out", "first_run.log"))
    assert proc.returncode == 130, stdout[-3000:] + log[-3000:]
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["errors"] == [] and 1 <= len(summary["unfinished"]) <= summary["trials"] == 4
    assert "sweep interrupted" in log and "--resume" in log
    client, runs = _runs(tmp_path, "resume")
    assert _parent(client, "resume").info.status == "KILLED"
    finished = [r for r in runs if r.info.status == "FINISHED"]  # the report reads these only
    assert len(finished) <= 4 - len(summary["unfinished"])
    from ray import tune
    assert tune.Tuner.can_restore(str(tmp_path / "cast_runs" / "resume"))


def test_sweep_survives_sigkill_and_resumes_without_duplicates(tmp_path) -> None:
    """SIGKILL the sweep's process group once its first trial has checkpointed, then
    ``--resume`` it."""
    proc = _start_and_signal_at_first_checkpoint(tmp_path, signal.SIGKILL, group=True)
    proc.wait()
    done = subprocess.run(_sweep_cmd(tmp_path, "--resume"), cwd=tmp_path, env=_sweep_env(),
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["trials"] == 4 and summary["errors"] == []
    client, runs = _runs(tmp_path, "resume")
    assert len(runs) == 4
    assert len({r.data.tags["trial_id"] for r in runs}) == 4
    parent = _parent(client, "resume")  # found again on --resume: still one
    assert parent.info.status == "FINISHED"
    for run in runs:
        assert run.info.status == "FINISHED"
        assert run.data.tags["mlflow.parentRunId"] == parent.info.run_id
        steps = {m.step for m in client.get_metric_history(run.info.run_id, "training_iteration")}
        assert steps == {1, 2, 3}


def test_summary_names_trials_that_stopped_short() -> None:
    """A trial below the sweep's iterations without an error is unfinished; an errored one is
    an error, not unfinished; one that never reported counts as unfinished."""
    from types import SimpleNamespace as Result

    from cast_rllib.tune.runner import summarize_results

    results = [Result(metrics={"training_iteration": 5, "node_id": "a"}, error=None, path="/x/t0"),
               Result(metrics={"training_iteration": 3, "node_id": "a"}, error=None, path="/x/t1"),
               Result(metrics={"training_iteration": 2}, error=RuntimeError("boom"), path="/x/t2"),
               Result(metrics={}, error=None, path="/x/t3")]
    summary = summarize_results(results, iterations=5)
    assert summary == {"trials": 4, "errors": ["boom"], "unfinished": ["t1", "t3"],
                       "node_ids": ["a"]}
    assert summarize_results(results[:1], iterations=5)["unfinished"] == []


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, match", [
    ("name: x\ngrid: {method: [cast]}\nepochs: 3\n", r"unknown key\(s\) \['epochs'\]"),
    ("name: x\ngrid: {method: [cast]}\niterations: many\n",
     "'iterations' must be a positive integer"),
    ("name: x\ngrid: {}\n", "'grid' must be a non-empty mapping"),
    ("name: x\ngrid: {method: []}\n", "grid.method must be a non-empty list"),
    ("name: x\ngrid: {method: [cast], seed: [zero]}\n", "grid.seed values must be int"),
    ("name: x\ngrid: {method: [magic]}\n", "grid.method value 'magic'"),
    ("name: x\ngrid: {method: [cast], agents: [3]}\n", r"unknown grid axis/axes \['agents'\]"),
    ("grid: {method: [cast]}\n", "missing required key 'name'"),
    ("name: x\ngrid: {method: [cast]}\nppo: {lr_pi: 1}\n", "unknown PPO setting"),
    ("name: x\ngrid: {method: [cast]}\nenv_config: {colour: red}\n", "unknown Predator-Prey"),
    ("[1, 2]\n", "top level must be a mapping"),
    ("name: x\ngrid: {method: [qmix]}\nbaselines: {qmix: {eps: 1}}\n", "baselines.qmix setting"),
    ("name: x\ngrid: {method: [qmix]}\nbaselines: {vdn: {}}\n", "'vdn' is not one of"),
    ("name: x\ngrid: {method: [cast]}\nredistribution: {decomposer: {batchsize: 8}}\n",
     r"trial \(method=cast.*unknown CASTConfig key\(s\) \['batchsize'\]"),
    ("name: x\ngrid: {method: [stas]}\nredistribution: {decomposer: {heads: 2}}\n",
     r"trial \(method=stas.*unknown STASConfig key"),
    ("name: x\ngrid: {method: [cast]}\nredistribution: {decomposer: {mask_threshold: 2}}\n",
     "mask_threshold must lie in"),
    ("name: x\ngrid: {method: [cast]}\nredistribution: {decomposer: {batch_size: 8}}\n",
     "decomposer' sets 'batch_size'.*key 'fit_batch_size' instead"),
    ("name: x\ngrid: {method: [cast]}\nppo: {lr: fast}\n", "setting 'lr' must be a number"),
    ("name: x\ngrid: {method: [cast]}\nredistribution: {fit_every: '10'}\n",
     "'fit_every' must be an integer"),
    ("name: x\ngrid: {method: [cast]}\nenv_config: {n_predators: 6, variant: linear}\n",
     r"env_config sets \['n_predators', 'variant'\], which the grid axes"),
    ("name: x\ngrid: {method: [cast]}\nenv_config: {reward_mode: individual}\n",
     r"env_config sets \['reward_mode'\]"),
    ("name: x\ngrid: {method: [cast]}\nrllib: {not_an_attribute: 1}\n",
     r"unknown AlgorithmConfig override\(s\) \['not_an_attribute'\]"),
])
def test_schema_errors_name_key_and_file(tmp_path, text, match) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(SweepConfigError, match=match) as err:
        load_sweep(path)
    assert str(path) in str(err.value)


def test_unschedulable_trials_are_refused_before_ray_starts(tmp_path) -> None:
    sweep = load_sweep(SMOKE, {**TINY, "cpus_per_trial": 100})
    with pytest.raises(ValueError, match=r"a cast trial needs cpus_per_trial=100 \+ 1 for its "
                                         r"background fit .* = 101 CPUs"):
        run_sweep(sweep, storage_path=tmp_path / "runs", workdir=tmp_path, verbose=0)
    assert not (tmp_path / "runs").exists()


def test_shipped_configs_parse() -> None:
    counts = {p.stem: len(load_sweep(p).trials()) for p in (ROOT / "tune_configs").glob("*.yaml")}
    assert counts["smoke"] == 4
    assert counts["paper"] == 180  # 10 method/sign combinations x 3 N x 2 variants x 3 seeds
    assert {"nonlinear_n3", "ablation"} <= set(counts)
    assert counts["baselines"] == 42  # 7 methods x 2 variants x 3 seeds (baselines: sign +1)


def test_baselines_collapse_the_sign_axis() -> None:
    sweep = parse_sweep({"name": "x", "grid": {"method": ["qmix", "cast"], "sign": [1, -1]}})
    assert [(t["method"], t["sign"]) for t in sweep.trials()] == [
        ("qmix", 1), ("cast", 1), ("cast", -1)]


def test_report_reads_finished_runs_once_each_and_says_what_it_left_out() -> None:
    from cast_rllib.report.data import RunData, select_runs

    def run(run_id, seed, status="FINISHED", start=0):
        return RunData(run_id=run_id, method="cast", n_predators=3, variant="nonlinear",
                       seed=seed, sign=1, status=status, start_time=start)

    selection = select_runs([run("a", 0, start=1), run("b", 0, start=5), run("c", 0, start=3),
                             run("d", 1), run("e", 2, "RUNNING"), run("f", 2, "FAILED")])
    assert sorted(r.run_id for r in selection.runs) == ["b", "d"]  # the latest of seed 0
    assert selection.duplicates == 2 and selection.unfinished == {"FAILED": 1, "RUNNING": 1}
    text = selection.describe()
    assert "2 finished runs used" in text and "FAILED 1, RUNNING 1" in text
    assert "2 duplicate runs" in text


def test_a_sweep_name_with_runs_in_the_store_is_refused(smoke_store, tmp_path) -> None:
    workdir, sweep, _ = smoke_store
    with pytest.raises(ValueError, match=r"already holds \d+ trial runs"):
        run_sweep(sweep, storage_path=tmp_path / "elsewhere", workdir=workdir, verbose=0)
    assert not (tmp_path / "elsewhere").exists()


def test_resume_refuses_a_config_that_changed_what_trials_train(tmp_path) -> None:
    from cast_rllib.tune.runner import _check_same_meaning, _write_meaning

    stored = load_sweep(SMOKE, TINY)
    _write_meaning(stored, tmp_path)
    _check_same_meaning(load_sweep(SMOKE, {**TINY, "max_failures": 5}), tmp_path)  # operational
    changed = load_sweep(SMOKE, {**TINY, "redistribution": {"fit_every": 3},
                                 "grid": {"seed": [0, 1, 2]}})
    with pytest.raises(ValueError, match=r"settings\.redistribution\.fit_every: 1 -> 3") as err:
        _check_same_meaning(changed, tmp_path)
    assert "grid: 4 trials stored, 6 now" in str(err.value)


def test_a_learned_trial_reserves_its_fit_workers_cpu() -> None:
    from cast_rllib.algorithms import cast_ppo_config
    from cast_rllib.algorithms.ppo import CASTPPO
    from cast_rllib.tune.trainable import trial_resources

    def bundles(method, redistribution=None):
        config = {"trial": {"method": method, "n_predators": 3, "variant": "nonlinear",
                            "seed": 0, "sign": 1},
                  "settings": {"redistribution": redistribution or {}}}
        return trial_resources(1.0)(config).bundles

    assert bundles("cast") == [{"CPU": 1.0}, {"CPU": 1.0}]
    assert bundles("cast", {"async_fit_cpus": 0.5}) == [{"CPU": 1.0}, {"CPU": 0.5}]
    assert bundles("cast", {"async_fit": False}) == [{"CPU": 1.0}]
    assert bundles("episodic") == bundles("gt") == bundles("qmix") == [{"CPU": 1.0}]
    request = CASTPPO.default_resource_request(cast_ppo_config(method="cast"))
    assert request.bundles[-1] == {"CPU": 1.0} and len(request.bundles) >= 2
    assert len(CASTPPO.default_resource_request(cast_ppo_config(method="gt")).bundles) == \
        len(request.bundles) - 1


def test_an_unwritable_mlflow_store_is_refused_before_ray_starts(tmp_path) -> None:
    sweep = load_sweep(SMOKE, TINY)
    with pytest.raises(ValueError, match="is not writable"):
        run_sweep(sweep, storage_path=tmp_path / "runs", workdir=tmp_path, verbose=0,
                  mlflow_uri=f"sqlite:///{tmp_path / 'no' / 'such' / 'mlflow.db'}")
    assert not (tmp_path / "runs").exists()


def test_explain_a_sweep_trials_checkpoint_and_log_it_to_its_run(smoke_store, tmp_path) -> None:
    from cast_rllib.cli import main

    workdir, sweep, _ = smoke_store
    client, runs = _runs(workdir, sweep.name)
    run = next(r for r in runs if r.data.tags["method"] == "cast")
    out = tmp_path / "explain"
    uri = f"sqlite:///{workdir / 'mlflow.db'}"
    assert main(["explain", run.data.tags["checkpoint"], "--episodes", "2", "--out", str(out),
                 "--mlflow-uri", uri]) == 0
    doc = json.loads((out / "credits.json").read_text())
    assert doc["method"] == "cast" and len(doc["episodes"]) == 2
    assert all(len(ep["credits"]) == ep["length"] == 25 for ep in doc["episodes"])
    assert len(doc["soft_mask"]) == 3 and len(doc["soft_mask"][0]) == len(doc["obs_names"])
    logged = {a.path for a in client.list_artifacts(run.info.run_id, "explain")}
    assert {"explain/credits.json", "explain/credits.csv", "explain/episode_1.png",
            "explain/causal_structure.png", "explain/hard_mask.csv"} <= logged
