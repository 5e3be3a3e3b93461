"""The QMIX and COMA defaults aligned to the STAS code base's (STAS/configs/{QMIX,COMA}_MPE.py)
and the mechanisms behind them: one-layer hypernetworks, the last-action agent input, TD(0)
critic targets, the per-update episode split, target copies counted in updates, and the
per-optimiser gradient-norm clip."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn

from cast_rllib.algorithms.team import TeamBatch, team_config
from cast_rllib.algorithms.team.base import TeamAlgorithm
from cast_rllib.algorithms.team.coma import COMASettings, td_lambda_targets
from cast_rllib.algorithms.team.qmix import QMIXModule, QMIXSettings
from cast_rllib.algorithms.team.recurrent import previous_actions

N, D, A = 3, 7, 5


def _qmix_module(**settings) -> QMIXModule:
    torch.manual_seed(0)
    config = dataclasses.asdict(QMIXSettings(n_agents=N, **settings))
    return QMIXModule(observation_space=spaces.Box(-1.0, 1.0, (D,), np.float32),
                      action_space=spaces.Discrete(A), model_config=config)


def test_defaults_are_the_stas_codes() -> None:
    q, c = QMIXSettings(), COMASettings()
    assert (q.hypernet_layers, q.rnn, q.hidden, q.last_action_input, q.orthogonal_init) == \
        (1, True, 64, True, True)
    assert (q.updates_per_iteration, q.target_update_updates, q.grad_clip) == (80, 200, 10.0)
    assert (c.td_lambda, c.critic_hidden, c.grad_clip) == (0.0, 64, 5.0)
    assert (c.updates_per_iteration, c.target_update_updates, c.rnn) == (5, 200, False)


# ----------------------------------------------------------------------------- QMIX
def test_one_layer_hypernetworks_are_single_linear_maps_of_the_state() -> None:
    s = N * D
    mixer = _qmix_module().mixer
    linears = [m for m in mixer.hyper_w1 if isinstance(m, nn.Linear)]
    assert [tuple(m.weight.shape) for m in linears] == [(N * 32, s)]
    assert [tuple(m.weight.shape) for m in mixer.hyper_w2 if isinstance(m, nn.Linear)] == \
        [(32, s)]
    two = _qmix_module(hypernet_layers=2).mixer
    assert [tuple(m.weight.shape) for m in two.hyper_w1 if isinstance(m, nn.Linear)] == \
        [(64, s), (N * 32, 64)]
    # One affine map of the state (before the absolute value that makes W1 non-negative).
    state = torch.randn(4, s)
    w, b = linears[0].weight, linears[0].bias
    torch.testing.assert_close(mixer.hyper_w1(state), state @ w.T + b)


def test_last_action_input_shapes_and_the_initial_state() -> None:
    module = _qmix_module()
    assert module.agent.fc_in.in_features == D + A  # obs (with the agent id) + one-hot a_{t-1}
    state = module.get_initial_state()
    assert set(state) == {"h", "a"} and state["h"].shape == (64,) and state["a"].shape == (A,)
    plain = _qmix_module(rnn=False, last_action_input=False)
    assert plain.agent[0].in_features == D and plain.get_initial_state() == {}


def test_previous_actions_are_shifted_one_hot_actions() -> None:
    actions = torch.tensor([[[1, 4, 0], [2, 2, 3]]])  # [B=1, T=2, N=3]
    prev = previous_actions(actions, steps=3, n_actions=A)  # obs steps 0, 1, 2 (= T)
    assert prev.shape == (1, 3, N, A)
    assert prev[0, 0].abs().sum() == 0  # nothing before the first step
    assert prev[0, 1].argmax(-1).tolist() == [1, 4, 0]
    assert prev[0, 2].argmax(-1).tolist() == [2, 2, 3]
    assert previous_actions(actions, steps=2, n_actions=A).shape == (1, 2, N, A)


@pytest.mark.parametrize("rnn", [True, False])
def test_training_unroll_sees_the_inputs_acting_saw(rnn: bool) -> None:
    """The learner's unroll over an episode equals step-by-step acting that carries the state
    (GRU hidden state and the action taken) as the EnvRunner does."""
    module = _qmix_module(rnn=rnn)
    t_len = 4
    obs = torch.randn(1, t_len + 1, N, D)
    actions = torch.randint(0, A, (1, t_len, N))
    unrolled = module.unroll(module.agent, obs, actions)  # [1, T+1, N, A]
    state = {k: v.expand(N, -1) for k, v in module.get_initial_state().items()}
    for t in range(t_len + 1):
        q, state = module.agent_step(module.agent, obs[0, t], state)
        torch.testing.assert_close(q, unrolled[0, t])
        if t < t_len:
            state = module.with_last_action(state, actions[0, t])
    with pytest.raises(ValueError, match="actions"):
        module.unroll(module.agent, obs)


def test_orthogonal_init_of_the_agent_network() -> None:
    fc = _qmix_module().agent.fc_in  # [64, D + A]: orthonormal columns
    torch.testing.assert_close(fc.weight.T @ fc.weight, torch.eye(D + A), atol=1e-5, rtol=0)
    assert fc.bias.abs().sum() == 0


# ----------------------------------------------------------------------------- COMA
def test_td0_target_is_reward_plus_discounted_next_value() -> None:
    reward = torch.tensor([[1.0, 2.0, 5.0, 0.0]])
    mask = torch.tensor([[True, True, True, False]])
    next_q = torch.tensor([[[3.0, 1.0], [4.0, 2.0], [9.0, 9.0], [9.0, 9.0]]])  # [B, T, N]
    out = td_lambda_targets(reward, next_q, mask, gamma=0.9, lam=COMASettings().td_lambda)
    expected = torch.tensor([[[1 + 0.9 * 3, 1 + 0.9 * 1], [2 + 0.9 * 4, 2 + 0.9 * 2],
                              [5.0, 5.0], [0.0, 0.0]]])  # no bootstrap after the last step
    torch.testing.assert_close(out, expected)


def _fresh(episodes: int) -> TeamBatch:
    return TeamBatch(obs=np.arange(episodes, dtype=np.float32).reshape(-1, 1, 1, 1)
                     .repeat(3, axis=1), actions=np.zeros((episodes, 2, 1), np.int64),
                     reward=np.zeros((episodes, 2), np.float32),
                     mask=np.ones((episodes, 2), bool), terminated=np.ones(episodes, bool))


def test_coma_splits_an_iterations_80_episodes_into_5_updates_of_16() -> None:
    owner = SimpleNamespace(config=SimpleNamespace(team_settings=COMASettings()), replay=None)
    chunks = list(TeamAlgorithm.training_batches(owner, _fresh(80)))
    assert [len(c) for c in chunks] == [16] * 5
    seen = np.concatenate([c.obs[:, 0, 0, 0] for c in chunks])
    assert sorted(seen.tolist()) == list(range(80))  # each fresh episode used once


# ----------------------------------------------------------------------------- learner
def _tiny_coma(**settings):
    return team_config("coma", 3, "nonlinear", seed=0, train_batch_size=100,
                       harness={"num_envs_per_env_runner": 4, "evaluation_interval": 0},
                       settings=settings).build_algo()


@pytest.mark.parametrize("every, copied", [(3, True), (4, False)])
def test_target_copies_count_gradient_updates(every: int, copied: bool) -> None:
    algo = _tiny_coma(updates_per_iteration=3, target_update_updates=every)
    try:
        algo.train()
        learner = algo.learner_group._learner
        module = learner.module["shared"]
        assert learner._updates == 3 and learner.get_state()["updates"] == 3
        same = all(torch.equal(p, q) for p, q in zip(module.critic.parameters(),
                                                       module.targets["critic"].parameters()))
        assert same == copied
    finally:
        algo.stop()


def test_gradient_norm_is_clipped_per_optimiser() -> None:
    algo = _tiny_coma()
    try:
        learner = algo.learner_group._learner
        module = learner.module["shared"]
        grads = {learner.get_param_ref(p): torch.full_like(p, 100.0)
                 for p in module.parameters() if p.requires_grad}
        out = learner.postprocess_gradients_for_module(module_id="shared",
                                                       module_gradients_dict=grads)
        for name in ("actor", "critic"):
            own = {learner.get_param_ref(p) for p in getattr(module, name).parameters()}
            norm = torch.linalg.vector_norm(torch.stack(
                [torch.linalg.vector_norm(g) for ref, g in out.items() if ref in own]))
            assert norm == pytest.approx(5.0, rel=1e-4), name  # STAS code: 5 each
    finally:
        algo.stop()
