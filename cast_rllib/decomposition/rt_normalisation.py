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


class RankGauss:
    """Per-column piecewise-linear map through ``n_knots`` empirical quantiles onto N(0, 1)."""

    def __init__(self, n_columns: int, n_knots: int = RT_KNOTS, tail: float = 5e-4) -> None:
        self.probs = np.linspace(tail, 1.0 - tail, n_knots)
        self.targets = ndtri(self.probs)  # standard-normal quantiles of the knots
        # identity-like start: knots at the normal quantiles themselves
        self.knots = np.tile(self.targets, (n_columns, 1))

    def fit(self, values: np.ndarray) -> None:
        """``values [M, n_columns]``: set the knots to the columns' empirical quantiles."""
        knots = np.quantile(values, self.probs, axis=0).T.astype(np.float64)
        self.knots = np.ascontiguousarray(np.maximum.accumulate(knots, axis=1))

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``x [..., n_columns]``; values beyond the outer knots are clamped."""
        knots = torch.as_tensor(self.knots, dtype=x.dtype, device=x.device)  # [C, K]
        targets = torch.as_tensor(self.targets, dtype=x.dtype, device=x.device)
        flat = x.reshape(-1, knots.shape[0]).T.contiguous()  # [C, M]
        hi = torch.searchsorted(knots, flat).clamp(1, knots.shape[1] - 1)
        x0, x1 = knots.gather(1, hi - 1), knots.gather(1, hi)
        w = ((flat - x0) / (x1 - x0).clamp_min(1e-12)).clamp(0.0, 1.0)
        out = targets[hi - 1] + w * (targets[hi] - targets[hi - 1])
        return out.T.reshape(x.shape)

    def state_dict(self) -> dict:
        return {"knots": self.knots.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.knots = np.ascontiguousarray(state["knots"], dtype=np.float64)
