"""The comparison table of a sweep (the paper's Fig. 3 as numbers): per task (N, variant) and
method, both summaries of its learning curves (the final return and the mean return over the
run, :mod:`~cast_rllib.report.summaries`), mean ± std over seeds, each method's rank on each,
the share of the episodic -> gt gap it closes, and its wall time per trial and env steps per
second (the trials' wall clocks, :func:`~cast_rllib.report.data.wall_history`; Tune's
``time_total_s`` for runs exported before it existed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cast_rllib.report import summaries as S
from cast_rllib.report.data import TIME, WALL, RunData

FLOOR, CEILING = "episodic", "gt"  # the gap's ends


@dataclass
class Row:
    """One method on one task."""

    n_predators: int
    variant: str
    method: str
    seeds: int
    final: tuple[float, float]  # mean, std over seeds
    mean: tuple[float, float]
    final_rank: int
    mean_rank: int
    final_gap: float  # share of the episodic -> gt gap (NaN without both ends)
    mean_gap: float
    wall_seconds: float  # per trial, mean over seeds
    steps_per_second: float


def _ranks(scores: dict[str, float]) -> dict[str, int]:
    """1 = the highest; methods without a score rank last."""
    order = sorted(scores, key=lambda m: -scores[m] if math.isfinite(scores[m]) else math.inf)
    return {m: k + 1 for k, m in enumerate(order)}


def comparison(runs: list[RunData], methods: list[str],
               horizon: float | None = None) -> list[Row]:
    """The rows of the comparison, task by task (N, then variant), methods in ``methods``
    order; the curves read up to ``horizon`` env steps (None: to their ends)."""
    rows = []
    for n, variant in sorted({(r.n_predators, r.variant) for r in runs}):
        task = {m: [r for r in runs if (r.n_predators, r.variant, r.method) == (n, variant, m)
                    and (horizon is None or S.reached(r, horizon))] for m in methods}
        task = {m: sel for m, sel in task.items() if sel}
        final = {m: S.seed_stats([S.final_return(r, horizon) for r in sel])
                 for m, sel in task.items()}
        mean = {m: S.seed_stats([S.mean_return(r, horizon) for r in sel])
                for m, sel in task.items()}
        ranks_f = _ranks({m: v[0] for m, v in final.items()})
        ranks_m = _ranks({m: v[0] for m, v in mean.items()})

        def gap(table, m):
            ends = [table.get(k, (math.nan,))[0] for k in (FLOOR, CEILING)]
            return S.gap_closed(table[m][0], *ends)
        for m, sel in task.items():
            walls = [S.last_mean(r, WALL if WALL in r.history else TIME, horizon, last=1)
                     for r in sel]
            steps = [S.trial_env_steps(r) if horizon is None else min(S.trial_env_steps(r),
                                                                      horizon) for r in sel]
            rates = [s / w for s, w in zip(steps, walls) if w > 0]
            rows.append(Row(n, variant, m, len(sel), final[m], mean[m], ranks_f[m], ranks_m[m],
                            gap(final, m), gap(mean, m), S.seed_stats(walls)[0],
                            S.seed_stats(rates)[0]))
    return rows


def _pct(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{100 * value:.0f} %"


HEADER = ["N", "variant", "method", "seeds", "final return", "rank", "gap closed",
          "mean return", "rank", "gap closed", "wall s / trial", "env steps / s"]


def table(rows: list[Row]) -> list[list[str]]:
    """The rows as text cells, in :data:`HEADER`'s columns."""
    return [[str(r.n_predators), r.variant, r.method, str(r.seeds), S.mean_std_text(r.final),
             str(r.final_rank), _pct(r.final_gap), S.mean_std_text(r.mean), str(r.mean_rank),
             _pct(r.mean_gap),
             "—" if not math.isfinite(r.wall_seconds) else f"{r.wall_seconds:.0f}",
             "—" if not math.isfinite(r.steps_per_second) else f"{r.steps_per_second:.0f}"]
            for r in rows]
