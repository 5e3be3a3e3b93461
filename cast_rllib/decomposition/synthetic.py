"""Trajectory batches with known answers: synthetic data and Predator-Prey rollouts.

Both return a :class:`TrajectoryBatch` (what a reward model may see) and a
:class:`GroundTruth` (what only evaluation metrics may see).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.envs.mixtures import nonlinear_mixture

MIXTURES = ("identity", "circulant", "nonlinear")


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


def mixture_fn(name: str) -> Callable[[np.ndarray], np.ndarray]:
    """``identity``, ``circulant`` (linear) or ``nonlinear`` (Listings 1-3 + Eq. A41)."""
    if name == "identity":
        return lambda r: r
    if name == "circulant":
        return circulant_mixture
    if name == "nonlinear":
        return nonlinear_mixture
    raise ValueError(f"mixture must be one of {MIXTURES}, got {name!r}")


def synthetic_batch(n_episodes: int, horizon: int = 10, n_agents: int = 3, obs_dim: int = 8,
                    n_relevant: int = 2, n_actions: int = 5, mixture: str = "identity",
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


def predator_prey_truth_mask(n_predators: int, n_prey: int, n_landmarks: int,
                             time_feature: bool = False) -> np.ndarray:
    """Reward-relevant predator observation dims: the prey's relative positions (Fig. 4)."""
    start = 4 + 2 * n_landmarks + 2 * (n_predators - 1)
    dim = 4 + 2 * n_landmarks + 2 * (n_predators + n_prey - 1) + 2 * n_prey + int(time_feature)
    mask = np.zeros((n_predators, dim), dtype=bool)
    mask[:, start:start + 2 * n_prey] = True
    return mask


def collect_env_episodes(n_episodes: int, seed: int = 0,
                         policy: Callable[[dict[str, np.ndarray]], dict[str, int]] | None = None,
                         keep_next_obs: bool = True,
                         **env_kwargs) -> tuple[TrajectoryBatch, GroundTruth]:
    """Roll out ``PredatorPreyEnv(**env_kwargs)`` (episodic reward) for ``n_episodes``.

    ``policy(obs_dict) -> action_dict``; default: uniform random predators. The batch holds
    observations, actions, next observations (unless ``keep_next_obs`` is False: they double
    the memory, and only ``CASTConfig.use_next_obs`` reads them) and Q from the env's
    *rewards*; the ground truth comes from the infos, for evaluation only.
    """
    from cast_rllib.envs import PredatorPreyEnv

    env = PredatorPreyEnv(**{**env_kwargs, "reward_mode": "episodic"})
    rng = np.random.default_rng(seed)
    agents = env.possible_agents
    n, t_max, d = len(agents), env.max_steps, env.observation_space(agents[0]).shape[0]
    obs = np.zeros((n_episodes, t_max, n, d), dtype=np.float32)
    next_obs = np.zeros_like(obs) if keep_next_obs else None
    actions = np.zeros((n_episodes, t_max, n), dtype=np.int64)
    truth = {k: np.zeros((n_episodes, t_max, n)) for k in ("individual", "transformed", "catches")}
    q = np.zeros(n_episodes, dtype=np.float32)
    for b in range(n_episodes):
        o, _ = env.reset(seed=int(rng.integers(2**31)))
        for t in range(t_max):
            if policy is not None:
                act = policy(o)
            else:
                act = dict(zip(agents, rng.integers(0, 5, n).tolist()))
            o2, rew, _, _, info = env.step(act)
            obs[b, t] = [o[a] for a in agents]
            if next_obs is not None:
                next_obs[b, t] = [o2[a] for a in agents]
            actions[b, t] = [act[a] for a in agents]
            for key, name in (("individual", "individual_reward"),
                              ("transformed", "transformed_reward"), ("catches", "catches")):
                truth[key][b, t] = [info[a][name] for a in agents]
            o = o2
        q[b] = rew[agents[0]]
    batch = TrajectoryBatch(obs=obs, actions=actions, episode_return=q, next_obs=next_obs)
    mask = predator_prey_truth_mask(n, env.spec.n_prey, env.spec.n_landmarks,
                                    env.config.time_feature)
    return batch, GroundTruth(individual=truth["individual"], transformed=truth["transformed"],
                              causal_mask=mask, catches=truth["catches"])
