"""Test-only: mpe2 simple_spread_v3 as an episodic-return RLlib multi-agent env."""

from __future__ import annotations

from mpe2 import simple_spread_v3
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.tune.registry import register_env

NAME = "test_episodic_spread"


class EpisodicSpread(MultiAgentEnv):
    """Pays every agent the summed shared reward at the last step (0 before), terminates at T."""

    def __init__(self, config=None) -> None:
        super().__init__()
        config = dict(config or {})
        self.horizon = int(config.get("max_cycles", 25))
        self.env = simple_spread_v3.parallel_env(N=int(config.get("N", 3)),
                                                 max_cycles=self.horizon + 5)
        self.possible_agents = list(self.env.possible_agents)
        self.agents = list(self.possible_agents)
        self.observation_spaces = {a: self.env.observation_space(a) for a in self.possible_agents}
        self.action_spaces = {a: self.env.action_space(a) for a in self.possible_agents}
        self._seed = config.get("seed")

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed if seed is not None else self._seed)
        self._seed = None
        self.t, self.total = 0, 0.0
        self.agents = list(self.possible_agents)
        return obs, infos

    def step(self, actions):
        obs, rew, _, _, infos = self.env.step(actions)
        self.t += 1
        self.total += sum(rew.values()) / len(rew)
        done = self.t >= self.horizon
        rewards = {a: (self.total if done else 0.0) for a in self.possible_agents}
        terms = {a: done for a in self.possible_agents}
        terms["__all__"] = done
        truncs = {a: False for a in self.possible_agents}
        truncs["__all__"] = False
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, {a: {} for a in self.possible_agents}


def register() -> str:
    register_env(NAME, lambda cfg: EpisodicSpread(cfg))
    return NAME
