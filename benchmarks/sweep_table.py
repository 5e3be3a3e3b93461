"""Shared by the sweep-based benchmarks: run a sweep, then print final metrics per method."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cast_rllib.report.data import RETURN, SPEARMAN, load_runs
from cast_rllib.tune import run_sweep


def run_and_tabulate(sweep, workdir: Path, methods: list[str], variants: list[str]) -> None:
    """Run ``sweep`` (2 trials at a time, MLflow store under ``workdir``) and print, per
    variant and method, the final evaluation return (mean of the last 3 evaluations) and the
    final live Spearman (mean of the last 3 iterations), mean +/- std over seeds."""
    run_sweep(sweep, storage_path=workdir / "cast_runs", workdir=workdir, verbose=0)
    runs = load_runs(sweep.name, workdir=workdir)
    seeds = sorted({r.seed for r in runs})
    print(f"\n{sweep.iterations} iterations x 2000 env steps, seeds {seeds}\n")
    print("| variant | method | final eval return Q | final Spearman (individual) | runs |")
    print("|---|---|---|---|---|")
    for variant in variants:
        for method in methods:
            sel = [r for r in runs if r.method == method and r.variant == variant]
            ret = [r.final(RETURN, last=3) for r in sel]
            rho = [r.final(SPEARMAN, last=3) for r in sel]
            print(f"| {variant} | {method} | {_fmt(ret)} | {_fmt(rho)} | {len(sel)} |")


def _fmt(values: list[float]) -> str:
    if not values or not all(math.isfinite(v) for v in values):
        return "—"
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}"
