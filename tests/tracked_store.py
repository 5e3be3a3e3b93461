"""A small finished sweep in a real MLflow store (sqlite + artifact folder), written by the
project's ``MLflowTrialLogger`` driven the way Tune drives it, for the tests that read a store
as a researcher would (report page, MLflow server). Nothing is trained: the metrics are fixed,
seeded values, so a test knows exactly what the store must hold."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "tune_configs" / "smoke.yaml"
METRICS = ("eval/episode_return_mean", "train/episode_return_mean",
           "decomposition/spearman_individual", "env_steps")


@dataclass
class TrackedStore:
    """Where the store is and what was logged into it."""

    workdir: Path
    uri: str
    experiment: str
    axes: dict[str, dict]  # trial id -> its grid point (method, n_predators, ...)
    logged: dict[str, dict[str, list[tuple[int, float]]]]  # trial id -> metric -> (step, value)


def write_store(workdir: Path, experiment: str = "smoke", iterations: int = 3,
                seed: int = 0) -> TrackedStore:
    """The smoke sweep's four trials (``tune_configs/smoke.yaml``), ``iterations`` results
    each, logged with the sweep's own logger and trial configs, then finished."""
    from ray.tune.experiment import Trial

    from cast_rllib.envs import PredatorPreyEnv
    from cast_rllib.tracking import MLflowTrialLogger, TrackingStore
    from cast_rllib.tune import load_sweep

    sweep = load_sweep(SMOKE, {"name": experiment, "iterations": iterations})
    store = TrackingStore.resolve(None, workdir)
    logger = MLflowTrialLogger(store.uri, experiment, store.artifact_root,
                               tags={"git_commit": "tracked-store", "sweep_file": str(SMOKE)})
    trials = [Trial("CASTTrainable", config={"trial": axes, "settings": sweep.trial_settings()},
                    trial_id=f"trk{i:05d}", stub=True) for i, axes in enumerate(sweep.trials())]
    rng = np.random.default_rng(seed)
    logged: dict[str, dict[str, list[tuple[int, float]]]] = {t.trial_id: {} for t in trials}
    logger.setup()
    for trial in trials:
        logger.log_trial_start(trial)
    for it in range(1, iterations + 1):
        for trial in trials:
            axes = trial.config["trial"]
            result = {"training_iteration": it, "env_steps": 2000 * it,
                      "time_total_s": 1.5 * it,
                      "eval/episode_return_mean": float(rng.normal(-40 + 5 * it, 3)),
                      "train/episode_return_mean": float(rng.normal(-45 + 5 * it, 3)),
                      "eval/catches_per_episode": float(rng.uniform(0.0, 3.0)),
                      "decomposition/spearman_individual": float(rng.uniform(0.2, 0.9))}
            if axes["method"] == "cast":  # a learned reward's catch share (episodic: none)
                result["decomposition/catch_share"] = float(rng.uniform(0.1, 0.6))
            for key, value in result.items():
                logged[trial.trial_id].setdefault(key, []).append((it, float(value)))
            if axes["method"] == "cast":
                obs_dims = len(PredatorPreyEnv(n_predators=axes["n_predators"])
                               .spec.predator_obs_labels())
                soft = rng.uniform(size=(axes["n_predators"], obs_dims))
                result["artifacts/causal_mask"] = {"soft": soft.tolist(),
                                                   "hard": (soft > 0.5).astype(int).tolist(),
                                                   "iteration": it}
            logger.log_trial_result(it, trial, result)
    for trial in trials:
        trial.set_status(Trial.TERMINATED)  # as Tune does before the trial's end callback
        logger.log_trial_end(trial)
    logger.on_experiment_end(trials)
    return TrackedStore(workdir=workdir, uri=store.uri, experiment=experiment,
                        axes={t.trial_id: dict(t.config["trial"]) for t in trials},
                        logged=logged)
