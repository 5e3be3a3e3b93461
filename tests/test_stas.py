"""STAS baseline: recovery on a linear decomposition, determinism, state, RLlib training."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from cast_rllib.decomposition import RewardDecomposer, STASConfig, STASModel
from cast_rllib.decomposition.metrics import return_r2, spearman
from cast_rllib.decomposition.dropout import bit_dropout, bit_mask
from cast_rllib.decomposition.stas import (NETWORKS, all_subset_masks, bernoulli_masks,
                                           coalition_masks)
from cast_rllib.decomposition.synthetic import synthetic_batch
from rllib_helpers import tiny_config

SIZES = dict(horizon=10, n_agents=3, obs_dim=8)


def _config(**kw) -> STASConfig:
    return STASConfig(**{"obs_dim": 8, "n_actions": 5, "n_agents": 3, "embed_dim": 64,
                         "n_layers": 2, "lr": 1e-3, **kw})


def test_linear_decomposition_recovery() -> None:
    """Identity mixture; seed 0 reaches Spearman ~0.91 and R^2 ~0.88 after 1200 updates with
    the STAS code's network, dropout 0.5 and Bernoulli coalitions (the earlier network: ~0.91
    and ~0.85)."""
    train, _ = synthetic_batch(3000, mixture="identity", seed=0, **SIZES)
    test, truth = synthetic_batch(500, mixture="identity", seed=1, **SIZES)
    model = STASModel(_config())
    assert isinstance(model, RewardDecomposer)
    for _ in range(6):
        model.fit(train, trans_steps=200, batch_size=128)
    r_hat = model.redistribute(test)
    assert spearman(r_hat, truth.individual, test.mask) >= 0.6
    assert return_r2(r_hat, test.episode_return) >= 0.75


def test_coalition_masks_follow_the_permutation() -> None:
    masks = coalition_masks(torch.tensor([[2, 0, 1]]))[0]  # order: agent 2, then 0, then 1
    assert masks.tolist() == [[True, False, True], [True, True, True], [False, False, True]]


def test_bernoulli_masks_hold_each_other_agent_with_probability_half() -> None:
    masks = bernoulli_masks(4, 2000, torch.Generator().manual_seed(0))
    assert masks.shape == (2000, 4, 4) and masks.dtype == torch.bool
    assert bool(masks.diagonal(dim1=-2, dim2=-1).all())  # every agent is in its own coalition
    off = masks[:, ~torch.eye(4, dtype=torch.bool)].float()  # [K, 12] off-diagonal entries
    assert abs(float(off.mean()) - 0.5) < 0.02
    assert float(off.mean(dim=0).sub(0.5).abs().max()) < 0.05  # each entry, independently
    assert abs(float(torch.corrcoef(off.T)[0, 1:].abs().max())) < 0.08
    assert torch.equal(masks, bernoulli_masks(4, 2000, torch.Generator().manual_seed(0)))


def test_all_subset_masks_give_each_agent_every_coalition_once() -> None:
    masks = all_subset_masks(3)
    assert masks.shape == (4, 3, 3)
    for n in range(3):
        rows = {tuple(int(m) for m in torch.nonzero(masks[k, n]).flatten()) for k in range(4)}
        others = [m for m in range(3) if m != n]
        assert rows == {tuple(sorted({n, *c})) for r in range(3)
                        for c in itertools.combinations(others, r)}
    model = STASModel(_config())  # the default (Bernoulli) model infers on these, exactly
    assert torch.equal(model._eval_masks, masks)
    assert STASModel(_config(n_agents=7))._eval_masks.shape == (32, 7, 7)  # sampled, seeded


def test_dropout_is_on_in_training_and_off_at_inference() -> None:
    batch, _ = synthetic_batch(40, seed=3, **SIZES)
    model = STASModel(_config())
    assert model.config.dropout == 0.5 and model.config.coalitions == "bernoulli"
    model.fit(batch, trans_steps=2, batch_size=16)
    inp = model._inputs(batch, np.arange(8))
    masks, orders = model._eval_masks, model._eval_orders
    model.net.train()
    with torch.no_grad():
        a, b = (model.net(inp.x, inp.a, inp.m, masks, orders) for _ in range(2))
    assert not torch.equal(a, b)  # dropout samples in training
    out = model.redistribute(batch)  # sets eval mode itself
    assert not model.net.training
    np.testing.assert_array_equal(out, model.redistribute(batch))
    with torch.no_grad():
        c, d = (model.net(inp.x, inp.a, inp.m, masks, orders) for _ in range(2))
    assert torch.equal(c, d)


@pytest.mark.parametrize("key, value", [("coalitions", "shapley"), ("dropout", 1.0),
                                        ("dropout", -0.1), ("dropout_masks", "numpy")])
def test_bad_coalition_or_dropout_settings_raise(key, value) -> None:
    with pytest.raises(ValueError, match=f"STASConfig.{key}"):
        _config(**{key: value})


def test_deterministic_inference_state_round_trip_and_masking() -> None:
    batch, _ = synthetic_batch(120, variable_length=True, seed=3, **SIZES)
    a, b = STASModel(_config(seed=2)), STASModel(_config(seed=2))
    for m in (a, b):
        m.fit(batch, trans_steps=4, batch_size=128)
    out = a.redistribute(batch)
    np.testing.assert_array_equal(out, a.redistribute(batch))  # no sampling at inference
    np.testing.assert_array_equal(out, b.redistribute(batch))  # same seed, same model
    assert np.all(out[~batch.mask] == 0)
    clone = STASModel(_config(seed=9))
    clone.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(clone.redistribute(batch), out)
    a.fit(batch, trans_steps=2, batch_size=128)
    clone.fit(batch, trans_steps=2, batch_size=128)
    np.testing.assert_array_equal(clone.redistribute(batch), a.redistribute(batch))
    with pytest.raises(ValueError, match="embed_dim"):
        STASModel(_config(embed_dim=32)).load_state_dict(a.state_dict())
    big = STASModel(_config(n_agents=7))
    assert big._eval_masks.shape == (32, 7, 7)  # fixed, seeded permutations beyond N=5


def test_stas_trains_three_iterations_through_rllib() -> None:
    algo = tiny_config("stas", redistribution={"warmup_episodes": 8, "fit_every": 1,
                                                "trans_steps": 3, "fit_batch_size": 16,
                                                "decomposer": {"embed_dim": 32, "n_layers": 1,
                                                               "n_heads": 2}}).build_algo()
    try:
        for _ in range(3):  # a synchronous first fit, then a background one swapped in at 3
            result = algo.train()
        conn = algo.learner_group._learner.reward_redistribution
        assert conn.n_fits == 2 and conn.decomposer.method == "stas"
        assert math.isfinite(result["decomposition/loss_trans"])
        assert math.isfinite(result["decomposition/spearman_individual"])
    finally:
        algo.stop()


def test_the_budget_is_fits_and_older_states_load() -> None:
    """STAS's updates are ``trans_steps``; an inverse-model budget raises. A state saved with
    the fields an earlier STASConfig had (budget, sign, selection: never read) loads; a
    removed key in a new config names where the setting went."""
    batch, _ = synthetic_batch(40, seed=3, **SIZES)
    model = STASModel(_config(form="skip"))  # the network of states saved before ``form``
    with pytest.raises(ValueError, match="stas has no Phi_inv"):
        model.fit(batch, trans_steps=2, inv_steps=3)
    model.fit(batch, trans_steps=2, batch_size=16)
    assert model.updates == 2
    state = model.state_dict()
    state["config"].update(sign=-1, batch_size=256, steps=50, val_fraction=0.0,
                           val_max_episodes=None, use_next_obs=False, align_agents=True,
                           obs_norm_eps=1e-4, obs_vector_eps=1e-3)
    for key in ("coalitions", "dropout", "form", "dropout_masks"):  # added since
        del state["config"][key]
    with pytest.raises(ValueError, match="saved form='skip' differs from this model's 'code'"):
        STASModel(_config(seed=5)).load_state_dict(state)
    clone = STASModel(_config(seed=5, form="skip"))
    clone.load_state_dict(state)
    np.testing.assert_array_equal(clone.redistribute(batch), model.redistribute(batch))
    assert clone.config.dropout_masks == clone.net.dropout_masks == "torch"  # its masks' stream
    state["config"]["use_next_obs"] = True
    with pytest.raises(ValueError, match="saved with STASConfig.use_next_obs=True"):
        clone.load_state_dict(state)
    with pytest.raises(ValueError, match="no 'steps' any more.*trans_steps"):
        STASConfig.from_dict({"obs_dim": 8, "n_actions": 5, "n_agents": 3, "steps": 5})


def test_the_code_form_averages_inference_over_every_agent_order() -> None:
    """The STAS code's network adds an agent embedding of a random agent order at every
    forward pass: training draws one order per update, inference averages over all N! (here
    6) orders, so it is deterministic and the same for any caller's RNG state."""
    batch, _ = synthetic_batch(40, seed=3, **SIZES)
    model = STASModel(_config())
    assert model.config.form == "code"
    assert sorted(map(tuple, model._eval_orders.tolist())) == sorted(
        itertools.permutations(range(3)))
    assert STASModel(_config(n_agents=5))._eval_orders.shape == (8, 5)  # drawn beyond N!=8
    assert STASModel(_config(form="skip"))._eval_orders.shape == (1, 3)  # reads none
    drawn = {tuple(model._training_orders()[0].tolist()) for _ in range(40)}
    assert len(drawn) > 3  # a fresh order per update
    model.fit(batch, trans_steps=3, batch_size=16)
    out = model.redistribute(batch)
    torch.manual_seed(123)
    np.testing.assert_array_equal(out, model.redistribute(batch))
    inp = model._inputs(batch, np.arange(8))
    with torch.no_grad():  # the average over the orders, not one order's output
        one = model.net(inp.x, inp.a, inp.m, model._eval_masks, model._eval_orders[:1])
        every = model.net(inp.x, inp.a, inp.m, model._eval_masks, model._eval_orders)
        mean = torch.stack([model.net(inp.x, inp.a, inp.m, model._eval_masks, o[None])
                            for o in model._eval_orders]).mean(dim=0)
    assert not torch.allclose(one, every)
    torch.testing.assert_close(every, mean)
    with pytest.raises(ValueError, match="STASConfig.form"):
        _config(form="stas")


def test_bit_masks_are_fair_independent_coins_and_seeded() -> None:
    """At rate 0.5 a mask entry is one bit of a random 64-bit word, scaled by 2: every bit
    position is used, each is 1 half of the time, neighbours are uncorrelated, and the draw
    follows torch's seeded global RNG. Other rates are torch's dropout."""
    torch.manual_seed(0)
    shape = torch.Size([1000, 64 * 20 + 7])  # not a multiple of 64: the tail is cut
    mask = bit_mask(shape, torch.device("cpu"))
    assert mask.shape == shape and set(mask.unique().tolist()) == {0.0, 2.0}
    kept = (mask > 0).float()
    assert abs(float(kept.mean()) - 0.5) < 0.005
    per_bit = kept.view(-1)[: kept.numel() // 64 * 64].view(-1, 64).mean(dim=0)
    assert float(per_bit.sub(0.5).abs().max()) < 0.03  # every bit of a word, fairly
    flat = kept.view(-1) - 0.5
    for lag in (1, 8, 64):
        assert abs(float((flat[:-lag] * flat[lag:]).mean()) * 4) < 0.01
    torch.manual_seed(0)
    assert torch.equal(mask, bit_mask(shape, torch.device("cpu")))
    x = torch.randn(50, 40, requires_grad=True)
    torch.manual_seed(1)
    out = bit_dropout(x, 0.5, training=True)
    out.sum().backward()
    assert torch.equal(x.grad, (out != 0).float() * 2) and torch.equal(out[out != 0],
                                                                       (2 * x)[out != 0])
    assert bit_dropout(x, 0.5, training=False) is x
    torch.manual_seed(2)
    other = bit_dropout(x, 0.3, training=True)
    torch.manual_seed(2)
    assert torch.equal(other, torch.nn.functional.dropout(x, 0.3, training=True))


@pytest.mark.parametrize("form", ["code", "skip"])
def test_the_bit_mask_forward_computes_torchs_forward(form) -> None:
    """``dropout_masks="bits"`` runs the temporal layers through this package's forward: with
    the same parameters it gives torch's output and gradients (dropout off, variable
    lengths); with dropout on it drops entries as torch's does, at rate 0.5."""
    batch, _ = synthetic_batch(24, variable_length=True, seed=3, **SIZES)
    nets = {masks: NETWORKS[form](_config(form=form, dropout_masks=masks, dropout=0.0), 8)
            for masks in ("torch", "bits")}
    nets["bits"].load_state_dict(nets["torch"].state_dict())
    model = STASModel(_config(form=form))
    model._update_statistics(batch)
    inp = model._inputs(batch, np.arange(24))
    orders = model._eval_orders
    outs, grads = {}, {}
    for masks, net in nets.items():
        net.train()
        out = net(inp.x, inp.a, inp.m, all_subset_masks(3), orders) * inp.m[..., None]
        grads[masks] = torch.autograd.grad(out.square().sum(), list(net.parameters()))
        outs[masks] = out.detach()
    torch.testing.assert_close(outs["bits"], outs["torch"], rtol=1e-5, atol=1e-5)
    for a, b in zip(grads["bits"], grads["torch"]):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    dropped = NETWORKS[form](_config(form=form), 8).train()  # rate 0.5, bit masks
    torch.manual_seed(0)
    with torch.no_grad():
        a, b = (dropped(inp.x, inp.a, inp.m, all_subset_masks(3), orders) for _ in range(2))
    assert not torch.equal(a, b) and bool(torch.isfinite(a).all())
