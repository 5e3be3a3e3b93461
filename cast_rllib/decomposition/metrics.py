"""Recovery metrics (paper Table A1, Fig. 4): evaluation only, never for fitting."""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson's correlation of two 1-D arrays (NaN if either is constant)."""
    x = np.asarray(x, dtype=np.float64) - np.mean(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64) - np.mean(y, dtype=np.float64)
    denom = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / denom) if denom > 0 else float("nan")


def _real(values: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    if mask is None:
        return values.reshape(-1)
    return values[np.asarray(mask, dtype=bool)].reshape(-1)


def spearman(pred: np.ndarray, true: np.ndarray, mask: np.ndarray | None = None,
             per_agent: bool = False) -> float | np.ndarray:
    """Spearman's rank correlation of ``pred`` and ``true`` ``[B, T, N]`` over real steps.

    ``mask [B, T]`` selects real steps. Pooled over all real agent-steps (Table A1), or one
    value per agent with ``per_agent=True``. Signed: the recovered reward's sign is not
    identifiable, so report ``abs`` where the sign was not chosen.
    """
    pred, true = np.asarray(pred), np.asarray(true)
    if pred.shape != true.shape:
        raise ValueError(f"spearman: pred shape {pred.shape} != true shape {true.shape}")
    if per_agent:
        return np.array([spearman(pred[..., n], true[..., n], mask) for n in range(pred.shape[-1])])
    p, t = _real(pred, mask), _real(true, mask)
    if p.size < 2:
        raise ValueError("spearman: fewer than two real steps")
    return pearson(rankdata(p), rankdata(t))


def causal_mask_auroc(mask_scores: np.ndarray, true_mask: np.ndarray) -> float:
    """AUROC of the learned mask's values as scores for the true edges (pooled over agents)."""
    scores = np.asarray(mask_scores, dtype=np.float64).reshape(-1)
    truth = np.asarray(true_mask, dtype=bool).reshape(-1)
    if scores.shape != truth.shape:
        raise ValueError(f"causal_mask_auroc: shapes {np.shape(mask_scores)} and "
                         f"{np.shape(true_mask)} differ")
    pos, neg = truth.sum(), (~truth).sum()
    if pos == 0 or neg == 0:
        raise ValueError("causal_mask_auroc: the true mask needs both edges and non-edges")
    ranks = rankdata(scores)
    return float((ranks[truth].sum() - pos * (pos + 1) / 2) / (pos * neg))


def return_r2(rewards: np.ndarray, episode_return: np.ndarray, mask: np.ndarray | None = None,
              affine: bool = False) -> float:
    """How well ``sum_t sum_n rewards`` explains Q: ``1 - SS_res / SS_tot``.

    ``affine=True`` first fits ``a * sum + b`` (for rewards in other units, e.g. CAST's latent):
    the result is then the squared Pearson correlation.
    """
    r = np.asarray(rewards, dtype=np.float64)
    if mask is not None:
        r = r * np.asarray(mask, dtype=bool)[..., None]
    total = r.reshape(r.shape[0], -1).sum(axis=1)
    q = np.asarray(episode_return, dtype=np.float64)
    if affine:
        return pearson(total, q) ** 2
    ss_tot = ((q - q.mean()) ** 2).sum()
    return float(1 - ((q - total) ** 2).sum() / ss_tot) if ss_tot > 0 else float("nan")


def catch_attribution(pred: np.ndarray, catches: np.ndarray,
                      mask: np.ndarray | None = None) -> float:
    """Credit for a catch: over the real steps at which some agent catches (``catches [B, T,
    N] > 0``), the fraction at which every agent holding the team's largest ``pred`` is a
    catching one (a tie with a non-catcher, as in equal episodic rewards, fails). Chance is
    about the share of catching agents (~1/N); the true individual reward of Predator-Prey
    scores ~1. NaN without any catch step."""
    pred, catches = np.asarray(pred), np.asarray(catches)
    if pred.shape != catches.shape:
        raise ValueError(f"catch_attribution: pred shape {pred.shape} != catches shape "
                         f"{catches.shape}")
    steps = (catches > 0).any(axis=-1)
    if mask is not None:
        steps &= np.asarray(mask, dtype=bool)
    if not steps.any():
        return float("nan")
    values, catching = pred[steps], catches[steps] > 0
    top = values == values.max(axis=-1, keepdims=True)
    return float((~(top & ~catching).any(axis=-1)).mean())


def catch_credit(pred: np.ndarray, catches: np.ndarray,
                 mask: np.ndarray | None = None) -> tuple[float, float]:
    """How much of a reward ``pred [B, T, N]`` sits on the catches (evaluation only).

    * ``z``: over the agent-steps at which the agent catches (``catches > 0``), the mean of
      ``(pred - mu_n) / sigma_n``, with ``mu_n``, ``sigma_n`` agent n's mean and std of ``pred``
      over the real steps: the catching predator's credit in units of its own reward's spread.
    * ``share``: over the agent-episodes with at least one catch by the agent, the mean of
      ``sum_catch (pred - m_n) / sum_t |pred - m_n|``, with ``m_n`` agent n's median (a
      typical step): the share of the agent's episode reward, counted from a typical step,
      that lands on its catch steps (in [-1, 1]).

    Both are unchanged by a positive affine map of each agent's reward; the true individual
    reward of Predator-Prey (+10 per catch beside a -0.1 distance term) scores a large ``z``
    and a ``share`` near 1, a reward blind to catches ``z ~ 0`` and ``share ~`` the catch
    steps' share of the episode. ``(NaN, NaN)`` without any catch (or a constant reward).
    """
    pred = np.asarray(pred, dtype=np.float64)
    caught = np.asarray(catches) > 0
    if pred.shape != caught.shape:
        raise ValueError(f"catch_credit: pred shape {pred.shape} != catches shape {caught.shape}")
    real = np.ones(pred.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    caught &= real[..., None]
    if not caught.any():
        return float("nan"), float("nan")
    values = pred[real]  # [M, N]
    mu, sigma = values.mean(axis=0), values.std(axis=0)
    if not (sigma > 0).all():
        return float("nan"), float("nan")
    z = float(((pred - mu) / sigma)[caught].mean())
    dev = np.where(real[..., None], pred - np.median(values, axis=0), 0.0)  # [B, T, N]
    on_catch = np.where(caught, dev, 0.0).sum(axis=1)  # [B, N]
    spread = np.abs(dev).sum(axis=1)
    episodes = caught.any(axis=1) & (spread > 0)
    share = (float((on_catch[episodes] / spread[episodes]).mean()) if episodes.any()
             else float("nan"))
    return z, share
