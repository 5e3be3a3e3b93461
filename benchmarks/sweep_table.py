"""Shared by the sweep-based benchmarks: run a sweep, then print final metrics per method."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cast_rllib.report.data import SPEARMAN, load_runs
from cast_rllib.report.summaries import final_return
from cast_rllib.tune import run_sweep


def run_and_tabulate(sweep, workdir: Path, methods: list[str], variants: list[str]) -> None:
    """Run ``sweep`` (MLflow store under ``workdir``), then :func:`tabulate` it."""
    run_sweep(sweep, storage_path=workdir / "cast_runs", workdir=workdir, verbose=0)
    tabulate([sweep.name], workdir, methods, variants, sweep.iterations)


def tabulate(experiments: list[str], workdir: Path, methods: list[str], variants: list[str],
             iterations: int) -> None:
    """Per variant and method, over the FINISHED runs of ``experiments``: the final evaluation
    return (mean of the last 3 evaluations) and the final live Spearman (mean of the last 3
    iterations), mean +/- std over seeds."""
    runs = [r for name in experiments for r in load_runs(name, workdir=workdir)
            if r.status == "FINISHED"]
    seeds = sorted({r.seed for r in runs})
    print(f"\n{iterations} iterations x 2000 env steps, seeds {seeds}\n")
    print("| variant | method | final eval return Q | final Spearman (individual) | runs |")
    print("|---|---|---|---|---|")
    for variant in variants:
        for method in methods:
            sel = [r for r in runs if r.method == method and r.variant == variant]
            ret = [final_return(r, last=3) for r in sel]  # the last 3 evaluations
            rho = [r.final(SPEARMAN, last=3) for r in sel]
            print(f"| {variant} | {method} | {_fmt(ret)} | {_fmt(rho)} | {len(sel)} |")


def _fmt(values: list[float]) -> str:
    if not values or not all(math.isfinite(v) for v in values):
        return "—"
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}"
