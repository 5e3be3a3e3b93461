"""The paper's figures and tables from :class:`~cast_rllib.report.data.RunData` (matplotlib)."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cast_rllib.report.data import RETURN, SPEARMAN, RunData  # noqa: E402
from cast_rllib.report.summaries import (  # noqa: E402
    env_steps_of, mean_std_text, recent_mean, seed_stats)

VARIANTS = ("linear", "nonlinear")
VARIANT_LABEL = {"linear": "classic", "nonlinear": "nonlinear"}
N_VALUES = (3, 6, 15)
ABLATION_METHODS = ("cast", "cast_l", "ca_t", "gt", "gt_trans", "gt_team")


def ema(values: np.ndarray, window: int = 10) -> np.ndarray:
    """Exponential moving average with span ``window`` (Fig. 3: "the 10 most recent points")."""
    alpha = 2.0 / (window + 1)
    out = np.empty_like(values, dtype=np.float64)
    acc = math.nan
    for i, v in enumerate(values):
        acc = v if math.isnan(acc) else (1 - alpha) * acc + alpha * v
        out[i] = acc
    return out


def method_curve(runs: list[RunData]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """x = env steps, mean and std over seeds of the EMA-smoothed evaluation return."""
    curves = []
    for run in runs:
        x, ret = env_steps_of(run, RETURN)  # one point per evaluation
        if ret.size == 0:
            continue
        curves.append((x, ema(ret)))
    if not curves:
        return None
    length = min(len(c[0]) for c in curves)
    x = curves[0][0][:length]
    ys = np.stack([c[1][:length] for c in curves])
    return x, ys.mean(axis=0), ys.std(axis=0)


def curves_figure(runs: list[RunData], methods: list[str], path: Path, title: str) -> bool:
    """Fig. 3 / Fig. A2 layout: rows linear / nonlinear, columns N = 3/6/15, keeping only the
    rows and columns that have data (False, and no file, when nothing has)."""
    curves = {}
    for variant in VARIANTS:
        for n in N_VALUES:
            for method in methods:
                sel = [x for x in runs if x.method == method and x.variant == variant
                       and x.n_predators == n]
                curve = method_curve(sel)
                if curve is not None:
                    curves[variant, n, method] = curve, len(sel)
    variants = [v for v in VARIANTS if any(key[0] == v for key in curves)]
    ns = [n for n in N_VALUES if any(key[1] == n for key in curves)]
    if not curves:
        return False
    fig, axes = plt.subplots(len(variants), len(ns), figsize=(5 * len(ns), 4 * len(variants)),
                             squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for r, variant in enumerate(variants):
        for c, n in enumerate(ns):
            ax = axes[r][c]
            ax.set_title(f"{VARIANT_LABEL[variant]} MPE, N={n}")
            for k, method in enumerate(methods):
                if (variant, n, method) not in curves:
                    continue
                (x, mean, std), count = curves[variant, n, method]
                color = colors[k % len(colors)]
                ax.plot(x, mean, label=f"{method} ({count})", color=color)
                ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2)
            if ax.lines:
                ax.legend(fontsize=8)
            else:  # a panel of a kept row and column without curves of its own
                ax.set_axis_off()
            ax.set_xlabel("env steps")
            ax.set_ylabel("evaluation return Q")
    fig.suptitle(textwrap.fill(title, width=8 * 5 * len(ns)))  # ~8 characters an inch
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def final_metric_table(runs: list[RunData], methods: list[str], key: str = SPEARMAN
                       ) -> tuple[list[str], list[list[str]]]:
    """Table A1 layout: rows = methods, columns = {classic, nonlinear} x N; mean +/- std over
    seeds of the final value of ``key`` (Table A1: the Spearman; also the catch share): its
    mean over the run's last ``LIVE_STEPS`` env steps (:func:`~cast_rllib.report.summaries.
    recent_mean`, the same stretch in a store and in its results file); the largest value per
    column in bold."""
    header = ["method"] + [f"{VARIANT_LABEL[v]} N={n}" for v in VARIANTS for n in N_VALUES]
    cells: dict[tuple[str, int], tuple[float, float]] = {}
    rows_raw = []
    for method in methods:
        row = []
        for col, (v, n) in enumerate((v, n) for v in VARIANTS for n in N_VALUES):
            vals = [recent_mean(r, key) for r in runs
                    if r.method == method and r.variant == v and r.n_predators == n]
            stats = seed_stats(vals)
            if math.isfinite(stats[0]):
                cells[(method, col)] = stats
            row.append(cells.get((method, col)))
        rows_raw.append(row)
    best = {}
    for col in range(len(header) - 1):
        vals = [(cells[(m, col)][0], m) for m in methods if (m, col) in cells]
        if vals:
            best[col] = max(vals)[1]
    rows = []
    for method, row in zip(methods, rows_raw):
        out = [method]
        for col, cell in enumerate(row):
            if cell is None:
                out.append("—")
            else:
                text = mean_std_text(cell, digits=2)
                out.append(f"**{text}**" if best.get(col) == method else text)
        rows.append(out)
    return header, rows


def causal_figure(runs: list[RunData], n: int, labels: list[str], truth: np.ndarray,
                  path: Path) -> bool:
    """Fig. 4 layout: the learned mask [agents x obs dims] (mean over runs), true dims boxed."""
    masks = [np.array(r.causal_mask["soft"]) for r in runs
             if r.causal_mask and r.n_predators == n and r.method == "cast"]
    masks = [m for m in masks if m.shape == truth.shape]
    if not masks:
        return False
    mask_figure(np.mean(masks, axis=0), labels, truth, path,
                f"learned mask C, N={n} ({len(masks)} runs)")
    return True


def mask_figure(mask: np.ndarray, labels: list[str], truth: np.ndarray | None, path: Path,
                title: str) -> None:
    """The soft causal mask ``C = sigmoid(phi_cau)`` (Eq. A42) as a heatmap, agents x named
    observation dims; the true reward dims (``truth``, when known) outlined in red."""
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * mask.shape[1]), 1.2 + 0.45 * mask.shape[0]))
    im = ax.imshow(mask, cmap="viridis", vmin=0, vmax=1, aspect="auto")
    if truth is not None:
        for i, j in zip(*np.nonzero(truth)):
            ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="red",
                                       lw=2))
        title += "; red: true reward dims"
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=90, fontsize=7)
    ax.set_yticks(range(mask.shape[0]))
    ax.set_yticklabels([f"agent {i}" for i in range(mask.shape[0])], fontsize=7)
    ax.set_title(textwrap.fill(title, width=int(12 * max(6, 0.35 * mask.shape[1]))), fontsize=9)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def credits_figure(credits: np.ndarray, truth: np.ndarray | None, catches: np.ndarray | None,
                   agent_ids: list[str], episode_return: float, path: Path, title: str) -> None:
    """One episode: each agent's redistributed reward over time ``[T, N]`` as a heatmap, the
    steps where it caught a prey marked (x), beside the true individual rewards when the env
    provides them (evaluation only)."""
    panels = [("redistributed reward (what the policy learns from)", credits)]
    if truth is not None:
        panels.append(("true individual reward (evaluation only)", truth))
    t, n = credits.shape
    fig, axes = plt.subplots(1, len(panels), figsize=(max(5, 0.3 * t) * len(panels),
                                                      1.6 + 0.5 * n), squeeze=False)
    for ax, (name, values) in zip(axes[0], panels):
        lim = float(np.nanmax(np.abs(values))) or 1.0
        im = ax.imshow(values.T, cmap="coolwarm", vmin=-lim, vmax=lim, aspect="auto",
                       interpolation="nearest")
        if catches is not None:
            steps, agents = np.nonzero(np.nan_to_num(catches) > 0)
            ax.scatter(steps, agents, marker="x", color="black", s=30, label="catch")
            if steps.size:
                ax.legend(fontsize=7, loc="upper right")
        ax.set_yticks(range(n))
        ax.set_yticklabels(agent_ids, fontsize=7)
        ax.set_xlabel("step t")
        ax.set_title(name, fontsize=9)
        fig.colorbar(im, ax=ax)
    fig.suptitle(f"{title}: episodic return Q = {episode_return:.2f}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
