"""Summaries of a learning curve, read at a horizon of env steps.

A run's evaluation return (``eval/episode_return_mean``, one point every evaluation interval)
is summarised two ways, both up to a horizon ``h`` (env steps) so that 500k / 1M / 2M are read
off the same run: the **final** return (mean of the last 5 evaluations at or before ``h``) and
the **mean** return over the run (mean of every evaluation up to ``h``: the area under the
learning curve divided by its length). "Gap closed" puts a method between the episodic
baseline (0) and the ground truth (1).
"""

from __future__ import annotations

import math

import numpy as np

from cast_rllib.report.data import RETURN, STEPS, RunData

FINAL_EVALUATIONS = 5
WINDOW_STEPS = 200_000  # the width of a window of the learning curve (the late-fall check)
LIVE_STEPS = 100_000  # the span a live metric is averaged over (50 iterations at N=3)


def evaluations(run: RunData, key: str = RETURN) -> tuple[np.ndarray, np.ndarray]:
    """``(iterations, values)`` of an evaluation metric, one per evaluation: runs logged
    before the metrics callback counted an evaluation in its own iteration only carry each
    value into the next iteration too (the same value one iteration later), dropped here."""
    iters, values = run.curve(key)
    ok = np.isfinite(values)
    iters, values = iters[ok], values[ok]
    carried = np.zeros(iters.size, dtype=bool)
    carried[1:] = (np.diff(iters) == 1) & (values[1:] == values[:-1])
    return iters[~carried], values[~carried]


def env_steps_of(run: RunData, key: str) -> tuple[np.ndarray, np.ndarray]:
    """``key``'s finite values (one per evaluation for ``eval/`` keys) and the env steps
    (cumulative, ``env_steps``) at which each was logged; iterations without a recorded step
    count are dropped."""
    iters, values = evaluations(run, key) if key.startswith("eval/") else run.curve(key)
    step_iters, steps = run.curve(STEPS)
    step_of = dict(zip(step_iters.tolist(), steps.tolist()))
    x = np.array([step_of.get(int(i), math.nan) for i in iters], dtype=np.float64)
    keep = np.isfinite(values) & np.isfinite(x)
    return x[keep], values[keep]


def _upto(run: RunData, key: str, horizon: float | None) -> np.ndarray:
    x, y = env_steps_of(run, key)
    return y if horizon is None else y[x <= horizon]


def reached(run: RunData, horizon: float) -> bool:
    """Whether the run logged an iteration at or beyond ``horizon`` env steps."""
    _, steps = run.curve(STEPS)
    return bool(steps.size) and float(np.nanmax(steps)) >= horizon


def at_horizon(runs: list[RunData], horizon: int) -> tuple[list[RunData], str]:
    """The runs as they stood at ``horizon`` env steps (:meth:`RunData.upto`), those that
    stopped earlier left out, and a note that says so (ValueError when none reached it)."""
    if not horizon >= 1:
        raise ValueError(f"--horizon {horizon}: not a positive number of env steps")
    kept = [r.upto(horizon) for r in runs if reached(r, horizon)]
    if not kept:
        raise ValueError(f"--horizon {horizon:,}: none of the {len(runs)} finished runs "
                         "reached that many env steps")
    return kept, (f"Read at {horizon:,} env steps; {len(runs) - len(kept)} finished runs "
                  "that stopped earlier left out.")


def final_return(run: RunData, horizon: float | None = None,
                 last: int = FINAL_EVALUATIONS) -> float:
    """Mean of the last ``last`` evaluation returns at or before ``horizon`` (NaN if none)."""
    y = _upto(run, RETURN, horizon)
    return float(y[-last:].mean()) if y.size else math.nan


def mean_return(run: RunData, horizon: float | None = None) -> float:
    """Mean of every evaluation return at or before ``horizon`` (NaN if none)."""
    y = _upto(run, RETURN, horizon)
    return float(y.mean()) if y.size else math.nan


def last_mean(run: RunData, key: str, horizon: float | None = None, last: int = 50) -> float:
    """Mean of the last ``last`` finite values of ``key`` at or before ``horizon``."""
    y = _upto(run, key, horizon)
    return float(y[-last:].mean()) if y.size else math.nan


def recent_mean(run: RunData, key: str, horizon: float | None = None,
                span: float = LIVE_STEPS) -> float:
    """Mean of ``key``'s values logged in ``[horizon - span, horizon]`` env steps (``horizon``
    the run's last step when ``None``). Read over env steps, not a count of points, so that a
    store (every iteration) and a results file (every 10th) average the same stretch of the
    run."""
    x, y = env_steps_of(run, key)
    if not x.size:
        return math.nan
    end = float(x.max() if horizon is None else horizon)
    sel = (x <= end) & (x >= end - span)
    return float(y[sel].mean()) if sel.any() else math.nan


def window_means(run: RunData, horizon: float | None = None, width: int = WINDOW_STEPS,
                 key: str = RETURN) -> np.ndarray:
    """Mean of ``key`` (the evaluation return) in each window ``(k * width, (k + 1) * width]``
    up to ``horizon`` (NaN for a window without a value)."""
    x, y = env_steps_of(run, key)
    end = float(horizon if horizon is not None else (x.max() if x.size else 0.0))
    count = int(math.ceil(end / width))
    out = np.full(count, math.nan)
    for k in range(count):
        sel = (x > k * width) & (x <= min((k + 1) * width, end))
        if sel.any():
            out[k] = y[sel].mean()
    return out


def late_fall(windows: np.ndarray) -> float:
    """How far the last window's mean return lies below the best earlier window's (>= 0 when
    it falls; NaN with fewer than two windows)."""
    if windows.size < 2 or not np.isfinite(windows[-1]) or not np.isfinite(windows[:-1]).any():
        return math.nan
    return float(np.nanmax(windows[:-1]) - windows[-1])


def seed_stats(values: list[float]) -> tuple[float, float]:
    """Mean and std over seeds of the finite ``values``; the std of one seed is undefined
    (NaN, written without "± 0.0" by :func:`mean_std_text`); ``(NaN, NaN)`` for none."""
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return math.nan, math.nan
    return float(np.mean(values)), float(np.std(values)) if len(values) > 1 else math.nan


def mean_std_text(stats: tuple[float, float], digits: int = 1) -> str:
    """``"mean ± std"``; the mean alone for one seed, "—" without a value."""
    mean, std = stats
    if not math.isfinite(mean):
        return "—"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if math.isfinite(std) else f"{mean:.{digits}f}"


def gap_closed(value: float, episodic: float, gt: float) -> float:
    """``(value - episodic) / (gt - episodic)``: 0 at the episodic baseline, 1 at the ground
    truth (NaN where gt does not lie above episodic)."""
    if not all(math.isfinite(v) for v in (value, episodic, gt)) or gt <= episodic:
        return math.nan
    return (value - episodic) / (gt - episodic)


def choose_signs(runs: list[RunData]) -> tuple[list[RunData], dict[tuple, int]]:
    """Paper 2.4's sign search: per (method, N, variant, seed) keep the run whose final
    evaluation return is better; returns the kept runs and the chosen sign per key."""
    best: dict[tuple, RunData] = {}
    for run in runs:
        key = (run.method, run.n_predators, run.variant, run.seed)
        score = final_return(run)
        if key not in best or (math.isfinite(score) and
                               not (final_return(best[key]) >= score)):
            best[key] = run
    return list(best.values()), {k: r.sign for k, r in best.items()}


# Env steps per trial below which a report cannot rank the methods: where the learning
# benchmark's CAST and episodic PPO curves (N=3, 3 seeds) first separate (decision
# "ranking-budget").
SEPARATING_ENV_STEPS = 400_000


def trial_env_steps(run: RunData) -> float:
    """The env steps a run trained (NaN if it logged none)."""
    _, steps = run.curve(STEPS)
    steps = steps[np.isfinite(steps)]
    return float(steps.max()) if steps.size else math.nan


def too_short_note(runs: list[RunData], separating: int = SEPARATING_ENV_STEPS) -> str:
    """A warning for runs too short to rank the methods ("" when some run is long enough)."""
    steps = [s for s in map(trial_env_steps, runs) if math.isfinite(s)]
    if not steps or max(steps) >= separating:
        return ""
    return (f"These runs are too short to rank the methods: each trained at most "
            f"{max(steps):,.0f} env steps, and the learning benchmark (benchmarks/README.md, "
            f"\"Learning\") first separates CAST from episodic PPO at about {separating:,} env "
            "steps per trial. They show that the stack works, not how the methods compare.")
