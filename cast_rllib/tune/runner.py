"""``run_sweep``: a sweep YAML on Ray Tune, tracked in MLflow, resumable after a kill."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from cast_rllib.ray_session import ensure_ray
from cast_rllib.tracking import MLflowTrialLogger, TrackingStore, git_commit
from cast_rllib.tune.schema import SweepConfig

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
    storage = Path(storage_path).resolve()
    experiment_dir = storage / sweep.name
    if resume and not tune.Tuner.can_restore(str(experiment_dir)):
        raise ValueError(f"--resume: no restorable sweep in {experiment_dir}")
    if not resume and experiment_dir.exists():
        raise ValueError(f"{experiment_dir} exists: pass --resume to finish that sweep, or "
                         "change the sweep name / storage path")
    ensure_ray(address)
    register()
    trainable = tune.with_resources(CASTTrainable, trial_resources(sweep.cpus_per_trial))
    if resume:
        tuner = tune.Tuner.restore(str(experiment_dir), trainable=trainable,
                                   resume_unfinished=True, resume_errored=True)
    else:
        logger = MLflowTrialLogger(store.uri, sweep.name, store.artifact_root,
                                   tags={"git_commit": git_commit(), "sweep_file": sweep.source})
        reporter = CLIReporter(metric_columns=PROGRESS_METRICS, parameter_columns=PROGRESS_PARAMS,
                               max_report_frequency=30)
        tuner = tune.Tuner(
            trainable,
            param_space={"trial": tune.grid_search(sweep.trials()),
                         "settings": sweep.trial_settings()},
            run_config=tune.RunConfig(
                name=sweep.name, storage_path=str(storage),
                stop={"training_iteration": sweep.iterations},
                checkpoint_config=tune.CheckpointConfig(
                    checkpoint_frequency=sweep.checkpoint_every, checkpoint_at_end=True,
                    num_to_keep=2),
                failure_config=tune.FailureConfig(max_failures=sweep.max_failures),
                callbacks=[logger], progress_reporter=reporter, verbose=verbose),
        )
    results = tuner.fit()
    errors = [str(r.error) for r in results if r.error]
    nodes = sorted({str(r.metrics.get("node_id")) for r in results
                    if r.metrics and r.metrics.get("node_id")})
    return {"experiment": sweep.name, "trials": len(results), "errors": errors,
            "mlflow_uri": store.uri, "storage": str(experiment_dir), "node_ids": nodes}
