"""Baselines benchmark: final evaluation return of CAST, STAS, QMIX, COMA, SQDDPG, GT and the
raw episodic reward on N=3 linear and nonlinear Predator-Prey, 3 seeds, at the fixed budget of
``tune_configs/baselines.yaml`` (40k env steps per trial; ~1 h on 2 CPUs, 2 trials at a time).

    python benchmarks/baselines.py [--iterations 20] [--workdir /tmp/cast_baselines]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sweep_table import run_and_tabulate, tabulate

from cast_rllib.tune import load_sweep

CONFIG = Path(__file__).resolve().parents[1] / "tune_configs" / "baselines.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--iterations", type=int, default=None, help="override the YAML's")
    ap.add_argument("--workdir", default="/tmp/cast_baselines")
    ap.add_argument("--methods", default=None, help="comma-separated subset of the YAML's")
    ap.add_argument("--variants", default=None, help="comma-separated subset of the YAML's")
    ap.add_argument("--name", default=None, help="experiment name (default: the YAML's)")
    ap.add_argument("--table-only", default=None, metavar="EXPERIMENTS",
                    help="comma-separated experiments in --workdir: print their joint table")
    ap.add_argument("--cpus-per-trial", type=float, default=None,
                    help="2 runs one trial at a time on 2 CPUs (when a core is busy)")
    args = ap.parse_args()
    overrides = {"iterations": args.iterations} if args.iterations else {}
    if args.cpus_per_trial:
        overrides["cpus_per_trial"] = args.cpus_per_trial
    if args.name:
        overrides["name"] = args.name
    grid = {}
    if args.methods:
        grid["method"] = args.methods.split(",")
    if args.variants:
        grid["variant"] = args.variants.split(",")
    if grid:
        overrides["grid"] = grid
    sweep = load_sweep(CONFIG, overrides)
    if args.table_only:
        full = load_sweep(CONFIG)
        tabulate(args.table_only.split(","), Path(args.workdir), full.grid["method"],
                 full.grid["variant"], sweep.iterations)
        return
    run_and_tabulate(sweep, Path(args.workdir), sweep.grid["method"], sweep.grid["variant"])


if __name__ == "__main__":
    main()
