"""Learning benchmark: N=3 nonlinear episodic Predator-Prey at a fixed budget (~30 min on 2 CPUs).

cast, cast_l, ca_t, gt and episodic x 3 seeds, run as a sweep (2 trials at a time, MLflow store
under ``--workdir``), then the final evaluation return (mean of the last 3 evaluations) and the
final live Spearman (mean of the last 3 iterations) per method, mean +/- std over seeds.
Learned methods use sign +1 (the orientation of the latent is fixed label-free, see
``CASTConfig.orient_latent``) and asynchronous fits.

    python benchmarks/learning.py [--iterations 40] [--workdir /tmp/cast_learning]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from cast_rllib.report.data import RETURN, SPEARMAN, load_runs
from cast_rllib.tune import parse_sweep, run_sweep

METHODS = ["cast", "cast_l", "ca_t", "gt", "episodic"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--workdir", default="/tmp/cast_learning")
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    workdir = Path(args.workdir)
    sweep = parse_sweep({
        "name": "learning_n3", "iterations": args.iterations, "checkpoint_every": 10,
        "grid": {"method": METHODS, "n_predators": [3], "variant": ["nonlinear"],
                 "seed": list(range(args.seeds)), "sign": [1]},
        "ppo": {"evaluation_interval": 2, "evaluation_episodes": 30},
        "redistribution": {"async_fit": True, "fit_every": 5, "warmup_episodes": 160,
                           "decomposer": {"batch_size": 256}},
    }, source="benchmarks/learning.py")
    run_sweep(sweep, storage_path=workdir / "cast_runs", workdir=workdir, verbose=0)
    runs = load_runs("learning_n3", workdir=workdir)
    print(f"\n{args.iterations} iterations x 2000 env steps, {args.seeds} seeds\n")
    print("| method | final eval return Q | final Spearman (individual) | runs |")
    print("|---|---|---|---|")
    for method in METHODS:
        sel = [r for r in runs if r.method == method]
        ret = [r.final(RETURN, last=3) for r in sel]
        rho = [r.final(SPEARMAN, last=3) for r in sel]
        fmt = lambda v: (f"{np.mean(v):.2f} ± {np.std(v):.2f}"  # noqa: E731
                         if v and all(math.isfinite(x) for x in v) else "—")
        print(f"| {method} | {fmt(ret)} | {fmt(rho)} | {len(sel)} |")


if __name__ == "__main__":
    main()
