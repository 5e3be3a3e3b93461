"""``PredatorPreyBatch``: many Predator-Prey envs stepped as one array program.

It drives ``B`` :class:`~cast_rllib.envs.predator_prey.PredatorPreyEnv` instances (same
config) through one batched :class:`~cast_rllib.envs.physics.World`: a step is one physics
update, one reward computation and one observation gather for all of them. Each env keeps its
own random generator (spawn positions, random prey), and every quantity is computed by the
same operations as the single env's, so env ``i`` of the batch follows exactly the trajectory
that ``envs[i]`` would follow on its own (tested bit for bit). Rewards and infos come back as
arrays; the scalar env's dicts are built from them only where an RLlib episode needs them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cast_rllib.envs.physics import World
from cast_rllib.envs.predator_prey import (PredatorPreyEnv, individual_rewards,
                                           predator_observations, spawn, team_reward,
                                           transformed_rewards)
from cast_rllib.envs.prey import flee_actions, still_actions

BATCHED_PREY_POLICIES = ("flee", "random", "still")


@dataclass
class BatchStep:
    """What one batched step returns (``B`` envs, ``N`` predators)."""

    obs: np.ndarray  # [B, N, D] float32, the observations after the step
    rewards: np.ndarray  # [B, N] float64: what each env's ``step`` pays (its reward_mode)
    individual: np.ndarray  # [B, N] ground truth r (infos, evaluation only)
    transformed: np.ndarray  # [B, N] g(r)
    team: np.ndarray  # [B] R_t
    catches: np.ndarray  # [B, N] int
    done: bool  # the horizon is reached (every env terminates at the same step)


def batchable(env: PredatorPreyEnv) -> bool:
    """Whether ``env``'s prey can be moved in a batch (a user callable prey cannot)."""
    return isinstance(env.config.prey_policy, str) and \
        env.config.prey_policy in BATCHED_PREY_POLICIES


class PredatorPreyBatch:
    """``B`` envs of one config stepped together; see the module docstring."""

    def __init__(self, envs: Sequence[PredatorPreyEnv]) -> None:
        if not envs:
            raise ValueError("PredatorPreyBatch needs at least one env")
        self.envs = list(envs)
        first = self.envs[0]
        for env in self.envs:
            if dataclasses.replace(env.config, seed=first.config.seed) != first.config:
                raise ValueError("PredatorPreyBatch: every env must have the same config "
                                 "(seeds aside)")
            if not batchable(env):
                raise ValueError(f"PredatorPreyBatch: prey_policy must be one of "
                                 f"{BATCHED_PREY_POLICIES}, got {env.config.prey_policy!r}")
        self.config, self.spec = first.config, first.spec
        self.n_envs = len(self.envs)
        self.world = World(self.spec, batch=self.n_envs)
        self._mixing_t = first._mixing_t
        self._episode_return = np.zeros(self.n_envs)
        self._joint = np.zeros((self.n_envs, self.spec.n_agents), dtype=np.int64)
        self.t = 0

    def reset(self, seeds: Sequence[int | None] | None = None) -> np.ndarray:
        """Reset every env (``seeds[i]`` reseeds env ``i`` as ``reset(seed=...)`` does);
        returns the observations ``[B, N, D]``."""
        seeds = [None] * self.n_envs if seeds is None else list(seeds)
        pos = np.empty((self.n_envs, self.spec.n_agents, 2))
        landmarks = np.empty((self.n_envs, self.spec.n_landmarks, 2))
        for i, (env, seed) in enumerate(zip(self.envs, seeds)):
            if seed is not None:
                env._rng = np.random.default_rng(seed)
            pos[i], landmarks[i] = spawn(env._rng, self.spec, env.spawn_radius)
        self.world.set_state(pos, np.zeros_like(pos), landmarks)
        self.t = 0
        self._episode_return[:] = 0.0
        return predator_observations(self.world, self.config, self.t)

    def step(self, actions: np.ndarray) -> BatchStep:
        """Advance every env by one step given predator actions ``[B, N]`` (ints 0..4)."""
        if self.t >= self.config.max_steps:
            raise RuntimeError("step() called on finished episodes: call reset() first")
        n = self.spec.n_predators
        self._joint[:, :n] = actions
        self._joint[:, n:] = self._prey_actions()
        self.world.step(self._joint)
        self.t += 1
        individual, catches = individual_rewards(self.world)
        transformed = transformed_rewards(individual, self._mixing_t)
        team = team_reward(transformed)
        self._episode_return += team
        done = self.t >= self.config.max_steps
        mode = self.config.reward_mode
        if mode == "episodic":
            paid = self._episode_return if done else np.zeros(self.n_envs)
            rewards = np.repeat(paid[:, None], n, axis=1)
        elif mode == "team":
            rewards = np.repeat(team[:, None], n, axis=1)
        else:
            rewards = individual if mode == "individual" else transformed
        obs = predator_observations(self.world, self.config, self.t)
        return BatchStep(obs=obs, rewards=rewards, individual=individual,
                         transformed=transformed, team=team,
                         catches=np.asarray(catches, dtype=np.int64), done=done)

    def _prey_actions(self) -> np.ndarray:
        policy = self.config.prey_policy
        if policy == "flee":
            return flee_actions(self.world)
        if policy == "still":
            return still_actions(self.world)
        # random: each env draws from its own generator, exactly as on its own
        return np.stack([env._prey_actions(env.world) for env in self.envs])
