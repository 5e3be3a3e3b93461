"""CAST recovers individual rewards and the causal structure on synthetic data with known answers.

Each fit is ~1000 + 1000 updates at batch 128 on 3000 episodes (about 40 s on 2 CPUs); the
thresholds leave a margin under what seed 0 reaches (identity 0.988, nonlinear 0.975, AUROC 1.0).
"""

from __future__ import annotations

import numpy as np
import pytest

from cast_rllib.decomposition import CASTConfig, CASTLinear, CASTModel, CATeam
from cast_rllib.decomposition.metrics import causal_mask_auroc, return_r2, spearman
from cast_rllib.decomposition.synthetic import synthetic_batch
from cast_rllib.envs.mixtures import nonlinear_mixture

SIZES = dict(horizon=10, n_agents=3, obs_dim=8, n_relevant=2)


def _fit(mixture, model_cls=CASTModel, inv_steps: int = 1000):
    train, _ = synthetic_batch(3000, mixture=mixture, seed=0, **SIZES)
    test, truth = synthetic_batch(500, mixture=mixture, seed=1, **SIZES)
    model = model_cls(CASTConfig(obs_dim=8, n_actions=5, n_agents=3, seed=0))
    for _ in range(10):
        model.fit(train, trans_steps=100, inv_steps=inv_steps // 10, batch_size=128)
    return model, test, truth


@pytest.fixture(scope="module")
def identity_fit():
    return _fit("identity")


@pytest.fixture(scope="module")
def nonlinear_fit():
    return _fit(nonlinear_mixture)


def test_identity_mixture_recovers_individual_rewards(identity_fit) -> None:
    model, test, truth = identity_fit
    assert spearman(model.individual_rewards(test), truth.individual) >= 0.95
    # the prior's mean (reward_network="phi_f", no r_tilde input) too; seed 0: 0.987
    assert spearman(model.individual_rewards(test, "phi_f"), truth.individual) >= 0.95
    # Phi_trans alone (CAST-L's reward) also sums to Q in this linear case.
    assert return_r2(model.transformed_rewards(test), test.episode_return) >= 0.9


def test_nonlinear_mixture_recovers_individual_rewards(nonlinear_fit) -> None:
    model, test, truth = nonlinear_fit
    rho = spearman(model.individual_rewards(test), truth.individual)
    assert rho >= 0.9
    # ... and beats the linear-assignment reading of Phi_trans (CAST-L) on this mixture
    # (seed 0: 0.975 vs 0.969; the benchmark compares them on env data).
    assert rho > spearman(model.transformed_rewards(test), truth.individual)
    assert spearman(model.individual_rewards(test, "phi_f"), truth.individual) >= 0.9  # 0.975


@pytest.mark.parametrize("fit", ["identity_fit", "nonlinear_fit"])
def test_causal_mask_ranks_relevant_dims_first(fit, request) -> None:
    model, _, truth = request.getfixturevalue(fit)
    assert causal_mask_auroc(model.causal_mask(hard=False), truth.causal_mask) >= 0.9
    assert model.causal_mask(hard=True).shape == (3, 8)


def test_ablations_redistribute_phi_trans(identity_fit) -> None:
    model, test, truth = identity_fit
    cast_l = CASTLinear(model.config)
    state = model.state_dict()
    state["method"] = "cast_l"
    cast_l.load_state_dict(state)
    np.testing.assert_array_equal(cast_l.redistribute(test), model.transformed_rewards(test))
    assert spearman(cast_l.redistribute(test), truth.individual) >= 0.9
    ca_t = CATeam(model.config)
    state["method"] = "ca_t"
    ca_t.load_state_dict(state)
    team = ca_t.redistribute(test)
    np.testing.assert_allclose(team[..., 0], model.transformed_rewards(test).sum(-1), rtol=1e-5)
    np.testing.assert_array_equal(team[..., 0], team[..., 2])
