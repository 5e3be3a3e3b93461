"""Read a sweep back from the MLflow store (``search_runs`` + metric histories) only."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cast_rllib.tracking import TrackingStore

RETURN = "eval/episode_return_mean"
SPEARMAN = "decomposition/spearman_individual"
# the share of a catching predator's episode reward on its catch steps (live, evaluation only;
# decomposition.metrics.catch_credit)
CATCH_SHARE = "decomposition/catch_share"
CATCHES = "eval/catches_per_episode"  # the greedy policy's catches, any method
STEPS = "env_steps"
TIME = "time_total_s"  # Tune's clock: the trial's step() calls only
WALL = "wall_total_s"  # the trial's wall clock (:func:`wall_history`; decision "wall-clock")


@dataclass
class RunData:
    run_id: str
    method: str
    n_predators: int
    variant: str
    seed: int
    sign: int
    status: str
    start_time: int = 0  # ms since the epoch (MLflow's run start)
    history: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # step, value
    causal_mask: dict | None = None

    def curve(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        return self.history.get(key, (np.zeros(0), np.zeros(0)))

    def final(self, key: str, last: int = 1) -> float:
        """Mean of the last ``last`` finite values of ``key`` (NaN if none)."""
        _, values = self.curve(key)
        values = values[np.isfinite(values)]
        return float(values[-last:].mean()) if values.size else math.nan

    def upto(self, env_steps: float) -> RunData:
        """The run as it stood at ``env_steps`` env steps: every history cut after the last
        iteration logged at or before them. A run that trained beyond them loses its causal
        mask (the artifact is the end of the run's), one that did not is itself."""
        iters, steps = self.curve(STEPS)
        ok = np.isfinite(steps) & (steps <= env_steps)
        if ok.all():
            return self
        last = iters[ok].max() if ok.any() else 0
        return replace(self, causal_mask=None, history={
            key: (x[x <= last], y[x <= last]) for key, (x, y) in self.history.items()})


def _per_step(points) -> tuple[np.ndarray, np.ndarray]:
    """A metric's MLflow points as one value per step: the last one logged (a restored trial
    may log a replayed step twice; the later value belongs to the continued run)."""
    by_step: dict[int, float] = {}
    for m in sorted(points, key=lambda m: (m.step, m.timestamp)):
        by_step[m.step] = m.value
    steps = np.array(sorted(by_step), dtype=np.int64)
    return steps, np.array([by_step[s] for s in steps], dtype=np.float64)


def wall_history(points) -> tuple[np.ndarray, np.ndarray]:
    """The trial's wall clock ``[steps, seconds]`` from the MLflow points of its
    ``time_total_s``, which Tune counts inside ``step()`` only: checkpoints (the buffer's save,
    and a wait for a background fit that cannot be replayed, decision "fit-replay") and
    logging fall between two results (decision "wall-clock").
    Between consecutive iterations it advances by the time between their logging (at least
    the iteration's own ``time_total_s``); at the first iteration and the first after a
    restore (a step that does not follow the one logged before it) by the iteration's own
    time, so downtime and replayed iterations do not count. Points without timestamps (an
    imported results file) give Tune's clock."""
    wall: dict[int, float] = {}
    clock: dict[int, float] = {}
    prev = None
    for p in sorted(points, key=lambda m: (m.timestamp, m.step)):
        own = p.value - clock.get(p.step - 1, 0.0)
        advance = own
        if prev is not None and p.step == prev.step + 1:
            advance = max((p.timestamp - prev.timestamp) / 1000.0, own)
        wall[p.step] = wall.get(p.step - 1, 0.0) + advance
        clock[p.step], prev = p.value, p
    steps = np.array(sorted(wall), dtype=np.int64)
    return steps, np.array([wall[s] for s in steps], dtype=np.float64)


def load_runs(experiment: str, tracking_uri: str | None = None, workdir: str | Path = ".",
              keys: tuple[str, ...] | None = (RETURN, SPEARMAN, STEPS)) -> list[RunData]:
    """All trial runs of ``experiment`` (the report's own runs excluded), with the
    histories of ``keys`` (None: every metric each run logged)."""
    import mlflow
    from mlflow.tracking import MlflowClient

    store = TrackingStore.resolve(tracking_uri, workdir)
    store.check_reachable()
    client = MlflowClient(store.uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        names = [e.name for e in client.search_experiments()]
        raise ValueError(f"no MLflow experiment {experiment!r} in {store.uri}; found {names}")
    mlflow.set_tracking_uri(store.uri)
    runs = []
    for run in client.search_runs([exp.experiment_id], filter_string="tags.trial_id != ''",
                                  max_results=50_000):
        tags = run.data.tags
        try:
            data = RunData(run_id=run.info.run_id, method=tags["method"],
                           n_predators=int(tags["n_predators"]), variant=tags["variant"],
                           seed=int(tags["seed"]), sign=int(tags["sign"]), status=run.info.status,
                           start_time=int(run.info.start_time or 0))
        except (KeyError, ValueError):
            continue  # not a trial run of this platform
        points: dict[str, list] = {}  # each metric's history fetched once

        def fetch(key: str) -> list:
            if key not in points:
                points[key] = client.get_metric_history(data.run_id, key)
            return points[key]
        derive = WALL not in run.data.metrics  # an imported run logged it
        for key in sorted(run.data.metrics) if keys is None else keys:
            if not (key == WALL and derive):
                data.history[key] = _per_step(fetch(key))
        if derive and TIME in run.data.metrics and (keys is None or WALL in keys):
            data.history[WALL] = wall_history(fetch(TIME))
        data.causal_mask = _mask_artifact(client, data.run_id)
        runs.append(data)
    return runs


def _mask_artifact(client, run_id: str) -> dict | None:
    try:
        names = [a.path for a in client.list_artifacts(run_id)]
        if "causal_mask.json" not in names:
            return None
        path = client.download_artifacts(run_id, "causal_mask.json")
        return json.loads(Path(path).read_text())
    except Exception:  # noqa: BLE001 - a missing/corrupt artifact is a gap, not a crash
        return None


@dataclass
class RunSelection:
    """The runs a report reads: FINISHED ones, one per trial; and what was left out."""

    runs: list[RunData]
    unfinished: dict[str, int]  # status -> runs left out (RUNNING, FAILED, KILLED, ...)
    duplicates: int  # FINISHED runs of a trial that has a later FINISHED run (left out)

    def describe(self) -> str:
        parts = [f"{len(self.runs)} finished runs used"]
        if self.unfinished:
            parts.append("left out as not finished: " + ", ".join(
                f"{k} {v}" for k, v in sorted(self.unfinished.items())))
        if self.duplicates:
            parts.append(f"{self.duplicates} duplicate runs of the same trial (method, N, "
                         "variant, seed, sign) left out, the latest of each kept")
        return "; ".join(parts)


def select_runs(runs: list[RunData]) -> RunSelection:
    """FINISHED runs only, the latest per (method, N, variant, seed, sign)."""
    unfinished: dict[str, int] = {}
    latest: dict[tuple, RunData] = {}
    duplicates = 0
    for run in runs:
        if run.status != "FINISHED":
            unfinished[run.status] = unfinished.get(run.status, 0) + 1
            continue
        key = (run.method, run.n_predators, run.variant, run.seed, run.sign)
        if key in latest:
            duplicates += 1
            if run.start_time <= latest[key].start_time:
                continue
        latest[key] = run
    return RunSelection(list(latest.values()), unfinished, duplicates)
