"""Synthetic trajectory batches with known answers.

:func:`synthetic_batch` returns a :class:`TrajectoryBatch` (what a reward model may see) and a
:class:`GroundTruth` (what only evaluation metrics may see); Predator-Prey rollouts with the same
pair live beside the env (``cast_rllib.envs.episodes``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cast_rllib.decomposition.batch import TrajectoryBatch

MIXTURES = ("identity", "circulant")  # by name; any other mixture is given as a function


@dataclass(frozen=True)
class GroundTruth:
    """Per-step truths for evaluation only (never for fitting)."""

    individual: np.ndarray  # r [B, T, N]
    transformed: np.ndarray  # r_tilde = g(r) [B, T, N]
    causal_mask: np.ndarray  # [N, D] bool: dims that drive each agent's reward
    catches: np.ndarray | None = None  # [B, T, N] (env rollouts only)

    @property
    def team(self) -> np.ndarray:
        return self.transformed.sum(axis=-1)


def circulant_mixture(r: np.ndarray) -> np.ndarray:
    """``r + 0.5 roll(r, -1) + 0.25 roll(r, -2)`` over the agent axis (invertible)."""
    return r + 0.5 * np.roll(r, -1, axis=-1) + 0.25 * np.roll(r, -2, axis=-1)


Mixture = str | Callable[[np.ndarray], np.ndarray]


def mixture_fn(mixture: Mixture) -> Callable[[np.ndarray], np.ndarray]:
    """``identity``, ``circulant`` (linear), or a function ``g`` of ``r [..., N]`` itself (e.g.
    the paper's nonlinear mixture, ``cast_rllib.envs.mixtures.nonlinear_mixture``)."""
    if callable(mixture):
        return mixture
    if mixture == "identity":
        return lambda r: r
    if mixture == "circulant":
        return circulant_mixture
    raise ValueError(f"mixture must be one of {MIXTURES} or a function, got {mixture!r}")


def synthetic_batch(n_episodes: int, horizon: int = 10, n_agents: int = 3, obs_dim: int = 8,
                    n_relevant: int = 2, n_actions: int = 5, mixture: Mixture = "identity",
                    noise_std: float = 0.0, variable_length: bool = False, seed: int = 0,
                    function_seed: int = 0) -> tuple[TrajectoryBatch, GroundTruth]:
    """Episodes whose individual rewards depend on ``n_relevant`` known observation dims.

    Observations are i.i.d. standard normal; agent n's reward reads the dims
    ``S_n = {(n + k) mod D : k < n_relevant}`` and its action:
    ``r = tanh(w_n . o[S_n]) + 0.3 * 1[a == n mod A] - 0.5`` (so the paper's piecewise
    transform sees both signs), ``r_tilde_t = g(r_t)`` and ``Q = sum_t sum_n r_tilde_t^n``
    plus Gaussian noise of std ``noise_std``. ``function_seed`` draws the weights ``w_n`` (keep
    it fixed to get train and test sets of one task); ``seed`` draws the episodes.
    """
    if n_relevant < 1 or n_relevant > obs_dim:
        raise ValueError(f"n_relevant must lie in 1..obs_dim={obs_dim}, got {n_relevant}")
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n_episodes, horizon, n_agents, obs_dim)).astype(np.float32)
    actions = rng.integers(0, n_actions, size=(n_episodes, horizon, n_agents))
    task_rng = np.random.default_rng(function_seed)
    true_mask = np.zeros((n_agents, obs_dim), dtype=bool)
    weights = np.zeros((n_agents, obs_dim))
    for n in range(n_agents):
        dims = [(n + k) % obs_dim for k in range(n_relevant)]
        true_mask[n, dims] = True
        weights[n, dims] = (task_rng.choice([-1.0, 1.0], size=n_relevant)
                            * task_rng.uniform(0.7, 1.3, n_relevant))
    drive = np.einsum("btnd,nd->btn", obs, weights)
    preferred = (np.arange(n_agents) % n_actions)[None, None, :]
    individual = np.tanh(drive) + 0.3 * (actions == preferred) - 0.5
    if variable_length:
        lengths = rng.integers(max(1, horizon // 2), horizon + 1, size=n_episodes)
        mask = np.arange(horizon)[None, :] < lengths[:, None]
    else:
        mask = np.ones((n_episodes, horizon), dtype=bool)
    individual = individual * mask[..., None]
    transformed = mixture_fn(mixture)(individual) * mask[..., None]
    q = transformed.sum(axis=(1, 2)) + noise_std * rng.normal(size=n_episodes)
    batch = TrajectoryBatch(obs=obs, actions=actions, episode_return=q.astype(np.float32),
                            mask=mask)
    return batch, GroundTruth(individual=individual, transformed=transformed,
                              causal_mask=true_mask)
