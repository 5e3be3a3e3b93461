"""Learning benchmark: episodic Predator-Prey (N=3 by default), read at 500k / 1M / 2M env steps.

A sweep (MLflow store under ``--workdir``) of ``--methods`` x ``--variants`` x ``--seeds``,
sign +1, ``--iterations`` of 2000 env steps (1000 = the paper's 2M), greedy evaluation on 30
episodes every 10 iterations, the project's defaults unless ``--redistribution`` overrides
them; then, at each horizon of ``--at`` that the runs reached, per variant and method, mean
+/- std over seeds of

* the final evaluation return (mean of the last 5 evaluations up to the horizon) and the mean
  evaluation return over the run (the area under the learning curve), each with the share of
  the episodic -> gt gap it closes (against the same table's episodic and gt rows),
* the late fall: the best earlier 200k-step window's mean return minus the last window's,
* the live Spearman of the redistributed against the true individual reward, the catch
  attribution (how often a catching predator gets the team's largest redistributed reward;
  chance ~1/3 at N=3), the catch credit (the catcher's reward as a z-score of its own, and the
  share of its episode reward on catch steps): means over the last 100k env steps
  (every iteration from a store, every 10th from a results file), ground truth for the
  metrics only,
* the wall time of a trial to the horizon.

Trials run as Ray schedules them on the machine: a CAST trial takes both CPUs of a 2-CPU
machine (its fit worker holds one), so learned methods run one at a time.

    python benchmarks/learning.py [--methods cast gt episodic] [--variants nonlinear]
        [--seeds 0 1 2] [--iterations 1000] [--n-predators 3] [--workdir /tmp/cast_learning]
        [--name NAME] [--redistribution '{"trans_steps": 80}'] [--resume]
        [--export FILE.json.gz]
    python benchmarks/learning.py --results FILE.json.gz [...] [--figure F.png]

(``--resume`` finishes an interrupted sweep of the same name; ``--export`` writes its runs'
metric histories to a file to commit, under the benchmarks' results folder, from which ``--results`` rebuilds the tables and the
learning-curve figure on any machine.)
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from cast_rllib.report import summaries as S
from cast_rllib.report.comparison import comparison, table
from cast_rllib.report.data import RETURN, RunData, load_runs, select_runs
from cast_rllib.report.figures import curves_figure
from cast_rllib.report.results import export_results, load_results
from cast_rllib.tune import parse_sweep, run_sweep

METHODS = ["cast", "cast_l", "ca_t", "gt", "episodic"]
# the oracle rows: PPO on rewards from the env's ground truth (ablations, never a reward model)
ORACLES = ["gt_team", "gt_trans", "gt_rank"]
METRICS = {"live Spearman": "decomposition/spearman_individual",
           "catch attribution": "decomposition/catch_attribution",
           "catch credit z": "decomposition/catch_credit_z",
           "catch share": "decomposition/catch_share"}
HORIZONS = [500_000, 1_000_000, 2_000_000]
CORR = "decomposition/return_corr"


def _fmt(values: list[float], digits: int = 2) -> str:
    values = [v for v in values if math.isfinite(v)]
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}" if values else "—"


def tabulate(runs: list[RunData], methods: list[str], variants: list[str],
             horizons: list[int]) -> None:
    """The comparison (report.comparison: both summaries, ranks, gap closed, wall time) at
    each horizon the runs reached, with the late fall and the live metrics beside."""
    print(f"\nseeds {sorted({r.seed for r in runs})}")
    for h in horizons:
        at = [r for r in runs if S.reached(r, h) and r.variant in variants]
        if not at:
            continue
        print(f"\n### at {h / 1e6:g}M env steps\n")
        print("| N | variant | method | final return | rank | gap closed | mean return | rank "
              "| gap closed | late fall | " + " | ".join(METRICS) + " | wall s | runs |")
        print("|" + "---|" * (12 + len(METRICS)))
        for row, cells in zip(rows := comparison(at, methods, h), table(rows)):
            sel = [r for r in at if (r.n_predators, r.variant, r.method) ==
                   (row.n_predators, row.variant, row.method)]
            falls = _fmt([S.late_fall(S.window_means(r, h)) for r in sel], 1)
            live = [_fmt([S.recent_mean(r, key, h) for r in sel]) for key in METRICS.values()]
            print("| " + " | ".join(cells[:3] + cells[4:10] + [falls] + live + [cells[10], cells[3]]) + " |")
    learned = [r for r in runs if np.isfinite(S.recent_mean(r, CORR))]
    if learned:  # the late phase: does the policy exploit the learned reward?
        print("\nlearned rewards, per 400k-step window (mean over seeds): evaluation return / "
              "correlation of the redistributed episode sum with Q (label-free) / live "
              "Spearman")
        for key in sorted({(r.n_predators, r.variant, r.method) for r in learned}):
            sel = [r for r in learned if (r.n_predators, r.variant, r.method) == key]
            cols = [np.nanmean([S.window_means(r, width=400_000, key=k) for r in sel], axis=0)
                    for k in (RETURN, CORR, METRICS["live Spearman"])]
            print(f"  N={key[0]} {key[1]} {key[2]}: " + "  ".join(
                f"{a:.1f}/{b:.2f}/{c:.2f}" for a, b, c in zip(*cols)))
    print("\nper seed, final return at the last horizon reached:")
    for r in sorted(runs, key=lambda r: (r.n_predators, r.variant, r.method, r.seed)):
        print(f"  N={r.n_predators} {r.variant} {r.method} seed {r.seed}: "
              f"{S.final_return(r):.2f} (mean {S.mean_return(r):.2f}; 200k windows "
              + " ".join(f"{w:.1f}" for w in S.window_means(r)) + ")")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--methods", nargs="+", default=METHODS + ORACLES)
    ap.add_argument("--variants", nargs="+", default=["nonlinear", "linear"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--iterations", type=int, default=1000, help="of 2000 env steps each")
    ap.add_argument("--n-predators", type=int, default=3, choices=[3, 6, 15])
    ap.add_argument("--workdir", default="/tmp/cast_learning")
    ap.add_argument("--name", default="learning_n3")
    ap.add_argument("--redistribution", default="{}", help="JSON RedistributionConfig overrides")
    ap.add_argument("--resume", action="store_true", help="finish an interrupted sweep")
    ap.add_argument("--table-only", action="store_true", help="tabulate a finished sweep")
    ap.add_argument("--export", help="write the sweep's runs to this .json.gz file")
    ap.add_argument("--results", nargs="+", help="tabulate these exported files instead; "
                    "FILE.json.gz:gt,episodic takes those methods' runs only")
    ap.add_argument("--also", nargs="+", default=[],
                    help="other sweeps of the same store to tabulate beside (e.g. baselines)")
    ap.add_argument("--at", type=int, nargs="+", default=HORIZONS, help="horizons, env steps")
    ap.add_argument("--figure", help="draw the learning curves (mean ± std over seeds) here")
    args = ap.parse_args()
    workdir = Path(args.workdir)
    if args.results:
        runs = load_results(*args.results)
    else:
        if not args.table_only:
            sweep = parse_sweep({
                "name": args.name, "iterations": args.iterations, "checkpoint_every": 50,
                "grid": {"method": args.methods, "n_predators": [args.n_predators],
                         "variant": args.variants, "seed": args.seeds, "sign": [1]},
                "ppo": {"evaluation_interval": 10, "evaluation_episodes": 30},
                "redistribution": json.loads(args.redistribution),
            }, source="benchmarks/learning.py")
            run_sweep(sweep, storage_path=workdir / "cast_runs", workdir=workdir, verbose=0,
                      resume=args.resume)
        runs = select_runs(load_runs(args.name, workdir=workdir, keys=None)).runs
        if args.export:
            print(f"wrote {export_results(runs, args.export, source=args.name)}")
        for name in args.also:
            runs += select_runs(load_runs(name, workdir=workdir, keys=None)).runs
    present = {r.method for r in runs}
    methods = [m for m in dict.fromkeys(METHODS + ORACLES + sorted(present)) if m in present]
    runs = [r for r in runs if r.variant in args.variants]
    tabulate(runs, methods, args.variants, args.at)
    if args.figure:
        curves_figure(runs, methods, Path(args.figure),
                      "evaluation return, EMA over 10 points, mean ± std over seeds")


if __name__ == "__main__":
    main()
