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

import numpy as np

from cast_rllib.report.data import RETURN, RunData

FORMAT = 1
THIN = 10  # keep every 10th iteration of a per-iteration metric (the evaluation's cadence)
SPARSE_KEYS = (RETURN, "eval/episode_return_std", "eval/catches_per_episode")  # kept whole


def _thinned(key: str, steps: np.ndarray, values: np.ndarray, thin: int
             ) -> tuple[list[int], list[float | None]]:
    keep = np.isfinite(values) if key in SPARSE_KEYS else (steps % thin == 0) | (
        steps == (steps.max() if steps.size else 0))
    return ([int(s) for s in steps[keep]],
            [None if not math.isfinite(v) else float(f"{v:.6g}") for v in values[keep]])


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
         "history": {key: _thinned(key, *r.history[key], thin) for key in sorted(r.history)}}
        for r in runs]}
    with gzip.open(path, "wt", encoding="utf-8") as fh:
        json.dump(doc, fh, separators=(",", ":"))
    return path


def load_results(*paths: str | Path) -> list[RunData]:
    """The runs of one or more :func:`export_results` files."""
    runs = []
    for path in paths:
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            doc = json.load(fh)
        if doc.get("format") != FORMAT:
            raise ValueError(f"{path}: results format {doc.get('format')!r}, this version "
                             f"reads {FORMAT}")
        for entry in doc["runs"]:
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
