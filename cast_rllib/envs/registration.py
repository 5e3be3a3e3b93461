"""RLlib registration: ``"cast_predator_prey"`` as a predators-only ``MultiAgentEnv``.

RLlib's own ``ParallelPettingZooEnv`` would expose every agent of a PettingZoo env in set order;
this wrapper exposes exactly ``predator_0 .. predator_{N-1}`` (in that order), adds the
``"__all__"`` flags RLlib needs and accepts the same keys as :class:`PredatorPreyEnv` in its
``env_config``.

Seeding: the env_config ``seed`` is mixed with the EnvRunner's ``worker_index`` and the
sub-env's construction index, so that ``num_envs_per_env_runner > 1`` sub-envs start from
different generators. Beware: RLlib's env checker (on unless ``disable_env_checking=True``)
calls ``reset(seed=42)`` on *every* sub-env, which makes them replay identical episodes unless
the algorithm has a seed (``config.debugging(seed=...)``: RLlib then reseeds sub-env ``i`` with
``seed + worker_index + i`` at its first sample). ``cast_ppo_config`` always sets a seed.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import numpy as np
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.tune.registry import register_env

from cast_rllib.envs.config import ENV_NAME
from cast_rllib.envs.predator_prey import PredatorPreyEnv

_instance_counter = itertools.count()


def _mixed_seed(seed: int | None, worker_index: int, instance: int) -> int | None:
    if seed is None:
        return None
    return int(np.random.SeedSequence([seed, worker_index, instance]).generate_state(1)[0])


class PredatorPreyMultiAgentEnv(MultiAgentEnv):
    """Predators-only RLlib view of :class:`PredatorPreyEnv` (same config keys)."""

    def __init__(self, env_config: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        config = dict(env_config or {})
        worker_index = int(getattr(env_config, "worker_index", 0) or 0)
        config["seed"] = _mixed_seed(config.get("seed"), worker_index, next(_instance_counter))
        self.par_env = PredatorPreyEnv(**config)
        self.possible_agents = list(self.par_env.possible_agents)
        self.agents = list(self.possible_agents)
        self.observation_spaces = dict(self.par_env.observation_spaces)
        self.action_spaces = dict(self.par_env.action_spaces)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, infos = self.par_env.reset(seed=seed, options=options)
        self.agents = list(self.par_env.agents)
        return obs, infos

    def step(self, action_dict: dict):
        obs, rewards, terms, truncs, infos = self.par_env.step(action_dict)
        terms["__all__"] = all(terms.values())
        truncs["__all__"] = False
        self.agents = list(self.par_env.agents)
        return obs, rewards, terms, truncs, infos

    def get_state(self) -> dict[str, np.ndarray]:
        return self.par_env.get_state()


def register(name: str = ENV_NAME) -> str:
    """Register the env in Ray Tune's registry (call in every driver process); returns ``name``."""
    register_env(name, lambda env_config: PredatorPreyMultiAgentEnv(env_config))
    return name
