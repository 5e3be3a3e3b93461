"""PredatorPreyEnv reproduces mpe2 simple_tag_v3 physics and observations."""

from __future__ import annotations

import numpy as np
import pytest

from cast_rllib.envs import PRESETS, PredatorPreyEnv
from cast_rllib.envs.physics import N_ACTIONS
from mpe2_reference import make_reference, reference_state

STEPS = 250


def crowded_state(env: PredatorPreyEnv, rng: np.random.Generator, radius: float) -> dict:
    """Everything packed into a small square, so contact forces act often."""
    s = env.spec
    return {
        "predator_pos": rng.uniform(-radius, radius, (s.n_predators, 2)),
        "predator_vel": rng.uniform(-0.5, 0.5, (s.n_predators, 2)),
        "prey_pos": rng.uniform(-radius, radius, (s.n_prey, 2)),
        "prey_vel": rng.uniform(-0.5, 0.5, (s.n_prey, 2)),
        "landmark_pos": rng.uniform(-radius, radius, (s.n_landmarks, 2)),
    }


@pytest.mark.parametrize("n_predators", [3, 6])
def test_trajectories_match_mpe2(n_predators: int) -> None:
    rng = np.random.default_rng(n_predators)
    n_prey = PRESETS[n_predators].n_prey
    prey_actions = rng.integers(0, N_ACTIONS, size=(STEPS, n_prey))
    pred_actions = rng.integers(0, N_ACTIONS, size=(STEPS, n_predators))
    seen_prey_obs: list[np.ndarray] = []

    def scripted_prey(prey_obs: np.ndarray) -> np.ndarray:
        seen_prey_obs.append(prey_obs.copy())
        return prey_actions[len(seen_prey_obs) - 1]

    env = PredatorPreyEnv(n_predators=n_predators, max_steps=STEPS, prey_policy=scripted_prey)
    env.reset(options={"state": crowded_state(env, rng, radius=0.4)})
    ref = make_reference(env, max_cycles=STEPS + 10)
    ref_obs = {a: ref.unwrapped.observe(a) for a in ref.possible_agents}
    s = env.spec
    contacts = 0
    for t in range(STEPS):
        # The prey policy sees the pre-step observations: compare them after the step.
        actions = {f"adversary_{i}": int(pred_actions[t, i]) for i in range(n_predators)}
        actions |= {f"agent_{j}": int(prey_actions[t, j]) for j in range(n_prey)}
        obs, _, _, _, _ = env.step({f"predator_{i}": int(pred_actions[t, i])
                                    for i in range(n_predators)})
        for j in range(n_prey):
            np.testing.assert_allclose(seen_prey_obs[t][j], ref_obs[f"agent_{j}"], atol=1e-9)
        ref_obs, _, _, _, _ = ref.step(actions)
        ours, theirs = env.get_state(), reference_state(ref)
        for key in ours:
            np.testing.assert_allclose(ours[key], theirs[key], atol=1e-9, rtol=0, err_msg=key)
        for i in range(n_predators):
            np.testing.assert_allclose(obs[f"predator_{i}"], ref_obs[f"adversary_{i}"],
                                       atol=1e-9, rtol=0)
        all_pos = np.concatenate([ours["predator_pos"], ours["prey_pos"], ours["landmark_pos"]])
        sizes = np.array([s.predator_size] * s.n_predators + [s.prey_size] * s.n_prey
                         + [s.landmark_size] * s.n_landmarks)
        d = np.linalg.norm(all_pos[:, None] - all_pos[None], axis=-1) + np.eye(len(sizes)) * 9
        contacts += int((d < sizes[:, None] + sizes[None]).any())
    # The comparison is only meaningful if contact forces acted on many steps.
    assert contacts >= 20, contacts


def test_observation_layout_matches_mpe2_adversary() -> None:
    env = PredatorPreyEnv(n_predators=3, seed=0)
    obs, _ = env.reset()
    ref = make_reference(env, max_cycles=30)
    assert env.observation_space("predator_0").shape == ref.observation_space("adversary_0").shape
    for i in range(3):
        np.testing.assert_array_equal(obs[f"predator_{i}"], ref.unwrapped.observe(f"adversary_{i}"))
    assert obs["predator_0"].dtype == np.float32


@pytest.mark.parametrize("n_predators", [3, 15])
def test_observation_vectors_are_the_observation_pairs(n_predators: int) -> None:
    """Every (x, y) pair but the time / agent-index features, in order; the prey's relative
    positions among them have the env's predator-prey distances as lengths."""
    env = PredatorPreyEnv(n_predators=n_predators, seed=0, time_feature=True,
                          agent_id_feature=True)
    obs, _ = env.reset()
    vectors = env.observation_vectors()
    d = env.spec.predator_obs_dim
    assert vectors == tuple((k, k + 1) for k in range(0, d, 2))
    assert env.observation_space("predator_0").shape[0] == d + 1 + n_predators
    lengths = np.array([[np.hypot(obs[a][i], obs[a][j]) for i, j in vectors]
                        for a in env.possible_agents])
    true = env.world.predator_prey_distances()
    n_prey = env.spec.n_prey
    first_prey = 2 + env.spec.n_landmarks + n_predators - 1  # own vel, own pos, landmarks, ...
    np.testing.assert_allclose(lengths[:, first_prey:first_prey + n_prey], true, rtol=1e-5)


def test_presets_sizes_and_spawn() -> None:
    env = PredatorPreyEnv(n_predators=15, seed=0)
    env.reset()
    assert (env.spec.n_prey, env.spec.n_landmarks) == (5, 5)
    assert (env.spec.predator_size, env.spec.prey_size, env.spec.landmark_size) == (0.02, 0.01, 0.1)
    env6 = PredatorPreyEnv(n_predators=6, seed=0)
    positions = []
    for seed in range(50):
        env6.reset(seed=seed)
        st = env6.get_state()
        positions.append(np.abs(np.concatenate([st["predator_pos"], st["prey_pos"]])).max())
        assert np.abs(st["landmark_pos"]).max() <= 1.4
    assert 1.0 < max(positions) <= 1.5  # radius 1.5 preset for N=6
    other = PredatorPreyEnv(n_predators=7)
    assert (other.spec.n_prey, other.spec.n_landmarks) == (2, 2)


def test_reset_from_state_round_trips() -> None:
    env = PredatorPreyEnv(n_predators=6, seed=4)
    env.reset()
    for _ in range(7):
        env.step({a: 2 for a in env.agents})
    state = env.get_state()
    obs_a, _, _, _, _ = env.step({a: 1 for a in env.agents})
    env2 = PredatorPreyEnv(n_predators=6, seed=99)
    env2.reset(options={"state": state})
    obs_b, _, _, _, _ = env2.step({a: 1 for a in env2.agents})
    for a in obs_a:
        np.testing.assert_array_equal(obs_a[a], obs_b[a])
