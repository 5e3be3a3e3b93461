"""Learning benchmark: N=3 nonlinear episodic Predator-Prey at a fixed budget (~30 min on 2 CPUs).

cast, cast_l, ca_t, gt and episodic x 3 seeds, run as a sweep (2 trials at a time, MLflow store
under ``--workdir``), then the final evaluation return (mean of the last 3 evaluations) and the
final live Spearman (mean of the last 3 iterations) per method, mean +/- std over seeds.
Learned methods use sign +1 (the orientation of the latent is fixed label-free, see
``CASTConfig.orient_latent``), the default pipelined background fits and ``fit_every`` 5.

    python benchmarks/learning.py [--iterations 40] [--workdir /tmp/cast_learning]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sweep_table import run_and_tabulate

from cast_rllib.tune import parse_sweep

METHODS = ["cast", "cast_l", "ca_t", "gt", "episodic"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--workdir", default="/tmp/cast_learning")
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    sweep = parse_sweep({
        "name": "learning_n3", "iterations": args.iterations, "checkpoint_every": 10,
        "grid": {"method": METHODS, "n_predators": [3], "variant": ["nonlinear"],
                 "seed": list(range(args.seeds)), "sign": [1]},
        "ppo": {"evaluation_interval": 2, "evaluation_episodes": 30},
        "redistribution": {"fit_every": 5, "warmup_episodes": 160},
    }, source="benchmarks/learning.py")
    run_and_tabulate(sweep, Path(args.workdir), METHODS, ["nonlinear"])


if __name__ == "__main__":
    main()
