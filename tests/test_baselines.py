"""QMIX, COMA and SQDDPG: their defining math on hand-checked cases, a known-optimum game, and
short end-to-end runs (with checkpoint/restore) on Predator-Prey N=3."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from ray.rllib.algorithms.algorithm import Algorithm

from cast_rllib.algorithms.registry import build_config
from cast_rllib.algorithms.team import team_config
from cast_rllib.algorithms.team.coma import counterfactual_advantage, td_lambda_targets
from cast_rllib.algorithms.team.qmix import QMixer
from cast_rllib.algorithms.team.sqddpg import (SQDDPGSettings, sample_coalition_masks,
                                               sample_permutations, shapley_values)
from cast_rllib.decomposition.stas import coalition_masks
from two_step_game import TwoStepGame
from two_step_game import register as register_two_step

TINY = {"num_envs_per_env_runner": 4, "evaluation_interval": 1, "evaluation_episodes": 2}
SMALL_REPLAY = {"batch_episodes": 8, "learning_starts_episodes": 8, "updates_per_iteration": 2}


def _module(algo):
    return algo.learner_group._learner.module["shared"]


def _train_two(algo, *loss_keys: str) -> dict:
    """Two iterations; the named learner losses and the eval return must be finite."""
    for _ in range(2):
        result = algo.train()
    for key in loss_keys:
        assert math.isfinite(result["learners"]["shared"][key]), key
    assert math.isfinite(result["eval/episode_return_mean"])
    return result


def _tiny(method: str, **settings):
    return team_config(method, 3, "nonlinear", seed=0, harness=TINY, settings=settings,
                       train_batch_size=100)


# ----------------------------------------------------------------------------- QMIX
@pytest.mark.parametrize("hyper_layers", [1, 2])
def test_qmix_mixer_is_monotonic_in_every_agent_q(hyper_layers: int) -> None:
    torch.manual_seed(0)
    mixer = QMixer(n_agents=4, state_dim=12, embed=8, hyper_hidden=16, hyper_layers=hyper_layers)
    q = torch.randn(256, 4, requires_grad=True)
    state = torch.randn(256, 12) * 3
    grad = torch.autograd.grad(mixer(q, state).sum(), q)[0]
    assert grad.shape == (256, 4)
    assert (grad >= 0).all() and (grad > 0).any()


def _agent_out(module, obs: torch.Tensor) -> torch.Tensor:
    """The agent network's first-step output for ``obs [B, D]`` (any agent architecture)."""
    return module.agent_step(module.agent, obs, None)[0]


def _greedy_return(module) -> float:
    """One greedy episode, the module state (GRU, last action) carried as the EnvRunner does."""
    env = TwoStepGame()
    obs, _ = env.reset()
    n = len(env.possible_agents)
    state = {k: v.expand(n, -1) for k, v in module.get_initial_state().items()}
    total = 0.0
    for _ in range(2):
        batch = torch.tensor(np.stack([obs[a] for a in env.possible_agents]))
        if module.is_stateful():
            out = module.forward_inference({"obs": batch[:, None], "state_in": state})
            actions, state = out["actions"][:, 0].tolist(), out["state_out"]
        else:
            actions = module.forward_inference({"obs": batch})["actions"].tolist()
        obs, rewards, *_ = env.step(dict(zip(env.possible_agents, actions)))
        total += rewards["agent_0"]
    return total


def test_qmix_reaches_the_two_step_game_optimum() -> None:
    """Uniform exploration (epsilon = 1), as in the QMIX paper's experiment: the greedy joint
    policy must return the optimum 8 (an additive decomposition gets 7). Calibrated with the
    default GRU + last-action agent and two-layer hypernetworks: 4/4 seeds reach 8 by
    iteration 33 and stay there; the test trains 60. (The one-layer default learns it more
    slowly here: 4 seeds settle between iterations 38 and 53, one still flipping to 7.)"""
    config = team_config(
        "qmix", seed=0, env=register_two_step(), env_config={},
        harness={"num_envs_per_env_runner": 16, "evaluation_interval": 0},
        settings={"epsilon_start": 1.0, "epsilon_end": 1.0, "batch_episodes": 32,
                  "learning_starts_episodes": 32, "updates_per_iteration": 10,
                  "target_update_updates": 40, "replay_episodes": 500,
                  "hypernet_layers": 2},
        train_batch_size=64)
    algo = config.build_algo()
    try:
        assert _module(algo).n_agents == 2
        for _ in range(60):
            algo.train()
        assert _greedy_return(_module(algo)) == 8.0
    finally:
        algo.stop()


def test_qmix_trains_on_predator_prey_and_restores_exactly(tmp_path) -> None:
    algo = _tiny("qmix", **SMALL_REPLAY).build_algo()
    probe = torch.randn(6, _module(algo).obs_dim)
    try:
        for _ in range(2):
            result = algo.train()
        assert math.isfinite(result["eval/episode_return_mean"])
        assert math.isfinite(result["learners"]["shared"]["qmix_td_loss"])
        before = _agent_out(_module(algo), probe)
        replay = len(algo.replay)
        path = algo.save_to_path(str(tmp_path / "ckpt"))
    finally:
        algo.stop()
    restored = Algorithm.from_checkpoint(path)
    try:
        assert len(restored.replay) == replay == 8
        torch.testing.assert_close(_agent_out(_module(restored), probe), before, rtol=0, atol=0)
        torch.testing.assert_close(_module(restored).targets["mixer"].hyper_b1.weight,
                                   _module(algo).targets["mixer"].hyper_b1.weight)
        restored.train()
        assert len(restored.replay) == 12
        assert not torch.equal(_agent_out(_module(restored), probe), before)  # training went on
    finally:
        restored.stop()


@pytest.mark.parametrize("last_action_input", [False, True])
def test_qmix_mlp_agent_trains(last_action_input: bool) -> None:
    """The MLP agent; with the last action as input it is stateful (the state carries it)."""
    algo = _tiny("qmix", rnn=False, last_action_input=last_action_input,
                 **SMALL_REPLAY).build_algo()
    try:
        assert _module(algo).is_stateful() == last_action_input
        _train_two(algo, "qmix_td_loss")
    finally:
        algo.stop()


# ----------------------------------------------------------------------------- COMA
def test_coma_counterfactual_advantage_by_hand() -> None:
    q = torch.tensor([[1.0, 2.0, 3.0], [4.0, 0.0, -2.0]])
    pi = torch.tensor([[0.2, 0.3, 0.5], [0.5, 0.25, 0.25]])
    actions = torch.tensor([2, 1])
    # 3 - (0.2 + 0.6 + 1.5) = 0.7 ; 0 - (2 + 0 - 0.5) = -1.5
    torch.testing.assert_close(counterfactual_advantage(q, pi, actions),
                               torch.tensor([0.7, -1.5]))


def test_coma_td_lambda_targets_by_hand() -> None:
    reward = torch.tensor([[0.0, 0.0, 5.0, 0.0]])
    mask = torch.tensor([[True, True, True, False]])
    next_v = torch.tensor([[1.0, 2.0, 9.0, 9.0]])  # V of steps 1, 2, (3: padding), ...
    gamma, lam = 0.5, 0.5
    g2 = 5.0
    g1 = 0.0 + gamma * ((1 - lam) * 2.0 + lam * g2)
    g0 = 0.0 + gamma * ((1 - lam) * 1.0 + lam * g1)
    out = td_lambda_targets(reward, next_v, mask, gamma, lam)
    torch.testing.assert_close(out, torch.tensor([[g0, g1, g2, 0.0]]))


def test_coma_critic_sees_others_actions_not_its_own() -> None:
    algo = _tiny("coma").build_algo()
    try:
        module = _module(algo)
        obs = torch.zeros(1, 1, 3, module.obs_dim)
        x = module.critic_inputs(obs, torch.tensor([[[0, 1, 2]]]))
        actions = x[..., 3 * module.obs_dim: 3 * module.obs_dim + 15].view(3, 3, 5)
        for i in range(3):
            assert actions[i, i].abs().sum() == 0  # own action zeroed
            for j in set(range(3)) - {i}:
                assert actions[i, j].argmax() == j and actions[i, j].sum() == 1
        _train_two(algo, "coma_critic_loss", "coma_actor_loss")
    finally:
        algo.stop()


# ----------------------------------------------------------------------------- SQDDPG
def _toy_value(coalition: frozenset) -> float:
    """A 2-agent characteristic game: v({}) = 0, v({0}) = 1, v({1}) = 2, v({0, 1}) = 5."""
    return {frozenset(): 0.0, frozenset({0}): 1.0, frozenset({1}): 2.0,
            frozenset({0, 1}): 5.0}[coalition]


def test_shapley_values_are_exact_on_a_two_agent_game() -> None:
    perms = sample_permutations(2, samples=10)
    assert sorted(map(tuple, perms.tolist())) == [(0, 1), (1, 0)]  # all 2! orderings
    masks = coalition_masks(perms)

    def marginal(m: torch.Tensor) -> torch.Tensor:  # Phi_i = v(C u {i}) - v(C)
        out = torch.zeros(m.shape[0], 2)
        for k, i in itertools.product(range(m.shape[0]), range(2)):
            members = frozenset(int(j) for j in torch.nonzero(m[k, i]).flatten())
            out[k, i] = _toy_value(members) - _toy_value(members - {i})
        return out

    phi = shapley_values(marginal, masks)
    # phi_0 = ((1 - 0) + (5 - 2)) / 2 = 2 ; phi_1 = ((2 - 0) + (5 - 1)) / 2 = 3 ; sum = v(N)
    torch.testing.assert_close(phi, torch.tensor([2.0, 3.0]))


def test_sqddpg_critic_path_recovers_exact_shapley_values() -> None:
    """The module's coalition masking + averaging with a critic that knows the toy game."""
    env = register_two_step()
    algo = team_config("sqddpg", env=env, env_config={}, harness={"evaluation_interval": 0,
                                                                  "num_envs_per_env_runner": 2},
                       train_batch_size=8).build_algo()
    try:
        module = _module(algo)
        d, a = module.obs_dim, module.n_actions

        def critic(x: torch.Tensor) -> torch.Tensor:
            acts = x[..., 2 * d: 2 * d + 2 * a].reshape(*x.shape[:-1], 2, a)
            present = acts.abs().sum(-1) > 0  # which agents' actions the coalition shows
            agent = x[..., -2:].argmax(-1)
            flat_p, flat_i = present.reshape(-1, 2), agent.reshape(-1)
            vals = [_toy_value(frozenset(np.flatnonzero(p.numpy()).tolist()))
                    - _toy_value(frozenset(np.flatnonzero(p.numpy()).tolist()) - {int(i)})
                    for p, i in zip(flat_p, flat_i)]
            return torch.tensor(vals).reshape(*x.shape[:-1], 1)

        obs = torch.zeros(1, 1, 2, d)
        joint = torch.nn.functional.one_hot(torch.tensor([[[1, 0]]]), a).float()
        masks = coalition_masks(sample_permutations(2, samples=2))
        q = module.shapley_q(critic, obs, joint, masks)
        torch.testing.assert_close(q, torch.tensor([[[2.0, 3.0]]]))
        # The same masks per transition ([B, T, K, N, N]) broadcast the same way.
        torch.testing.assert_close(module.shapley_q(critic, obs, joint, masks[None, None]), q)
    finally:
        algo.stop()


def test_sqddpg_defaults_are_the_stas_codes() -> None:
    s = SQDDPGSettings()
    assert (s.actor_lr, s.critic_lr, s.hidden, s.critic_hidden) == (1e-4, 1e-4, 128, 128)
    assert (s.coalition_samples, s.entropy_coeff, s.gumbel_temperature) == (2, 1e-3, 0.1)
    assert (s.replay_episodes, s.batch_episodes) == (600, 10)  # 1.5e4 / 256 transitions
    assert (s.updates_per_iteration, s.actor_update_every) == (200, 10)  # 200 : 20 per 2000
    assert (s.target_tau, s.target_update_updates) == (0.1, 20)  # every 200 env steps
    assert (s.grad_clip, s.grad_clip_by, s.relaxation, s.init_std) == (1.0, "value",
                                                                        "softmax", 0.1)


def test_sqddpg_coalitions_are_drawn_per_transition() -> None:
    gen = torch.Generator().manual_seed(0)
    masks = sample_coalition_masks((4, 6), n_agents=3, samples=2, generator=gen)
    assert masks.shape == (4, 6, 2, 3, 3)
    # Each mask is a permutation's: coalition sizes 1..N, every agent in its own coalition.
    assert sorted(masks[1, 2, 0].sum(-1).tolist()) == [1, 2, 3]
    assert bool(masks.diagonal(dim1=-2, dim2=-1).all())
    # Transitions draw their own orderings (all 6 of 3! appear among 48 draws) ...
    orders = {tuple(m.sum(-1).tolist()) for m in masks.reshape(-1, 3, 3)}
    assert len(orders) == 6
    again = sample_coalition_masks((4, 6), 3, 2, generator=torch.Generator().manual_seed(0))
    assert torch.equal(masks, again)  # ... reproducibly for a generator
    assert sample_coalition_masks((4, 6), 2, 2).shape == (2, 2, 2)  # all 2! orderings, shared


def _sqddpg(**settings):
    return team_config("sqddpg", 3, "nonlinear", seed=0, train_batch_size=100,
                       harness={"num_envs_per_env_runner": 4, "evaluation_interval": 0},
                       settings={"batch_episodes": 4, "learning_starts_episodes": 1,
                                 **settings}).build_algo()


def test_sqddpg_update_schedule_critic_actor_and_targets() -> None:
    """20 critic updates in an iteration: 2 actor updates (1 per 10) and one soft target
    update (tau 0.5) after the 20th."""
    algo = _sqddpg(updates_per_iteration=20, actor_update_every=10, target_update_updates=20,
                   target_tau=0.5)
    try:
        learner, module = algo.learner_group._learner, _module(algo)
        before = [p.clone() for p in module.targets["critic"].parameters()]
        algo.train()
        assert learner._updates == 20

        def adam_steps(name: str) -> set[int]:
            opt = learner.get_optimizer("shared", name)
            return {int(opt.state[p]["step"]) for g in opt.param_groups for p in g["params"]}

        assert adam_steps("critic") == {20} and adam_steps("actor") == {2}
        for p_t, p_0, p in zip(module.targets["critic"].parameters(), before,
                               module.critic.parameters()):
            torch.testing.assert_close(p_t, 0.5 * p_0 + 0.5 * p)
        assert learner.get_state()["updates"] == 20
    finally:
        algo.stop()


def test_sqddpg_actor_loss_has_the_summed_entropy_bonus_and_clamps_gradients() -> None:
    algo = _sqddpg()
    try:
        learner, module = algo.learner_group._learner, _module(algo)
        with torch.no_grad():  # a critic that scores 0: the loss is the entropy bonus alone
            module.critic[-1].weight.zero_()
            module.critic[-1].bias.zero_()
        obs = torch.randn(2, 5, 3, module.obs_dim)
        mask = torch.tensor([[True] * 4, [True, True, False, False]])
        loss, mean_entropy = learner.actor_loss(module, obs, mask)
        logits = module.unroll(module.actor, obs[:, :-1])
        entropy = torch.distributions.Categorical(logits=logits).entropy().mean(-1)  # [B, T]
        torch.testing.assert_close(loss, -1e-3 * entropy[mask].sum())  # summed over 6 steps
        torch.testing.assert_close(mean_entropy, entropy[mask].mean())
        grads = {"a": torch.tensor([3.0, -0.5, -2.0]), "b": None}
        out = learner.postprocess_gradients_for_module(module_id="shared",
                                                       module_gradients_dict=grads)
        assert list(out) == ["a"] and out["a"].tolist() == [1.0, -0.5, -1.0]  # clamp [-1, 1]
    finally:
        algo.stop()


def test_sqddpg_trains_on_predator_prey() -> None:
    algo = _tiny("sqddpg", **SMALL_REPLAY, actor_update_every=2).build_algo()
    try:
        result = _train_two(algo, "sqddpg_critic_loss", "sqddpg_actor_loss", "sqddpg_entropy")
        assert result["learners"]["shared"]["sqddpg_entropy"] > 0
    finally:
        algo.stop()


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("call, match", [
    (lambda: team_config("vdn"), "team baseline must be one of"),
    (lambda: team_config("qmix", settings={"learning_rate": 1e-3}), "learning_rate"),
    (lambda: team_config("coma", settings={"replay_episodes": 100}), "on-policy"),
    (lambda: team_config("qmix", harness={"envs": 3}), "envs"),
    (lambda: build_config(3, "linear", "qmix", sign=-1), "sign"),
    (lambda: build_config(3, "linear", "coma", baselines={"qmx": {}}), "qmx"),
    (lambda: team_config("qmix", settings={"hypernet_layers": 3}), "hypernet_layers"),
    (lambda: team_config("coma", settings={"target_update_updates": -1}),
     "target_update_updates"),
    (lambda: team_config("coma", settings={"grad_clip": 0.0}), "grad_clip"),
    (lambda: QMixer(3, 9, 8, 16, hyper_layers=0), "hyper_layers"),
])
def test_bad_baseline_config_names_the_problem(call, match) -> None:
    with pytest.raises(ValueError, match=match):
        call()
