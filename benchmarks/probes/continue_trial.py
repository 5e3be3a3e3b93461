"""Continue a finished sweep trial past its budget, from its last Tune checkpoint.

Question it answers: does a method still climbing at the sweep's budget (figure3: 1M env
steps) overtake another one later (the paper's 2M)? Rerunning the trial from scratch to 2M
costs its first half again; this restores the trial's last checkpoint (its Tune trial folder:
``params.json`` and ``checkpoint_*``) in this process, trains on to ``--iterations`` in total
(the restore is exact, decision "exact-resume", so the run is the one an uninterrupted 2M
trial gives), and writes the whole history, the trial's committed first part (``--results``,
the sweep's results file) followed by the new iterations, into a results file
(``report.results``; ``--out``: the runs it holds of other trials are kept, so one file
collects a sweep's continued trials) that ``cast-rllib report --results ... --horizon`` reads
beside other runs at one horizon (benchmarks/README.md, "The paper's comparison").

    python benchmarks/probes/continue_trial.py TRIAL_DIR --results \\
        benchmarks/results/figure3.json.gz --iterations 1000 \\
        --out benchmarks/results/figure3_continued_2m.json.gz

The continued iterations' wall clock (``wall_total_s``) is each ``train()`` call's own time
added to the first part's (no checkpoints are saved on the way; the run is written at the
end and, should it be interrupted, with the iterations done so far).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from cast_rllib.algorithms.metrics import flat_result
from cast_rllib.ray_session import ensure_ray
from cast_rllib.report.data import STEPS, TIME, WALL, RunData
from cast_rllib.report.results import export_merged, load_results, trial_key
from cast_rllib.tune.trainable import build_trial_config

SOURCE = "continue_trial"  # the results file's source: one file collects continued trials


def committed_run(results: Path, trial: dict) -> RunData:
    """The one run of ``results`` at the trial's grid point."""
    key = tuple(trial[a] for a in ("method", "n_predators", "variant", "seed", "sign"))
    runs = [r for r in load_results(results) if trial_key(r) == key]
    if len(runs) != 1:
        raise ValueError(f"{results} holds {len(runs)} runs of {trial}, expected one")
    return runs[0]


def _append(history: dict, key: str, steps: list[int], values: list[float]) -> None:
    old_steps, old_values = history.get(key, (np.zeros(0, dtype=np.int64), np.zeros(0)))
    history[key] = (np.concatenate([old_steps, steps]).astype(np.int64),
                    np.concatenate([old_values, values]))


def extended(run: RunData, restored: int, rows: list[dict], iterations: int) -> RunData:
    """``run``'s history up to the ``restored`` iteration, then ``rows`` (one per new
    iteration: its metrics, ``env_steps`` and the train call's seconds)."""
    history = {key: (steps[steps <= restored], values[steps <= restored])
               for key, (steps, values) in run.history.items()}
    for clock in (TIME, WALL):
        values = history.get(clock, (None, np.zeros(1)))[1]
        base = float(values[-1]) if values.size else 0.0
        _append(history, clock, [r["iteration"] for r in rows],
                base + np.cumsum([r["seconds"] for r in rows]))
    for key in sorted({k for r in rows for k in r} - {"iteration", "seconds", TIME, WALL}):
        new = [(r["iteration"], float(r[key])) for r in rows
               if isinstance(r.get(key), (int, float)) and not isinstance(r.get(key), bool)]
        if new:
            _append(history, key, [s for s, _ in new], [v for _, v in new])
    done = rows[-1]["iteration"] if rows else restored
    return dataclasses.replace(run, run_id=f"{run.run_id}-to{done}", history=history,
                               status="FINISHED" if done >= iterations else "KILLED")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("trial_dir", type=Path, help="the trial's Tune folder (params.json, "
                    "checkpoint_*)")
    ap.add_argument("--results", type=Path, required=True,
                    help="the sweep's results file that holds the trial's first part")
    ap.add_argument("--iterations", type=int, required=True, help="iterations in total")
    ap.add_argument("--out", type=Path, required=True,
                    help="results file to write (or to add the run to)")
    args = ap.parse_args()
    config = json.loads((args.trial_dir / "params.json").read_text())
    run = committed_run(args.results, config["trial"])
    checkpoints = sorted(args.trial_dir.glob("checkpoint_*"))
    if not checkpoints:
        raise ValueError(f"{args.trial_dir} holds no checkpoint_* folder")
    ensure_ray()
    algo = build_trial_config(config).build_algo()
    algo.restore_from_path(str(checkpoints[-1].resolve()))
    restored = algo.iteration
    print(f"restored {checkpoints[-1].name} at iteration {restored}", flush=True)
    rows: list[dict] = []
    try:
        while algo.iteration < args.iterations:
            start = time.perf_counter()
            result = flat_result(algo.train())
            rows.append({**{k: v for k, v in result.items() if v is not None},
                         STEPS: result["env_steps"] or 0, "iteration": algo.iteration,
                         "seconds": time.perf_counter() - start})
            if algo.iteration % 10 == 0:
                print(algo.iteration, result.get("eval/episode_return_mean"), flush=True)
    finally:
        algo.stop()
        path, kept = export_merged([extended(run, restored, rows, args.iterations)], args.out,
                                   source=SOURCE)
        print(f"wrote {path} ({len(rows)} new iterations; {kept} other runs kept)")


if __name__ == "__main__":
    main()
