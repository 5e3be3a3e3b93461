"""``TrajectoryBatch``: the only input a reward model gets (observations, actions, Q).

Shapes: ``obs [B, T, N, D]`` float32, ``actions [B, T, N]`` int64 (discrete),
``episode_return [B]`` float32 (the episodic return Q, paper Eq. 2), ``mask [B, T]`` bool
(True = a real step; episodes shorter than T are padded at the end), and optionally
``next_obs [B, T, N, D]`` (the observation after each step; the team baselines read it, the
reward models do not: decision "next-obs-off").
Ground-truth rewards are deliberately not part of this type.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrajectoryBatch:
    obs: np.ndarray
    actions: np.ndarray
    episode_return: np.ndarray
    mask: np.ndarray | None = None
    next_obs: np.ndarray | None = None

    def __post_init__(self) -> None:
        obs = _finite_float("obs", self.obs, ndim=4)
        b, t, n, d = obs.shape
        if b == 0 or t == 0 or n == 0 or d == 0:
            raise ValueError(f"obs must be non-empty [B, T, N, D], got shape {obs.shape}")
        actions = np.asarray(self.actions)
        if actions.shape != (b, t, n):
            raise ValueError(f"actions must have shape (B, T, N) = {(b, t, n)}, "
                             f"got {actions.shape}")
        if not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be integers (discrete), got dtype {actions.dtype}")
        q = _finite_float("episode_return", self.episode_return, ndim=1)
        if q.shape != (b,):
            raise ValueError(f"episode_return must have shape (B,) = ({b},), got {q.shape}")
        if self.mask is None:
            mask = np.ones((b, t), dtype=bool)
        else:
            mask = np.asarray(self.mask)
            if mask.shape != (b, t):
                raise ValueError(f"mask must have shape (B, T) = {(b, t)}, got {mask.shape}")
            if mask.dtype != bool:
                raise ValueError(f"mask must be boolean, got dtype {mask.dtype}")
            empty = np.flatnonzero(~mask.any(axis=1))
            if empty.size:
                raise ValueError(f"mask: episode(s) {empty[:10].tolist()} have no real step "
                                 f"(all-masked episodes carry no information)")
            # Padding must come after the real steps: mask == [1]*len + [0]*(T - len).
            lengths = mask.sum(axis=1)
            if not np.array_equal(mask, np.arange(t)[None, :] < lengths[:, None]):
                raise ValueError("mask: real steps must form a prefix of each episode "
                                 "(pad only at the end)")
        next_obs = None
        if self.next_obs is not None:
            next_obs = _finite_float("next_obs", self.next_obs, ndim=4)
            if next_obs.shape != obs.shape:
                raise ValueError(f"next_obs must have the shape of obs {obs.shape}, "
                                 f"got {next_obs.shape}")
        object.__setattr__(self, "obs", obs)
        object.__setattr__(self, "actions", actions.astype(np.int64, copy=False))
        object.__setattr__(self, "episode_return", q)
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "next_obs", next_obs)

    # ------------------------------------------------------------- shapes
    @property
    def n_episodes(self) -> int:
        return self.obs.shape[0]

    @property
    def horizon(self) -> int:
        return self.obs.shape[1]

    @property
    def n_agents(self) -> int:
        return self.obs.shape[2]

    @property
    def obs_dim(self) -> int:
        return self.obs.shape[3]

    @property
    def lengths(self) -> np.ndarray:
        return self.mask.sum(axis=1)

    def check_compatible(self, obs_dim: int, n_actions: int, n_agents: int) -> None:
        """Raise ``ValueError`` if this batch does not fit a model of the given sizes."""
        if self.obs_dim != obs_dim:
            raise ValueError(f"obs: last dimension is {self.obs_dim}, the model expects {obs_dim}")
        if self.n_agents != n_agents:
            raise ValueError(f"obs: {self.n_agents} agents, the model expects {n_agents}")
        real = self.actions[self.mask]
        if real.size and (real.min() < 0 or real.max() >= n_actions):
            raise ValueError(f"actions: values must lie in 0..{n_actions - 1}, "
                             f"got range {real.min()}..{real.max()}")

    def select(self, index: np.ndarray) -> "TrajectoryBatch":
        """The episodes ``index`` (an index array or boolean mask over B)."""
        return TrajectoryBatch(
            obs=self.obs[index], actions=self.actions[index],
            episode_return=self.episode_return[index], mask=self.mask[index],
            next_obs=None if self.next_obs is None else self.next_obs[index],
        )


def _finite_float(name: str, value: np.ndarray, ndim: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{name} must be real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float32, copy=False)
    bad = ~np.isfinite(arr)
    if bad.any():
        where = np.argwhere(bad)[0].tolist()
        raise ValueError(f"{name} contains NaN or inf (first at index {where}); "
                         f"{int(bad.sum())} non-finite value(s)")
    return arr

