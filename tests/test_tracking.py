"""MLflow run naming, params, the tracked run, the sweep's parent run and the trial logger's
callbacks, on a real sqlite store (no Ray process)."""

from __future__ import annotations

import yaml
from mlflow.tracking import MlflowClient

from cast_rllib.tracking import (CONFIG_ARTIFACT, TrackedRun, TrackingStore, find_sweep_parent,
                                 flat_params, open_sweep_parent, report_run, run_name)
from cast_rllib.tracking.metadata import MLFLOW_GIT_COMMIT, MLFLOW_PARENT_RUN_ID, TRUNCATED

AXES = {"method": "cast", "n_predators": 3, "variant": "nonlinear", "seed": 0, "sign": 1}


def _store(tmp_path):
    store = TrackingStore.resolve(f"sqlite:///{tmp_path / 'mlflow.db'}")
    client = MlflowClient(store.uri)
    return store, client, store.experiment_id(client, "exp")


def test_run_name_and_flat_params() -> None:
    assert run_name(AXES) == "cast N=3 nonlinear seed 0 sign +1"
    assert run_name({**AXES, "method": "stas", "n_predators": 15, "sign": -1}) == \
        "stas N=15 nonlinear seed 0 sign -1"
    params = flat_params({"ppo": {"lr": 1e-4, "hidden": (64, 64), "vf_clip_param": float("inf"),
                                  "torch_threads": None, "batched_sampling": True},
                          "redistribution": {"decomposer": {"batch_size": 32}, "empty": {}},
                          "long": "x" * 7000})
    assert params == {"ppo.lr": "0.0001", "ppo.hidden": "[64, 64]", "ppo.vf_clip_param": "inf",
                      "ppo.torch_threads": "null", "ppo.batched_sampling": "true",
                      "redistribution.decomposer.batch_size": "32",
                      "long": "x" * (6000 - len(TRUNCATED)) + TRUNCATED}


def test_tracked_run_logs_params_in_batches_and_is_found_again(tmp_path) -> None:
    store, client, exp_id = _store(tmp_path)
    assert store.artifact_root == (tmp_path / "mlartifacts").as_uri()  # beside the sqlite file
    resolved = {"ppo": {f"key_{i:03d}": i for i in range(250)}, "run": dict(AXES)}
    run = TrackedRun.open(client, exp_id, trial_id="t1", axes=AXES, resolved=resolved,
                          tags={"sweep": "exp"}, parent_run_id="p" * 32)
    run.log_result({"eval/episode_return_mean": -3.0, "training_iteration": 1, "other": 5.0,
                    "artifacts/causal_mask": {"hard": [[1]]}, "node_id": "n1"}, step=1)
    again = TrackedRun.open(client, exp_id, trial_id="t1", axes=AXES, resolved={"x": 1})
    assert again.run_id == run.run_id and again.nodes == ("n1",)
    again.log_result({"eval/episode_return_mean": -2.0, "node_id": "n2"}, step=2)
    again.end(checkpoint="/some/where/checkpoint_000001")
    data = client.get_run(run.run_id)
    assert data.info.run_name == "cast N=3 nonlinear seed 0 sign +1"
    assert data.info.status == "FINISHED"
    assert len(data.data.params) == 255 and data.data.params["ppo.key_249"] == "249"
    tags = data.data.tags
    assert tags[MLFLOW_PARENT_RUN_ID] == "p" * 32 and tags["trial_id"] == "t1"
    assert tags["checkpoint"] == "/some/where/checkpoint_000001"
    assert tags["node_ids"] == "n1,n2" and tags["method"] == "cast" and tags["sign"] == "1"
    assert tags[MLFLOW_GIT_COMMIT] and tags["ray_version"] and tags["torch_version"]
    assert tags["cast_rllib_version"] == "0.1.0"
    history = client.get_metric_history(run.run_id, "eval/episode_return_mean")
    assert [(m.step, m.value) for m in history] == [(1, -3.0), (2, -2.0)]
    assert client.get_metric_history(run.run_id, "other") == []  # not a metric group
    names = {a.path for a in client.list_artifacts(run.run_id)}
    assert names == {CONFIG_ARTIFACT, "causal_mask.json"}
    path = client.download_artifacts(run.run_id, CONFIG_ARTIFACT, str(tmp_path))
    assert yaml.safe_load(open(path)) == resolved


def test_one_parent_per_sweep_and_the_report_run_fallback(tmp_path) -> None:
    _, client, exp_id = _store(tmp_path)
    run_id, created = report_run(client, exp_id)  # no parent: a "report" run of its own
    assert created and client.get_run(run_id).info.run_name == "report"
    assert find_sweep_parent(client, exp_id) is None
    parent = open_sweep_parent(client, exp_id, "exp", {"sweep_file": "x.yaml"})
    client.set_terminated(parent, "FINISHED")
    assert open_sweep_parent(client, exp_id, "exp") == parent  # resumed: the same one
    assert client.get_run(parent).info.status == "RUNNING"
    assert report_run(client, exp_id) == (parent, False)
    assert client.get_run(parent).data.tags["report"] == "true"
    parents = client.search_runs([exp_id], filter_string="tags.sweep_parent = 'true'")
    assert [r.info.run_id for r in parents] == [parent]


def _logged_sweep(tmp_path, name: str, ending: str) -> tuple[str, dict[str, str]]:
    """Two trials through ``MLflowTrialLogger``'s callbacks as Tune calls them, the second
    one ``ending``: "ended", "interrupted" (Ctrl-C: Tune marks it TERMINATED without an end
    callback), "pending" (never started) or "error"; the parent's and the trials' statuses."""
    from ray.tune.experiment import Trial

    from cast_rllib.tracking import MLflowTrialLogger

    store = TrackingStore.resolve(f"sqlite:///{tmp_path / 'mlflow.db'}")
    logger = MLflowTrialLogger(store.uri, name, store.artifact_root)
    trials = [Trial("X", config={"trial": {**AXES, "seed": seed}}, trial_id=f"{name}{seed}",
                    stub=True) for seed in (0, 1)]
    for trial in trials if ending != "pending" else trials[:1]:
        logger.log_trial_start(trial)
        logger.log_trial_result(1, trial, {"training_iteration": 1, "eval/x": 1.0})
    trials[0].set_status(Trial.TERMINATED)
    logger.log_trial_end(trials[0])
    if ending == "ended":
        trials[1].set_status(Trial.TERMINATED)
        logger.log_trial_end(trials[1])
    elif ending == "interrupted":
        trials[1].set_status(Trial.TERMINATED)
    elif ending == "error":
        trials[1].set_status(Trial.ERROR)
        logger.log_trial_end(trials[1], failed=True)
    logger.on_experiment_end(trials)
    client = MlflowClient(store.uri)
    exp_id = client.get_experiment_by_name(name).experiment_id
    statuses = {r.data.tags["trial_id"]: r.info.status for r in client.search_runs(
        [exp_id], filter_string="tags.trial_id != ''")}
    return client.get_run(find_sweep_parent(client, exp_id)).info.status, statuses


def test_the_parent_run_says_how_the_sweep_ended(tmp_path) -> None:
    """FINISHED only when every trial ended; KILLED when the experiment ended with a trial
    running or pending (the running trial's run stays RUNNING, to be resumed); FAILED on an
    error."""
    assert _logged_sweep(tmp_path, "ended", "ended") == (
        "FINISHED", {"ended0": "FINISHED", "ended1": "FINISHED"})
    assert _logged_sweep(tmp_path, "cut", "interrupted") == (
        "KILLED", {"cut0": "FINISHED", "cut1": "RUNNING"})
    assert _logged_sweep(tmp_path, "wait", "pending") == ("KILLED", {"wait0": "FINISHED"})
    assert _logged_sweep(tmp_path, "err", "error") == (
        "FAILED", {"err0": "FINISHED", "err1": "FAILED"})


def test_the_trial_logger_unpickles_without_its_open_trials() -> None:
    """Tune pickles the callback into the experiment's state; a resumed sweep's logger starts
    with no client, runs or open trials (and one pickled by an older version gets the newer
    fields' defaults)."""
    import pickle

    from cast_rllib.tracking import MLflowTrialLogger

    logger = MLflowTrialLogger("sqlite:///unused.db", "exp")
    logger._open.add("t0")
    copy = pickle.loads(pickle.dumps(logger))
    assert copy._open == set() and copy._runs == {} and copy._client is None
    old = MLflowTrialLogger.__new__(MLflowTrialLogger)
    old.__setstate__({k: v for k, v in logger.__getstate__().items()
                      if k not in ("resolve", "_open")})
    assert old.resolve is None and old._open == set() and old.tracking_uri == "sqlite:///unused.db"
