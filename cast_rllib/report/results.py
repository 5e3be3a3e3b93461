"""Committed results: the metric histories of finished runs as one compressed JSON file.

A sweep's MLflow store lives on the machine that ran it; ``export_results`` writes its runs'
histories (the axes, the status, each metric as ``[steps, values]``; per-iteration metrics
thinned to every ``thin``-th iteration, evaluation points kept whole) to a ``.json.gz`` file
of a few KB per run that can be committed, and ``load_results`` reads them back as the same
:class:`~cast_rllib.report.data.RunData` the report builds from, so a committed figure or table
can be rebuilt on any machine.
"""

from __future__ import annotations

import gzip
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from cast_rllib.report.data import RETURN, RunData

FORMAT = 1
THIN = 10  # keep every 10th iteration of a per-iteration metric (the evaluation's cadence)
SPARSE_KEYS = (RETURN, "eval/episode_return_std", "eval/catches_per_episode")  # kept whole


def _thinned(key: str, steps: np.ndarray, values: np.ndarray, thin: int,
             evaluated: np.ndarray) -> tuple[list[int], list[float | None]]:
    """An evaluation metric whole; another metric every ``thin``-th step, at its last step
    and at every ``evaluated`` step (so that each evaluation keeps its env steps)."""
    keep = np.isfinite(values) if key in SPARSE_KEYS else (steps % thin == 0) | (
        steps == (steps.max() if steps.size else 0)) | np.isin(steps, evaluated)
    return ([int(s) for s in steps[keep]],
            [None if not math.isfinite(v) else float(f"{v:.6g}") for v in values[keep]])


def _evaluated(run: RunData) -> np.ndarray:
    """The steps at which any evaluation metric of ``run`` has a value."""
    steps = [s[np.isfinite(v)] for key, (s, v) in run.history.items() if key in SPARSE_KEYS]
    return np.unique(np.concatenate(steps)) if steps else np.zeros(0, dtype=np.int64)


def export_results(runs: Iterable[RunData], path: str | Path, *, source: str = "",
                   thin: int = THIN) -> Path:
    """Write ``runs`` (their axes, status and every history they hold) to ``path``
    (gzip-compressed JSON); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"format": FORMAT, "source": source, "thin": thin, "runs": [
        {"run_id": r.run_id, "method": r.method, "n_predators": r.n_predators,
         "variant": r.variant, "seed": r.seed, "sign": r.sign, "status": r.status,
         "start_time": r.start_time,
         "history": {key: _thinned(key, *r.history[key], thin, _evaluated(r))
                     for key in sorted(r.history)}}
        for r in runs]}
    # no timestamp in the gzip header: the same runs give the same bytes (a re-export that
    # changes nothing leaves a committed file as it is)
    data = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    path.write_bytes(gzip.compress(data, mtime=0))
    return path


def trial_key(run: RunData) -> tuple[str, int, str, int, int]:
    """A run's trial: its axes (method, n_predators, variant, seed, sign)."""
    return run.method, run.n_predators, run.variant, run.seed, run.sign


def finished_trials(runs: Iterable[RunData], iterations: int) -> list[dict[str, Any]]:
    """The axes of the ``runs`` that FINISHED after at least ``iterations`` training
    iterations (what ``cast-rllib sweep --skip-done`` leaves out)."""
    out = []
    for run in runs:
        _, done = run.curve("training_iteration")
        if run.status == "FINISHED" and done.size and np.nanmax(done) >= iterations:
            out.append(dict(zip(("method", "n_predators", "variant", "seed", "sign"),
                                trial_key(run))))
    return out


def export_merged(runs: list[RunData], path: str | Path, *, source: str) -> tuple[Path, int]:
    """``export_results`` of ``runs`` to ``path``, keeping the runs of an existing ``path``
    (results of the same ``source``) whose trials ``runs`` lacks: one file accumulates a
    sweep that ran over several machines (``sweep --skip-done``). Returns the path and the
    number of runs kept from the old file."""
    path = Path(path)
    kept: list[RunData] = []
    if path.exists():
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            held = json.load(fh).get("source")
        if held != source:
            raise ValueError(f"{path} holds results of {held!r}, not of {source!r}: export "
                             "to another file")
        new = {trial_key(r) for r in runs}
        kept = [r for r in load_results(path) if trial_key(r) not in new]
    return export_results(kept + list(runs), path, source=source), len(kept)


def load_results(*paths: str | Path) -> list[RunData]:
    """The runs of one or more :func:`export_results` files. A path may name the methods to
    take from its file after a colon, ``FILE.json.gz:gt,episodic`` (to draw one method's runs
    from one file and the others' from another); a method the file does not hold is an
    error."""
    runs = []
    for spec in paths:
        path, wanted = _selection(spec)
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            doc = json.load(fh)
        if doc.get("format") != FORMAT:
            raise ValueError(f"{path}: results format {doc.get('format')!r}, this version "
                             f"reads {FORMAT}")
        held = {entry["method"] for entry in doc["runs"]}
        missing = sorted(set(wanted or ()) - held)
        if missing:
            raise ValueError(f"{path} holds no runs of method(s) {missing}; it holds "
                             f"{sorted(held)}")
        for entry in doc["runs"]:
            if wanted is not None and entry["method"] not in wanted:
                continue
            run = RunData(run_id=entry["run_id"], method=entry["method"],
                          n_predators=int(entry["n_predators"]), variant=entry["variant"],
                          seed=int(entry["seed"]), sign=int(entry["sign"]),
                          status=entry["status"], start_time=int(entry["start_time"]))
            for key, (steps, values) in entry["history"].items():
                run.history[key] = (np.asarray(steps, dtype=np.int64),
                                    np.array([math.nan if v is None else v for v in values],
                                             dtype=np.float64))
            runs.append(run)
    return runs


def _selection(spec: str | Path) -> tuple[Path, set[str] | None]:
    """``FILE.json.gz[:method,...]`` -> the file and the methods to take (None: all)."""
    text = str(spec)
    head, sep, tail = text.rpartition(":")
    if sep and head.endswith(".json.gz") and tail:
        return Path(head), {m.strip() for m in tail.split(",") if m.strip()}
    return Path(text), None


def import_results(runs: list[RunData], experiment: str, tracking_uri: str | None = None,
                   workdir: str | Path = ".") -> int:
    """Import ``runs`` (from :func:`load_results`) into the MLflow store as a sweep:
    experiment ``experiment`` with a parent run and one FINISHED trial run per run (tagged
    with its axes and its original id as ``trial_id``, its histories as metrics), so that
    ``cast-rllib report`` builds its figures and tables from them. Refuses an experiment that
    already holds trial runs. Returns the number of runs imported."""
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    from cast_rllib.tracking import TrackingStore, open_sweep_parent
    from cast_rllib.tracking.metadata import MLFLOW_PARENT_RUN_ID, run_name

    store = TrackingStore.resolve(tracking_uri, workdir)
    store.check_writable()
    if store.trial_run_count(experiment):
        raise ValueError(f"MLflow experiment {experiment!r} in {store.uri} already holds trial "
                         "runs: import the results under another --experiment name")
    client = MlflowClient(store.uri)
    experiment_id = store.experiment_id(client, experiment)
    parent = open_sweep_parent(client, experiment_id, experiment, {"imported": "true"})
    for run in runs:
        axes = {"method": run.method, "n_predators": run.n_predators, "variant": run.variant,
                "seed": run.seed, "sign": run.sign}
        created = client.create_run(experiment_id, run_name=run_name(axes), tags={
            **{k: str(v) for k, v in axes.items()}, "trial_id": run.run_id,
            "imported": "true", MLFLOW_PARENT_RUN_ID: parent})
        metrics = [Metric(key, float(value), 0, int(step)) for key, (steps, values)
                   in run.history.items() for step, value in zip(steps, values)
                   if math.isfinite(value)]
        for start in range(0, len(metrics), 1000):  # MLflow's batch limit
            client.log_batch(created.info.run_id, metrics=metrics[start:start + 1000])
        client.set_terminated(created.info.run_id, run.status)
    client.set_terminated(parent, "FINISHED")
    return len(runs)
