"""Observation features of the reward networks: the observation, plus (optionally) the log
length of named 2-D vectors in it (ours; not in the paper).

A reward that fires inside a small disk of a relative position (a catch in Predator-Prey) is a
needle for an MLP on standardised coordinates: at N=15 the catch radius 0.03 is 0.034 std of a
relative position, and Phi_trans does not find it from Q, nor even from per-step supervision
(decision "obs-vectors"). The same disk is a half-line of ``log |v|``. The feature
is a fixed function of the observation, so the reward model still sees observations, actions
and Q only; which dimensions form vectors is the environment's layout, not its reward.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

OBS_VECTOR_EPS = 1e-3  # ours: keeps log(|v| + eps) finite at |v| = 0


def check_obs_vectors(vectors: Sequence[Sequence[int]], obs_dim: int, owner: str
                      ) -> tuple[tuple[int, int], ...]:
    """``vectors`` as a tuple of ``(i, j)`` pairs of distinct dimensions in ``[0, obs_dim)``;
    anything else raises ``ValueError`` naming ``owner.obs_vectors``."""
    out = []
    for pair in vectors:  # Python or numpy integers, e.g. the rows of an integer array
        ok = (isinstance(pair, (tuple, list, np.ndarray)) and len(pair) == 2
              and all(isinstance(i, (int, np.integer)) and not isinstance(i, bool)
                      and 0 <= i < obs_dim for i in pair) and pair[0] != pair[1])
        if not ok:
            raise ValueError(f"{owner}.obs_vectors: each entry must be a pair of two distinct "
                             f"observation dimensions in [0, {obs_dim}), got {pair!r}")
        out.append((int(pair[0]), int(pair[1])))
    return tuple(out)


class ObsFeatures:
    """``o [..., D] -> [o, log(|(o_i, o_j)| + eps) for (i, j) in vectors] [..., D + P]``
    (``eps`` = :data:`OBS_VECTOR_EPS`)."""

    def __init__(self, obs_dim: int, vectors: Sequence[Sequence[int]]) -> None:
        self.obs_dim = obs_dim
        self.vectors = tuple(tuple(p) for p in vectors)
        self._i = np.array([p[0] for p in self.vectors], dtype=np.int64)
        self._j = np.array([p[1] for p in self.vectors], dtype=np.int64)

    @property
    def n_features(self) -> int:
        return self.obs_dim + len(self.vectors)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if not self.vectors:
            return obs
        length = np.hypot(obs[..., self._i], obs[..., self._j])
        return np.concatenate([obs, np.log(length + OBS_VECTOR_EPS).astype(obs.dtype)], axis=-1)

    def mask(self, c: torch.Tensor) -> torch.Tensor:
        """The causal mask ``c [N, D]`` extended to the features ``[N, D + P]``: a vector's
        length is kept as far as both of its dimensions are (``C_i * C_j``)."""
        if not self.vectors:
            return c
        return torch.cat([c, c[:, self._i] * c[:, self._j]], dim=-1)
