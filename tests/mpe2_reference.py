"""Helpers that drive mpe2 ``simple_tag_v3`` in lock-step with ``PredatorPreyEnv`` (tests only)."""

from __future__ import annotations

import numpy as np
from mpe2 import simple_tag_v3

from cast_rllib.envs import PredatorPreyEnv


def make_reference(env: PredatorPreyEnv, max_cycles: int):
    """An mpe2 parallel env with the same entity counts, set to ``env``'s current state."""
    spec = env.spec
    ref = simple_tag_v3.parallel_env(num_good=spec.n_prey, num_adversaries=spec.n_predators,
                                     num_obstacles=spec.n_landmarks, max_cycles=max_cycles)
    ref.reset(seed=0)
    state = env.get_state()
    world = ref.unwrapped.world
    for i, agent in enumerate(world.agents):
        kind, k = ("predator", i) if agent.adversary else ("prey", i - spec.n_predators)
        agent.state.p_pos = state[f"{kind}_pos"][k].copy()
        agent.state.p_vel = state[f"{kind}_vel"][k].copy()
    for j, landmark in enumerate(world.landmarks):
        landmark.state.p_pos = state["landmark_pos"][j].copy()
    return ref


def reference_state(ref) -> dict[str, np.ndarray]:
    agents = ref.unwrapped.world.agents
    pred = [a for a in agents if a.adversary]
    prey = [a for a in agents if not a.adversary]
    return {
        "predator_pos": np.array([a.state.p_pos for a in pred]),
        "predator_vel": np.array([a.state.p_vel for a in pred]),
        "prey_pos": np.array([a.state.p_pos for a in prey]),
        "prey_vel": np.array([a.state.p_vel for a in prey]),
        "landmark_pos": np.array([lm.state.p_pos for lm in ref.unwrapped.world.landmarks]),
    }
