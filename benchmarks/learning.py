"""Learning benchmark: episodic Predator-Prey (N=3 by default) at 500k env steps per trial.

A sweep (MLflow store under ``--workdir``) of ``--methods`` x ``--variants`` x ``--seeds``,
sign +1, 250 iterations of 2000 env steps, greedy evaluation on 30 episodes every 10
iterations, the project's defaults unless ``--redistribution`` overrides them; then per
variant and method, mean +/- std over seeds of

* the final evaluation return (mean of the last 5 evaluations),
* the live Spearman of the redistributed against the true individual reward (mean of the last
  50 iterations; ground truth for the metric only),
* the catch attribution (on catch steps, how often a catching predator gets the team's
  largest redistributed reward; mean of the last 50 iterations; chance ~1/3 at N=3),
* the share of the episodic -> gt gap closed by the final return.

Trials run as Ray schedules them on the machine: a CAST trial takes both CPUs of a 2-CPU
machine (its fit worker holds one), so learned methods run one at a time.

    python benchmarks/learning.py [--methods cast gt episodic] [--variants nonlinear]
        [--seeds 0 1 2] [--iterations 250] [--n-predators 3] [--workdir /tmp/cast_learning]
        [--name NAME] [--redistribution '{"ready_r2": 0.5}']

(the issue's N=6 row: ``--n-predators 6 --iterations 500``, 1M env steps).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from cast_rllib.report.data import RETURN, SPEARMAN, load_runs, select_runs
from cast_rllib.tune import parse_sweep, run_sweep

METHODS = ["cast", "cast_l", "ca_t", "gt", "episodic"]
# the oracle rows: PPO on rewards from the env's ground truth (ablations, never a reward model)
ORACLES = ["gt_team", "gt_trans", "gt_rank"]
ATTRIBUTION = "decomposition/catch_attribution"


def _fmt(values: list[float]) -> str:
    values = [v for v in values if math.isfinite(v)]
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}" if values else "—"


def tabulate(name: str, workdir: Path, methods: list[str], variants: list[str]) -> None:
    runs = select_runs(load_runs(name, workdir=workdir, keys=(RETURN, SPEARMAN, ATTRIBUTION))).runs
    print(f"\n{name}: seeds {sorted({r.seed for r in runs})}\n")
    print("| variant | method | final eval return | live Spearman (last 50) "
          "| catch attribution (last 50) | gap closed | runs |\n|---|---|---|---|---|---|---|")
    for variant in variants:
        finals = {m: [r.final(RETURN, last=5) for r in runs
                      if r.method == m and r.variant == variant] for m in methods}
        base, top = (np.mean(finals.get(k) or [np.nan]) for k in ("episodic", "gt"))
        for method in methods:
            sel = [r for r in runs if r.method == method and r.variant == variant]
            gap = (np.mean(finals[method]) - base) / (top - base) if finals[method] else np.nan
            print(f"| {variant} | {method} | {_fmt(finals[method])} | "
                  f"{_fmt([r.final(SPEARMAN, last=50) for r in sel])} | "
                  f"{_fmt([r.final(ATTRIBUTION, last=50) for r in sel])} | "
                  f"{'' if not math.isfinite(gap) else f'{100 * gap:.0f} %'} | {len(sel)} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--methods", nargs="+", default=METHODS + ORACLES)
    ap.add_argument("--variants", nargs="+", default=["nonlinear", "linear"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--iterations", type=int, default=250, help="of 2000 env steps each")
    ap.add_argument("--n-predators", type=int, default=3, choices=[3, 6, 15])
    ap.add_argument("--workdir", default="/tmp/cast_learning")
    ap.add_argument("--name", default="learning_n3")
    ap.add_argument("--redistribution", default="{}", help="JSON RedistributionConfig overrides")
    ap.add_argument("--table-only", action="store_true", help="tabulate a finished sweep")
    args = ap.parse_args()
    workdir = Path(args.workdir)
    if not args.table_only:
        sweep = parse_sweep({
            "name": args.name, "iterations": args.iterations, "checkpoint_every": 50,
            "grid": {"method": args.methods, "n_predators": [args.n_predators],
                     "variant": args.variants, "seed": args.seeds, "sign": [1]},
            "ppo": {"evaluation_interval": 10, "evaluation_episodes": 30},
            "redistribution": json.loads(args.redistribution),
        }, source="benchmarks/learning.py")
        run_sweep(sweep, storage_path=workdir / "cast_runs", workdir=workdir, verbose=0)
    tabulate(args.name, workdir, args.methods, args.variants)


if __name__ == "__main__":
    main()
