"""Per-agent monotone maps ``h_n`` of Phi_trans's ``r_tilde`` onto the iVAE's target scale.

The iVAE identifies the latent only up to a monotone transform (Prop. 2.1), so any strictly
increasing ``h_n`` keeps what it can recover; it changes what its Gaussian decoder finds easy:

* ``Standardiser``: ``(r_tilde - mean) / std``. Keeps the mixture's shape (better than
  rank-Gauss at N=3).
* ``RankGauss``: through the empirical CDF onto N(0, 1). Phi_trans's ``r_tilde`` is heavy-tailed
  on Predator-Prey: rare collisions sit ~20 standard deviations above the bulk, whose spread (the
  distance term, which carries most of the ranking) is then ~0.05 standard deviations -- below
  the decoder's noise, so a standardised latent stops encoding it (N=6; decision "rank-gauss").
* ``RankGaussThenStandardise``: rank-Gauss for the iVAE's first ``warmup`` updates, standardised
  after (decision "rank-gauss"). Our reading: the rank-Gauss phase orients every agent's latent
  along the bulk, and the standardised phase, started there, keeps it (N=6) or unmixes further
  through the collision jumps (N=3).

Every map is refitted at the start of each fit, ``fit(values, inv_updates)`` with the number of
iVAE updates made before that fit (only the scheduled map uses it).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import ndtri


class Standardiser:
    """Per-column ``(x - mean) / std`` with the statistics of the last :meth:`fit`."""

    def __init__(self, n_columns: int) -> None:
        self.mean = np.zeros(n_columns)
        self.std = np.ones(n_columns)

    def fit(self, values: np.ndarray, inv_updates: int = 0) -> None:
        """``values [M, n_columns]``."""
        self.mean = values.mean(axis=0).astype(np.float64)
        self.std = np.maximum(values.std(axis=0), 1e-6).astype(np.float64)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return (x - torch.as_tensor(self.mean, dtype=x.dtype)) / torch.as_tensor(self.std,
                                                                                 dtype=x.dtype)

    def state_dict(self) -> dict:
        return {"mean": self.mean.copy(), "std": self.std.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.mean = np.array(state["mean"], dtype=np.float64)
        self.std = np.array(state["std"], dtype=np.float64)


class RankGauss:
    """Per-column piecewise-linear map through ``n_knots`` empirical quantiles onto N(0, 1)."""

    def __init__(self, n_columns: int, n_knots: int = 201, tail: float = 5e-4) -> None:
        self.probs = np.linspace(tail, 1.0 - tail, n_knots)
        self.targets = ndtri(self.probs)  # standard-normal quantiles of the knots
        # identity-like start: knots at the normal quantiles themselves
        self.knots = np.tile(self.targets, (n_columns, 1))

    def fit(self, values: np.ndarray, inv_updates: int = 0) -> None:
        """``values [M, n_columns]``: set the knots to the columns' empirical quantiles."""
        knots = np.quantile(values, self.probs, axis=0).T.astype(np.float64)
        self.knots = np.ascontiguousarray(np.maximum.accumulate(knots, axis=1))

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``x [..., n_columns]``; values beyond the outer knots are clamped."""
        knots = torch.as_tensor(self.knots, dtype=x.dtype)  # [C, K]
        targets = torch.as_tensor(self.targets, dtype=x.dtype)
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


class RankGaussThenStandardise:
    """:class:`RankGauss` while fewer than ``warmup`` iVAE updates have been made before the
    current fit, :class:`Standardiser` from then on (both fitted on every :meth:`fit`)."""

    def __init__(self, n_columns: int, n_knots: int, warmup: int) -> None:
        self.rank_gauss = RankGauss(n_columns, n_knots)
        self.standardiser = Standardiser(n_columns)
        self.warmup = warmup
        self.standardising = warmup == 0

    def fit(self, values: np.ndarray, inv_updates: int = 0) -> None:
        self.rank_gauss.fit(values)
        self.standardiser.fit(values)
        self.standardising = inv_updates >= self.warmup

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return (self.standardiser if self.standardising else self.rank_gauss)(x)

    def state_dict(self) -> dict:
        return {"rank_gauss": self.rank_gauss.state_dict(),
                "standardiser": self.standardiser.state_dict(),
                "standardising": self.standardising}

    def load_state_dict(self, state: dict) -> None:
        self.rank_gauss.load_state_dict(state["rank_gauss"])
        self.standardiser.load_state_dict(state["standardiser"])
        self.standardising = bool(state["standardising"])


Normaliser = Standardiser | RankGauss | RankGaussThenStandardise
NORMALISATIONS = ("rank_gauss_then_standardise", "standardise", "rank_gauss")


def make_normaliser(kind: str, n_columns: int, n_knots: int, warmup: int = 0) -> Normaliser:
    """The normaliser named ``kind`` (one of :data:`NORMALISATIONS`); ``warmup``: iVAE updates
    on the rank-Gauss map before ``rank_gauss_then_standardise`` switches."""
    if kind == "standardise":
        return Standardiser(n_columns)
    if kind == "rank_gauss":
        return RankGauss(n_columns, n_knots)
    if kind == "rank_gauss_then_standardise":
        return RankGaussThenStandardise(n_columns, n_knots, warmup)
    raise ValueError(f"unknown r_tilde normalisation {kind!r}; expected one of {NORMALISATIONS}")
