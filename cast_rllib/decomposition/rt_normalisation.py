"""The per-agent monotone map ``h_n`` of Phi_trans's ``r_tilde`` onto the iVAE's target scale.

The iVAE identifies the latent only up to a monotone transform (Prop. 2.1), so any strictly
increasing ``h_n`` keeps what it can recover; it changes what its Gaussian decoder finds easy.
``RankGauss`` maps through the empirical CDF onto N(0, 1): Phi_trans's ``r_tilde`` is
heavy-tailed on Predator-Prey (rare collisions sit ~20 standard deviations above the bulk, whose
spread, the distance term that carries most of the ranking, is then ~0.05 standard deviations:
below the decoder's noise, so a standardised latent stops encoding it; decision "rank-gauss").
The model refits it at the start of each fit; the connector's ``gt_rank`` method uses it too.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import ndtri

RT_KNOTS = 201  # ours: quantile knots of the rank-Gauss map


def _quantiles(values: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """``[n_columns, K]`` non-decreasing quantiles of the columns of ``values [M, n_columns]``."""
    knots = np.quantile(values, probs, axis=0).T.astype(np.float64)
    return np.ascontiguousarray(np.maximum.accumulate(knots, axis=1))


class RankGauss:
    """Per-column piecewise-linear map through ``n_knots`` empirical quantiles onto N(0, 1),
    or (``fit(values, onto)``) onto the quantiles of another sample's columns: a quantile map
    that keeps each column's order and takes the other's distribution."""

    def __init__(self, n_columns: int, n_knots: int = RT_KNOTS, tail: float = 5e-4) -> None:
        self.probs = np.linspace(tail, 1.0 - tail, n_knots)
        # the standard-normal quantiles of the knots, per column
        self.targets = np.tile(ndtri(self.probs), (n_columns, 1))
        # identity-like start: knots at the normal quantiles themselves
        self.knots = self.targets.copy()

    def fit(self, values: np.ndarray, onto: np.ndarray | None = None) -> None:
        """``values [M, n_columns]``: set the knots to the columns' empirical quantiles; with
        ``onto [M', n_columns]`` the targets are its columns' quantiles (else N(0, 1)'s)."""
        self.knots = _quantiles(values, self.probs)
        if onto is not None:
            self.targets = _quantiles(onto, self.probs)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``x [..., n_columns]``; values beyond the outer knots are clamped."""
        knots = torch.as_tensor(self.knots, dtype=x.dtype, device=x.device)  # [C, K]
        targets = torch.as_tensor(self.targets, dtype=x.dtype, device=x.device)  # [C, K]
        flat = x.reshape(-1, knots.shape[0]).T.contiguous()  # [C, M]
        hi = torch.searchsorted(knots, flat).clamp(1, knots.shape[1] - 1)
        x0, x1 = knots.gather(1, hi - 1), knots.gather(1, hi)
        w = ((flat - x0) / (x1 - x0).clamp_min(1e-12)).clamp(0.0, 1.0)
        y0, y1 = targets.gather(1, hi - 1), targets.gather(1, hi)
        out = y0 + w * (y1 - y0)
        return out.T.reshape(x.shape)

    def state_dict(self) -> dict:
        return {"knots": self.knots.copy(), "targets": self.targets.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.knots = np.ascontiguousarray(state["knots"], dtype=np.float64)
        if "targets" in state:  # (states saved before the targets were per column: N(0, 1))
            self.targets = np.ascontiguousarray(state["targets"], dtype=np.float64)
        else:
            self.targets = np.tile(ndtri(self.probs), (self.knots.shape[0], 1))
