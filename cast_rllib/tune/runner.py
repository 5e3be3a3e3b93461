"""``run_sweep``: a sweep YAML on Ray Tune, tracked in MLflow, resumable after a kill."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable

from cast_rllib.ray_session import ensure_ray
from cast_rllib.tracking import MLflowTrialLogger, TrackingStore, open_sweep_parent
from cast_rllib.tune.schema import SweepConfig, describe_differences

PROGRESS_METRICS = {"training_iteration": "iter", "eval/episode_return_mean": "eval return",
                    "decomposition/spearman_individual": "spearman"}
PROGRESS_PARAMS = {"trial/method": "method", "trial/n_predators": "N",
                   "trial/variant": "variant", "trial/seed": "seed", "trial/sign": "sign"}


def run_sweep(sweep: SweepConfig, *, storage_path: str | Path = "cast_runs",
              mlflow_uri: str | None = None, address: str | None = None, resume: bool = False,
              workdir: str | Path = ".", verbose: int = 1) -> dict[str, Any]:
    """Run (or with ``resume=True`` finish) ``sweep``; returns a summary of the trials."""
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # the classic, trimmable progress table
    from ray import tune
    from ray.tune import CLIReporter

    from cast_rllib.envs import register
    from cast_rllib.tune.trainable import CASTTrainable, trial_resources

    store = TrackingStore.resolve(mlflow_uri, workdir)
    store.check_writable()
    storage = Path(storage_path).resolve()
    experiment_dir = storage / sweep.name
    if resume and not tune.Tuner.can_restore(str(experiment_dir)):
        raise ValueError(f"--resume: no restorable sweep in {experiment_dir}")
    # a start that failed before Tune wrote anything (only our meaning file) may run again
    started = experiment_dir.exists() and any(p.name != MEANING_FILE
                                              for p in experiment_dir.iterdir())
    if not resume and started:
        raise ValueError(f"{experiment_dir} exists: pass --resume to finish that sweep, or "
                         "change the sweep name / storage path")
    if not resume and store.trial_run_count(sweep.name):
        raise ValueError(f"MLflow experiment {sweep.name!r} in {store.uri} already holds "
                         f"{store.trial_run_count(sweep.name)} trial runs (another storage "
                         "path?): pass --resume with that sweep's storage, or another name")
    if resume:
        _check_same_meaning(sweep, experiment_dir)
    if address is None:  # a cluster at an address may scale up: Tune waits for it there
        _check_resources(sweep, _local_cpus())  # before a local Ray starts
    ensure_ray(address)
    register()
    trainable = tune.with_resources(CASTTrainable, trial_resources(sweep.cpus_per_trial))
    if resume:
        tuner = tune.Tuner.restore(str(experiment_dir), trainable=trainable,
                                   resume_unfinished=True, resume_errored=True)
    else:
        from cast_rllib.tune.resolved import resolved_config

        logger = MLflowTrialLogger(store.uri, sweep.name, store.artifact_root,
                                   tags={"sweep_file": sweep.source}, resolve=resolved_config)
        reporter = CLIReporter(metric_columns=PROGRESS_METRICS, parameter_columns=PROGRESS_PARAMS,
                               max_report_frequency=30)
        tuner = tune.Tuner(
            trainable,
            param_space={"trial": tune.grid_search(sweep.trials()),
                         "settings": sweep.trial_settings()},
            tune_config=tune.TuneConfig(max_concurrent_trials=sweep.max_concurrent),
            run_config=tune.RunConfig(
                name=sweep.name, storage_path=str(storage),
                stop={"training_iteration": sweep.iterations},
                checkpoint_config=tune.CheckpointConfig(
                    checkpoint_frequency=sweep.checkpoint_every, checkpoint_at_end=True,
                    num_to_keep=2),
                failure_config=tune.FailureConfig(max_failures=sweep.max_failures),
                callbacks=[logger], progress_reporter=reporter, verbose=verbose),
        )
    if not resume:
        _write_meaning(sweep, experiment_dir)
    client, parent = _open_parent(store, sweep)
    try:
        # the logger closes the parent run at the experiment's end (KILLED after a Ctrl-C,
        # which Tune catches: fit() returns, and the summary lists the unfinished trials)
        results = tuner.fit()
    except BaseException as err:
        client.set_terminated(parent, "KILLED" if isinstance(err, KeyboardInterrupt)
                              else "FAILED")
        raise
    summary = summarize_results(results, sweep.iterations)
    return {"experiment": sweep.name, **summary, "mlflow_uri": store.uri,
            "storage": str(experiment_dir), "parent_run_id": parent}


def summarize_results(results: Iterable[Any], iterations: int) -> dict[str, Any]:
    """The trials' count, errors, nodes and the trials that stopped short of ``iterations``.

    ``Tuner.fit()`` returns, not raises, when SIGINT interrupts it (its state saved for
    ``--resume``): a trial without an error that has not reached ``iterations`` is unfinished.
    """
    results = list(results)
    errors = [str(r.error) for r in results if r.error]
    unfinished = [Path(r.path).name if r.path else "?" for r in results if not r.error
                  and int((r.metrics or {}).get("training_iteration", 0)) < iterations]
    nodes = sorted({str(r.metrics.get("node_id")) for r in results
                    if r.metrics and r.metrics.get("node_id")})
    return {"trials": len(results), "errors": errors, "unfinished": unfinished,
            "node_ids": nodes}


def _open_parent(store: TrackingStore, sweep: SweepConfig):
    """``(client, run id)`` of the sweep's parent run (the same one after ``--resume``)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(store.uri)
    return client, open_sweep_parent(client, store.experiment_id(client, sweep.name),
                                     sweep.name, {"sweep_file": sweep.source})


def _local_cpus() -> float:
    """CPUs of the Ray this process uses: the running one's, else what a local one gets."""
    import ray

    if ray.is_initialized():
        return float(ray.cluster_resources().get("CPU", 0.0))
    return float(os.cpu_count() or 1)


def _local_gpus() -> float:
    """GPUs of the Ray this process uses: the running one's, else what torch sees here."""
    import ray

    if ray.is_initialized():
        return float(ray.cluster_resources().get("GPU", 0.0))
    import torch

    return float(torch.cuda.device_count())


def _check_resources(sweep: SweepConfig, cpus: float, gpus: float | None = None) -> None:
    """Refuse a sweep whose trials can never be scheduled (they would stay PENDING forever):
    every trial needs ``cpus_per_trial`` plus, for a learned method, its fit worker's CPU (and
    GPU, ``async_fit_gpus``)."""
    from cast_rllib.connectors.config import fit_worker_bundle

    for trial in sweep.trials():
        fit = fit_worker_bundle(trial["method"], sweep.redistribution)
        if fit and fit.get("GPU"):
            have = _local_gpus() if gpus is None else gpus
            if fit["GPU"] > have:
                raise ValueError(f"{sweep.source}: a {trial['method']} trial's background fit "
                                 f"asks for {fit['GPU']:g} GPU (redistribution.async_fit_gpus) "
                                 f"and this machine's Ray has {have:g}: run it on a cluster "
                                 "with a GPU node (--address), or fit on the CPU")
        need = sweep.cpus_per_trial + (fit["CPU"] if fit else 0.0)
        if need > cpus:
            detail = (f" + {fit['CPU']:g} for its background fit (redistribution."
                      "async_fit_cpus)" if fit else "")
            raise ValueError(f"{sweep.source}: a {trial['method']} trial needs "
                             f"cpus_per_trial={sweep.cpus_per_trial:g}{detail} = {need:g} CPUs, "
                             f"but Ray has {cpus:g}: lower cpus_per_trial / async_fit_cpus or "
                             "add nodes")


MEANING_FILE = "cast_sweep.json"  # what the trials of a sweep train, checked on --resume


def _meaning(sweep: SweepConfig) -> dict[str, Any]:
    return json.loads(json.dumps({"trials": sweep.trials(), "settings": sweep.trial_settings()}))


def _write_meaning(sweep: SweepConfig, experiment_dir: Path) -> None:
    experiment_dir.mkdir(parents=True, exist_ok=True)
    (experiment_dir / MEANING_FILE).write_text(json.dumps(_meaning(sweep), indent=1))


def _check_same_meaning(sweep: SweepConfig, experiment_dir: Path) -> None:
    """Refuse a ``--resume`` whose YAML changed what the trials train (grid, iterations,
    ppo/redistribution/baselines/rllib/env_config), naming the differences; the operational
    keys (checkpoint_every, max_failures, cpus_per_trial) may change."""
    path = experiment_dir / MEANING_FILE
    if not path.exists():
        return  # a sweep started before this check existed
    saved, now = json.loads(path.read_text()), _meaning(sweep)
    diffs = describe_differences(saved, now)
    if diffs:
        raise ValueError(f"--resume: {sweep.source} changed what the stored sweep's trials "
                         f"train: {'; '.join(diffs[:8])}. Resume with the original config, "
                         "or start a new sweep (another name)")
