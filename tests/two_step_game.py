"""Test-only: the two-step cooperative matrix game of the QMIX paper (Rashid et al. 2018, Fig. 3).

Step 1 (state 1A): agent 0's action picks the next state (0 -> 2A, 1 -> 2B); reward 0.
Step 2: in 2A every joint action pays 7; in 2B the payoff is [[0, 1], [1, 8]]. The optimum is 8
(agent 0 picks 2B, then both play action 1); a purely additive value decomposition settles for 7.
Observations: one-hot state (3) + one-hot agent id (2). Every agent gets the team reward.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.tune.registry import register_env

NAME = "test_two_step_game"
PAYOFF_2B = np.array([[0.0, 1.0], [1.0, 8.0]])


class TwoStepGame(MultiAgentEnv):
    def __init__(self, config=None) -> None:
        super().__init__()
        self.possible_agents = ["agent_0", "agent_1"]
        self.agents = list(self.possible_agents)
        box = spaces.Box(0.0, 1.0, shape=(5,), dtype=np.float32)
        self.observation_spaces = {a: box for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(2) for a in self.possible_agents}

    def _obs(self):
        out = {}
        for i, a in enumerate(self.possible_agents):
            o = np.zeros(5, dtype=np.float32)
            o[self.state] = 1.0
            o[3 + i] = 1.0
            out[a] = o
        return out

    def reset(self, *, seed=None, options=None):
        self.state, self.t = 0, 0
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        a0, a1 = int(actions["agent_0"]), int(actions["agent_1"])
        if self.t == 0:
            reward, self.state = 0.0, 1 + a0
        else:
            reward = 7.0 if self.state == 1 else float(PAYOFF_2B[a0, a1])
        self.t += 1
        done = self.t >= 2
        if done:
            self.agents = []
        terms = {a: done for a in self.possible_agents} | {"__all__": done}
        truncs = {a: False for a in self.possible_agents} | {"__all__": False}
        return (self._obs(), {a: reward for a in self.possible_agents}, terms, truncs,
                {a: {} for a in self.possible_agents})


def register() -> str:
    register_env(NAME, lambda cfg: TwoStepGame(cfg))
    return NAME
