"""Reward definitions of Appendix G.1, reward modes, seeding and configuration errors."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from cast_rllib.envs import PredatorPreyEnv, mixing_matrix, nonlinear_mixture, transform_a41


# ---- literal transcriptions of Listings 1-3 (OCR slips fixed: rotations by i, rev_i = rew_i) --
def _piecewise(x):
    return np.piecewise(x, [x < 0, x >= 0],
                        [lambda v: np.exp(v), lambda v: 5 * (1 + np.log(v + 1))])


def listing_1(rew):
    rew_i = copy.deepcopy(rew)
    rew_j = np.concatenate([rew_i[1:], rew_i[:1]])
    rew_jj = np.concatenate([rew_i[2:], rew_i[:2]])
    sum_rew_ij = 0.75 * rew_i + 0.5 * rew_j + 0.25 * rew_jj
    return _piecewise(sum_rew_ij)


def listing_2(rew):
    rew_i = copy.deepcopy(rew)
    sum_rew_ij = 2 * rew_i
    coef = 0.75
    for i in range(3):
        rew_j = np.concatenate([rew_i[i:], rew_i[:i]])
        sum_rew_ij += coef * rew_j
        coef *= 0.6
    return _piecewise(sum_rew_ij)


def listing_3(rew):
    rew_i = copy.deepcopy(rew)
    sum_rew_ij = rew_i  # the listing's alias: the in-place += below also updates rew_i
    coef = 0.75
    for i in range(6):
        rew_j = np.concatenate([rew_i[i:], rew_i[:i]])
        sum_rew_ij += coef * rew_j
        coef *= 0.8
    return _piecewise(sum_rew_ij)


@pytest.mark.parametrize("n, listing", [(3, listing_1), (6, listing_2), (15, listing_3)])
def test_mixtures_equal_listings(n, listing) -> None:
    rng = np.random.default_rng(n)
    for _ in range(200):
        r = rng.normal(0, 3, n) * rng.choice([0.01, 1.0])
        np.testing.assert_allclose(nonlinear_mixture(r), listing(r.copy()), rtol=1e-12, atol=1e-12)
        # the env applies the same mixing as one matrix product
        np.testing.assert_allclose(transform_a41(r @ mixing_matrix(n).T), listing(r.copy()),
                                   rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 9, 12, 15, 16, 30])
def test_mixtures_are_invertible(n) -> None:
    w = mixing_matrix(n)
    assert np.linalg.matrix_rank(w) == n
    assert np.linalg.cond(w) < 100
    x = np.linspace(-20, 20, 4001)
    y = transform_a41(x)
    assert np.all(np.diff(y) > 0)  # strictly increasing -> invertible
    r = np.random.default_rng(n).normal(size=(50, n))
    recovered = np.linalg.solve(w, _inverse_a41(nonlinear_mixture(r)).T).T
    np.testing.assert_allclose(recovered, r, atol=1e-8)


def _inverse_a41(y):
    return np.where(y < 1, np.log(np.clip(y, 1e-300, None)), np.exp(y / 5 - 1) - 1)


def _rollout(**kw):
    env = PredatorPreyEnv(**kw)
    env.reset(seed=kw.get("seed", 0))
    rng = np.random.default_rng(1)
    steps = []
    while env.agents:
        acts = {a: int(rng.integers(5)) for a in env.agents}
        steps.append(env.step(acts))
    return env, steps


@pytest.mark.parametrize("variant", ["linear", "nonlinear"])
@pytest.mark.parametrize("n", [3, 6, 15])
def test_episodic_return_is_sum_of_team_rewards(variant, n) -> None:
    env, steps = _rollout(n_predators=n, variant=variant, seed=3, prey_policy="still")
    assert len(steps) == 25
    team = [info["predator_0"]["team_reward"] for _, _, _, _, info in steps]
    for t, (_, rew, term, trunc, info) in enumerate(steps):
        last = t == len(steps) - 1
        assert all(v is last for v in term.values()) and not any(trunc.values())
        if not last:
            assert all(v == 0.0 for v in rew.values())
        tr = np.array([info[a]["transformed_reward"] for a in env.possible_agents])
        ind = np.array([info[a]["individual_reward"] for a in env.possible_agents])
        assert info["predator_0"]["team_reward"] == pytest.approx(tr.sum(), abs=1e-9)
        expected = ind if variant == "linear" else nonlinear_mixture(ind)
        np.testing.assert_allclose(tr, expected, rtol=1e-12)
    q = steps[-1][1]
    assert all(v == pytest.approx(sum(team), rel=1e-12) for v in q.values())


def test_individual_reward_definition() -> None:
    """r_i = -0.1 min_j d_ij + 10 #{j colliding with i}, on the post-step state."""
    env = PredatorPreyEnv(n_predators=3, prey_policy="still", variant="linear")
    state = {"predator_pos": np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
             "predator_vel": np.zeros((3, 2)), "prey_pos": np.array([[0.05, 0.0]]),
             "prey_vel": np.zeros((1, 2)), "landmark_pos": np.array([[5.0, 5.0], [-5.0, 5.0]])}
    env.reset(options={"state": state})
    _, _, _, _, info = env.step({a: 0 for a in env.agents})
    post = env.get_state()
    d = np.linalg.norm(post["predator_pos"] - post["prey_pos"][0], axis=1)
    caught = d < 0.075 + 0.05
    assert caught.tolist() == [True, False, False]
    for i in range(3):
        expected = -0.1 * d[i] + 10 * caught[i]
        assert info[f"predator_{i}"]["individual_reward"] == pytest.approx(expected, abs=1e-12)
        assert info[f"predator_{i}"]["catches"] == int(caught[i])


@pytest.mark.parametrize("mode, key", [("team", "team_reward"), ("individual", "individual_reward"),
                                       ("transformed", "transformed_reward")])
def test_dense_reward_modes(mode, key) -> None:
    _, steps = _rollout(n_predators=6, variant="nonlinear", reward_mode=mode, seed=5)
    for _, rew, _, _, info in steps:
        for a, r in rew.items():
            assert r == info[a][key]


def test_seeding_is_repeatable() -> None:
    _, a = _rollout(n_predators=6, seed=11, prey_policy="random")
    _, b = _rollout(n_predators=6, seed=11, prey_policy="random")
    _, c = _rollout(n_predators=6, seed=12, prey_policy="random")
    obs = lambda steps: np.stack([s[0]["predator_3"] for s in steps])  # noqa: E731
    np.testing.assert_array_equal(obs(a), obs(b))
    assert not np.array_equal(obs(a), obs(c))


def _chase(obs: np.ndarray, n_landmarks: int, n_predators: int) -> int:
    """Predator heuristic: move along the larger axis of the first prey's relative position."""
    k = 4 + 2 * n_landmarks + 2 * (n_predators - 1)
    dx, dy = obs[k], obs[k + 1]
    return (2 if dx > 0 else 1) if abs(dx) > abs(dy) else (4 if dy > 0 else 3)


def test_flee_prey_is_deterministic_and_escapes() -> None:
    def catches(policy: str) -> tuple[int, list]:
        env = PredatorPreyEnv(n_predators=3, prey_policy=policy)
        total, trace = 0, []
        for ep in range(20):
            obs, _ = env.reset(seed=ep)
            while env.agents:
                obs, _, _, _, info = env.step({a: _chase(o, 2, 3) for a, o in obs.items()})
                total += sum(i["catches"] for i in info.values())
                trace.append(obs["predator_0"].copy())
        return total, trace
    flee_catches, trace_a = catches("flee")
    _, trace_b = catches("flee")
    np.testing.assert_array_equal(np.stack(trace_a), np.stack(trace_b))
    still_catches, _ = catches("still")
    assert flee_catches < 0.5 * still_catches, (flee_catches, still_catches)


def test_time_feature() -> None:
    env = PredatorPreyEnv(n_predators=3, time_feature=True, max_steps=4, seed=0)
    obs, _ = env.reset()
    assert env.observation_space("predator_0").shape == (17,)
    assert obs["predator_1"][-1] == 0.0
    for t in range(1, 5):
        obs, *_ = env.step({a: 0 for a in env.agents})
        assert obs["predator_1"][-1] == pytest.approx(t / 4)


@pytest.mark.parametrize("kwargs, match", [
    ({"colour": "red"}, "unknown .* key.*colour"),
    ({"n_predators": 0}, "n_predators"),
    ({"n_predators": 2.5}, "n_predators"),
    ({"variant": "cubic"}, "variant must be one of .*linear"),
    ({"reward_mode": "dense"}, "reward_mode must be one of .*episodic"),
    ({"prey_policy": "smart"}, "prey_policy must be one of"),
    ({"prey_policy": 3}, "prey_policy must be one of .* or a callable"),
    ({"max_steps": 0}, "max_steps"),
])
def test_bad_config_raises(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        PredatorPreyEnv(**kwargs)


def test_bad_actions_and_prey_outputs_raise() -> None:
    env = PredatorPreyEnv(n_predators=3, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"missing \['predator_2'\]"):
        env.step({"predator_0": 0, "predator_1": 0})
    with pytest.raises(ValueError, match=r"unknown \['prey_0'\]"):
        env.step({"predator_0": 0, "predator_1": 0, "predator_2": 0, "prey_0": 1})
    with pytest.raises(ValueError, match="0..4"):
        env.step({"predator_0": 0, "predator_1": 0, "predator_2": 7})
    for wrong in (1.0, True, np.array(3.0), "1", None):
        with pytest.raises(ValueError, match="not bools or floats"):
            env.step({"predator_0": 0, "predator_1": 0, "predator_2": wrong})
    for fine in (np.int64(1), np.array(3), np.uint8(4)):  # RLlib's integer types step
        env.step({"predator_0": 0, "predator_1": 0, "predator_2": fine})
    for options, match in (("x", r"takes None or a dict \(key 'state'\)"),
                           ({"state": None}, r"options\['state'\] must be a dict")):
        with pytest.raises(ValueError, match=match):
            env.reset(options=options)
    bad = PredatorPreyEnv(n_predators=3, prey_policy=lambda obs: [9])
    bad.reset(seed=0)
    with pytest.raises(ValueError, match="prey_policy"):
        bad.step({a: 0 for a in bad.agents})
    with pytest.raises(ValueError, match="prey_pos"):
        env.reset(options={"state": {**env.get_state(), "prey_pos": np.zeros((3, 2))}})
    env2, _ = _rollout(n_predators=3, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env2.step({a: 0 for a in env2.possible_agents})
