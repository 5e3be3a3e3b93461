"""Predator-Prey rollouts as a decomposition batch with its ground truth (for benchmarks and tests).

:func:`collect_env_episodes` returns a :class:`~cast_rllib.decomposition.TrajectoryBatch` (what a
reward model may see) and a :class:`~cast_rllib.decomposition.synthetic.GroundTruth` (what only
evaluation metrics may see); the observation layout comes from :class:`.physics.WorldSpec`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.decomposition.synthetic import GroundTruth
from cast_rllib.envs.physics import predator_prey_truth_mask
from cast_rllib.envs.predator_prey import PredatorPreyEnv


def collect_env_episodes(n_episodes: int, seed: int = 0,
                         policy: Callable[[dict[str, np.ndarray]], dict[str, int]] | None = None,
                         keep_next_obs: bool = False,
                         **env_kwargs) -> tuple[TrajectoryBatch, GroundTruth]:
    """Roll out ``PredatorPreyEnv(**env_kwargs)`` (episodic reward) for ``n_episodes``.

    ``policy(obs_dict) -> action_dict``; default: uniform random predators. The batch holds
    observations, actions, next observations only with ``keep_next_obs`` (they double the
    memory, and no reward model reads them) and Q from the env's
    *rewards*; the ground truth comes from the infos, for evaluation only.
    """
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
    mask = predator_prey_truth_mask(env.spec, d)
    return batch, GroundTruth(individual=truth["individual"], transformed=truth["transformed"],
                              causal_mask=mask, catches=truth["catches"])
