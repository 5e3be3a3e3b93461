"""CAST library API: determinism, state round-trips, masking, input validation, metrics."""

from __future__ import annotations

import ast
import copy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cast_rllib.decomposition
from cast_rllib.decomposition import (CASTConfig, CASTLinear, CASTModel, CATeam,
                                      RewardDecomposer, TrajectoryBatch)
from cast_rllib.decomposition.metrics import (catch_attribution, catch_credit, causal_mask_auroc,
                                              return_r2, spearman)
from cast_rllib.decomposition.synthetic import synthetic_batch
from cast_rllib.envs import PredatorPreyEnv
from cast_rllib.envs.episodes import collect_env_episodes
from cast_rllib.envs.physics import predator_prey_truth_mask


def _small(seed: int = 0, **kw):
    return synthetic_batch(200, horizon=6, n_agents=3, obs_dim=5, seed=seed, **kw)


def _model(**kw) -> CASTModel:
    return CASTModel(CASTConfig(obs_dim=5, n_actions=5, n_agents=3, **kw))


def _outputs(model, batch):
    return (model.transformed_rewards(batch), model.individual_rewards(batch),
            model.individual_rewards(batch, "phi_f"), model.causal_mask(hard=False))


def test_protocol() -> None:
    for cls in (CASTModel, CASTLinear, CATeam):
        assert isinstance(cls(CASTConfig(obs_dim=5, n_actions=5, n_agents=3)), RewardDecomposer)


def test_same_seed_same_outputs_and_different_seed_differs() -> None:
    batch, _ = _small()
    a, b, c = _model(seed=3), _model(seed=3), _model(seed=4)
    for m in (a, b, c):
        info = m.fit(batch, trans_steps=15, inv_steps=15, batch_size=32)
    assert set(info) >= {"loss_trans", "loss_elbo", "val_loss_trans", "val_loss_elbo"}
    for x, y in zip(_outputs(a, batch), _outputs(b, batch)):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.individual_rewards(batch), c.individual_rewards(batch))


def test_state_round_trip_and_continued_training() -> None:
    batch, _ = _small()
    model = _model(seed=1)
    model.fit(batch, trans_steps=10, inv_steps=10, batch_size=32)
    state = model.state_dict()
    clone = _model(seed=99)
    clone.load_state_dict(state)
    for x, y in zip(_outputs(model, batch), _outputs(clone, batch)):
        np.testing.assert_array_equal(x, y)
    # Continuing after a restore equals continuing the original (optimisers, RNGs, stats).
    model.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
    clone.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
    for x, y in zip(_outputs(model, batch), _outputs(clone, batch)):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="obs_dim"):
        CASTModel(CASTConfig(obs_dim=6, n_actions=5, n_agents=3)).load_state_dict(state)
    with pytest.raises(ValueError, match="method"):
        CASTLinear(model.config).load_state_dict(state)
    old = copy.deepcopy(state)  # a state of the older format: latent_mean / latent_std
    stats = old["phi_inv"].pop("latent_stats")
    old["phi_inv"]["latent_mean"], old["phi_inv"]["latent_std"] = stats["phi_enc"]
    with pytest.raises(ValueError, match="latent_stats.*older version"):
        _model(seed=1).load_state_dict(old)


# What an earlier CASTConfig saved beside today's fields, at the values now fixed
OLD_FIELDS = {"sign": -1, "batch_size": 64, "trans_steps": 50, "inv_steps": 60,
              "use_next_obs": False, "trans_zero_init": True, "rt_normalisation": "rank_gauss",
              "rt_warmup_inv_updates": 500, "orient_latent": True, "orient_reference": "r_tilde",
              "align_agents": True, "val_max_episodes": None,
              "leaky_relu_slope": 0.01, "mask_init_logit": 2.0, "decoder_logvar_init": -2.0,
              "min_logvar": -7.0, "max_logvar": 5.0, "obs_norm_eps": 1e-4,
              "obs_vector_eps": 1e-3, "rt_knots": 201}


@pytest.mark.parametrize("changed", [("orient_reference", "decoder"), ("min_logvar", -5.0),
                                     ("rt_normalisation", "standardise")])
def test_older_states_load_through_the_migration(changed) -> None:
    """A state saved with the fields that CASTConfig no longer has loads where each holds the
    value now fixed (the budget and the sign never took effect: any value); another value
    raises, naming the setting; a new config with a removed key names where it went."""
    batch, _ = _small()
    model = _model(seed=1)
    model.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
    state = model.state_dict()
    state["config"].update(OLD_FIELDS)
    clone = _model(seed=7)
    clone.load_state_dict(state)
    for x, y in zip(_outputs(model, batch), _outputs(clone, batch)):
        np.testing.assert_array_equal(x, y)
    name, value = changed
    state["config"][name] = value
    with pytest.raises(ValueError, match=f"saved with CASTConfig.{name}={value!r}"):
        clone.load_state_dict(state)
    with pytest.raises(ValueError, match="no 'batch_size' any more.*fit_batch_size"):
        CASTConfig.from_dict({"obs_dim": 5, "n_actions": 5, "n_agents": 3, "batch_size": 32})


def _assert_same_state(x, y) -> None:
    import torch

    if isinstance(x, dict):
        assert x.keys() == y.keys()
        for key in x:
            _assert_same_state(x[key], y[key])
    elif isinstance(x, (list, tuple)):
        assert len(x) == len(y)
        for u, v in zip(x, y):
            _assert_same_state(u, v)
    elif isinstance(x, torch.Tensor):
        assert torch.equal(x, y)
    elif isinstance(x, np.ndarray):
        np.testing.assert_array_equal(x, y)
    else:
        assert x == y


@pytest.mark.parametrize("broken", ["missing", "shape"])
def test_a_state_that_does_not_fit_leaves_the_model_as_it_was(broken: str) -> None:
    batch, _ = _small()
    source, target = _model(seed=1), _model(seed=2)
    source.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
    target.fit(_small(seed=3)[0], trans_steps=3, inv_steps=3, batch_size=32)
    before = target.state_dict()
    state = source.state_dict()
    if broken == "missing":
        del state["phi_inv"]  # read after the statistics and Phi_trans would be loaded
    else:
        weight = next(k for k in state["phi_inv"]["nets"] if k.endswith("weight"))
        state["phi_inv"]["nets"][weight] = state["phi_inv"]["nets"][weight][:, :1]
    with pytest.raises(ValueError, match="load_state_dict"):
        target.load_state_dict(state)
    _assert_same_state(target.state_dict(), before)


def test_fit_refuses_an_untrained_phi_trans_before_touching_the_model() -> None:
    batch, _ = _small()
    model = _model()
    before = model.state_dict()
    with pytest.raises(ValueError, match="never been trained"):
        model.fit(batch, trans_steps=0, inv_steps=5, batch_size=32)
    _assert_same_state(model.state_dict(), before)


def test_masked_steps_are_zero_in_every_output() -> None:
    batch, _ = _small(variable_length=True)
    assert not batch.mask.all()
    for cls in (CASTModel, CASTLinear, CATeam):
        model = cls(CASTConfig(obs_dim=5, n_actions=5, n_agents=3))
        model.fit(batch, trans_steps=5, inv_steps=5 * model.trains_inv, batch_size=32)
        latent = (model.individual_rewards(batch),) if model.trains_inv else ()
        for out in (model.transformed_rewards(batch), model.redistribute(batch), *latent):
            assert out.shape == (200, 6, 3)
            assert np.all(out[~batch.mask] == 0)
            assert np.isfinite(out).all()


def _arrays(b=4, t=5, n=3, d=5):
    rng = np.random.default_rng(0)
    return dict(obs=rng.normal(size=(b, t, n, d)).astype(np.float32),
                actions=rng.integers(0, 5, (b, t, n)),
                episode_return=rng.normal(size=b).astype(np.float32),
                mask=np.ones((b, t), dtype=bool))


def _with(**changes):
    arrays = _arrays()
    for key, fn in changes.items():
        arrays[key] = fn(arrays[key])
    return arrays


def _nan_at_first(x):
    x = x.copy()
    x.flat[0] = np.nan
    return x


@pytest.mark.parametrize("arrays, match", [
    (_with(actions=lambda a: a[:, :3]), "actions must have shape"),
    (_with(episode_return=lambda q: q[:3]), "episode_return must have shape"),
    (_with(mask=lambda m: m[:, :2]), "mask must have shape"),
    (_with(obs=_nan_at_first), "obs contains NaN or inf"),
    (_with(episode_return=lambda q: np.where(np.arange(4) == 2, np.inf, q)),
     "episode_return contains NaN or inf"),
    (_with(actions=lambda a: a.astype(np.float32)), "actions must be integers"),
    (_with(obs=lambda o: o[:0], actions=lambda a: a[:0], episode_return=lambda q: q[:0],
           mask=lambda m: m[:0]), "non-empty"),
    (_with(mask=lambda m: np.where(np.arange(4)[:, None] == 1, False, m)), "no real step"),
    (_with(mask=lambda m: np.tile([True, False, True, True, True], (4, 1))), "prefix"),
    (_with(obs=lambda o: o[..., 0]), "obs must have 4 dimensions"),
])
def test_bad_batches_raise(arrays, match) -> None:
    with pytest.raises(ValueError, match=match):
        TrajectoryBatch(**arrays)


def test_model_rejects_incompatible_batches() -> None:
    model = _model()
    arrays = _arrays()
    arrays["actions"] = arrays["actions"].copy()
    arrays["actions"][0, 0, 0] = 7
    with pytest.raises(ValueError, match=r"actions: values must lie in 0..4"):
        model.fit(TrajectoryBatch(**arrays))
    with pytest.raises(ValueError, match="obs: last dimension is 6"):
        model.fit(TrajectoryBatch(**_arrays(d=6)))
    with pytest.raises(ValueError, match="obs: 2 agents"):
        model.individual_rewards(TrajectoryBatch(**_arrays(n=2)))
    with pytest.raises(ValueError, match="TrajectoryBatch"):
        model.fit({"obs": 1})
    with pytest.raises(ValueError, match="network must be one of"):
        model.individual_rewards(TrajectoryBatch(**_arrays()), "phi_g")


def test_redistribute_reads_the_priors_standardised_latent_mean() -> None:
    """The redistributed reward is phi_f's prior mean (decision "reward-network"), standardised
    per agent on the fit data; phi_enc's posterior mean differs (the prior reads no r_tilde)."""
    batch, _ = _small()
    model = _model(seed=2)
    model.fit(batch, trans_steps=15, inv_steps=15, batch_size=32)
    r_f = model.redistribute(batch)
    np.testing.assert_array_equal(r_f, model.individual_rewards(batch, "phi_f"))
    assert not np.allclose(r_f, model.individual_rewards(batch), atol=1e-3)
    np.testing.assert_allclose(r_f.reshape(-1, 3).mean(0), 0.0, atol=0.2)  # fit data = batch
    np.testing.assert_allclose(r_f.reshape(-1, 3).std(0), 1.0, atol=0.2)


def test_reward_network_phi_enc_redistributes_the_encoders_latent_mean() -> None:
    """``reward_network="phi_enc"``: the same fit redistributes the encoder's posterior mean."""
    batch, _ = _small()
    model = _model(seed=2, reward_network="phi_enc")
    model.fit(batch, trans_steps=15, inv_steps=15, batch_size=32)
    np.testing.assert_array_equal(model.redistribute(batch), model.individual_rewards(batch))
    assert not np.allclose(model.redistribute(batch),
                           model.individual_rewards(batch, "phi_f"), atol=1e-3)


@pytest.mark.parametrize("kw, match", [({"n_agents": 0}, "n_agents"),
                                       ({"select_every": -1}, "select_every"),
                                       ({"val_fraction": 0.7}, "val_fraction"),
                                       ({"obs_vectors": [(0, 5)]}, "obs_vectors"),
                                       ({"obs_vectors": [(1, 1)]}, "obs_vectors"),
                                       ({"obs_vectors": [(0, 1, 2)]}, "obs_vectors"),
                                       ({"inv_restarts": 0}, "inv_restarts"),
                                       ({"inv_restarts": 2, "val_fraction": 0.0},
                                        "inv_restarts"),
                                       ({"mask_threshold": 2}, "mask_threshold"),
                                       ({"reward_network": "phi_g"}, "reward_network"),
                                       ({"sparsity_lambda": -5}, "sparsity_lambda"),
                                       ({"mask_lr": float("inf")}, "mask_lr"),
                                       ({"lr_trans": float("inf")}, "lr_trans"),
                                       ({"lr_inv": "1e-3"}, "lr_inv"),
                                       ({"trans_hidden": "256"}, "trans_hidden"),
                                       ({"prior_hidden": [64, 0]}, "prior_hidden"),
                                       ({"stats_agent_episodes": 0}, "stats_agent_episodes")])
def test_bad_config_raises(kw, match) -> None:
    with pytest.raises(ValueError, match=match):
        CASTConfig(**{"obs_dim": 5, "n_actions": 5, "n_agents": 3, **kw})
    with pytest.raises(ValueError, match="unknown CASTConfig key"):
        CASTConfig.from_dict({"obs_dim": 5, "n_actions": 5, "n_agents": 3, "lr": 1.0})


def test_config_takes_layer_lists_and_sizes_statistics_per_agent() -> None:
    c = CASTConfig.from_dict({"obs_dim": 5, "n_actions": 5, "n_agents": 3,
                              "trans_hidden": [32, 16]})
    assert c.trans_hidden == (32, 16)
    assert c.stats_episodes == 4096  # 12,288 agent-episodes at N=3
    assert CASTConfig(obs_dim=5, n_actions=5, n_agents=15).stats_episodes == 819


def test_rank_gauss_spreads_a_heavy_tailed_bulk_and_keeps_order() -> None:
    """Like r_tilde on Predator-Prey: a narrow bulk plus rare +20-sigma outliers."""
    import torch

    from cast_rllib.decomposition.rt_normalisation import RankGauss

    rng = np.random.default_rng(0)
    values = rng.normal(0.0, 0.05, size=(20000, 2))
    values[rng.random(values.shape) < 0.004] += 10.0
    rg = RankGauss(2)
    rg.fit(values)
    out = rg(torch.as_tensor(values[None], dtype=torch.float64))[0].numpy()
    bulk = values < 5.0
    assert values[bulk].std() / values.std() < 0.1  # standardising squeezes the bulk ...
    assert out[bulk].std() > 0.9  # ... the rank-Gauss map spreads it over the unit range
    assert abs(out.mean()) < 0.01 and abs(out.std() - 1.0) < 0.02
    for col in range(2):
        order = np.argsort(values[:, col])
        assert np.all(np.diff(out[order, col]) >= 0)  # monotone
    assert spearman(out[None], values[None]) > 0.999


def test_a_large_heldout_side_is_scored_on_its_smallest_hashes(monkeypatch) -> None:
    """Of a held-out side larger than the cap, the same episodes are scored wherever they
    lie in the buffer; the others are neither scored nor trained on."""
    import cast_rllib.decomposition.base as base

    monkeypatch.setattr(base, "MAX_HELDOUT_EPISODES", 5)
    batch, _ = synthetic_batch(400, horizon=4, n_agents=3, obs_dim=5, seed=3)
    model = _model()
    train, val = model._split(batch)
    assert val.size == 5 and np.all(np.diff(val) > 0)
    monkeypatch.setattr(base, "MAX_HELDOUT_EPISODES", 10_000)
    _, whole = model._split(batch)
    assert set(val) < set(whole) and not set(train) & set(whole)  # unscored: not trained
    order = np.random.default_rng(0).permutation(batch.n_episodes)
    monkeypatch.setattr(base, "MAX_HELDOUT_EPISODES", 5)
    _, moved = model._split(batch.select(order))
    assert sorted(order[moved]) == sorted(val)


def test_validation_split_follows_the_episodes_not_their_positions() -> None:
    """A FIFO buffer turns over between fits: an episode keeps its side of the split."""
    batch, _ = synthetic_batch(400, horizon=4, n_agents=3, obs_dim=5, seed=3)
    model = _model()
    train, val = model._split(batch)
    assert sorted(np.concatenate([train, val]).tolist()) == list(range(400))
    assert 20 <= len(val) <= 60  # val_fraction 0.1
    later = np.arange(150, 400)  # the oldest 150 episodes left the buffer
    train2, val2 = model._split(batch.select(later))
    assert set(later[val2]) == set(val) & set(later)
    assert set(later[train2]) == set(train) & set(later)


def test_inv_restarts_keep_the_lowest_heldout_elbo_in_the_first_fit_only() -> None:
    """``inv_restarts``: the first iVAE fit trains the model's own Phi_inv init exactly as
    without restarts, then others, and keeps the lowest held-out negative ELBO (here another
    init; with the own init winning, the model equals one without restarts); the RNGs continue
    as without restarts; later fits train the kept one only; a restored state continues
    identically."""
    batch, _ = _small()
    assert _model().config.inv_restarts == 3  # the default
    single, multi = _model(seed=4, inv_restarts=1), _model(seed=4, inv_restarts=3)
    one, many = (m.fit(batch, trans_steps=10, inv_steps=15, batch_size=32) for m in (single, multi))
    assert "inv_restart" not in one and many["inv_restart"] in (1.0, 2.0)
    assert many["val_loss_elbo"] < one["val_loss_elbo"]
    assert not np.array_equal(multi.individual_rewards(batch), single.individual_rewards(batch))
    for key in ("rng", "torch_gen"):
        assert str(multi.state_dict()[key]) == str(single.state_dict()[key])
    own = _model(seed=5, inv_restarts=3)  # a seed whose own init wins
    assert own.fit(batch, trans_steps=10, inv_steps=15, batch_size=32)["inv_restart"] == 0.0
    alone = _model(seed=5, inv_restarts=1)
    alone.fit(batch, trans_steps=10, inv_steps=15, batch_size=32)
    for m in (own, alone):
        m.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
    for x, y in zip(_outputs(own, batch), _outputs(alone, batch)):
        np.testing.assert_array_equal(x, y)
    clone = _model(seed=0, inv_restarts=3)
    clone.load_state_dict(multi.state_dict())
    for m in (multi, clone):
        later = m.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
        assert "inv_restart" not in later
    for x, y in zip(_outputs(multi, batch), _outputs(clone, batch)):
        np.testing.assert_array_equal(x, y)


def test_inv_restarts_without_a_heldout_split_warn_and_train_one_init() -> None:
    """A first fit too small for a held-out split cannot choose among inits: it says so."""
    tiny = synthetic_batch(10, horizon=6, n_agents=3, obs_dim=5, seed=0)[0]
    model = _model(seed=4, inv_restarts=3)
    with pytest.warns(UserWarning, match="no held-out split .*10 episodes"):
        info = model.fit(tiny, trans_steps=3, inv_steps=3, batch_size=32)
    assert "inv_restart" not in info


def test_heldout_scores_are_the_same_in_chunks() -> None:
    """Held-out L_trans and negative ELBO are scored, and the latent conventions computed, a
    chunk of episodes at a time (a large buffer's held-out split must not be one forward pass):
    same value as one pass, the sparsity term counted once."""
    import torch

    batch, _ = _small()
    model = _model()
    model.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
    val = model._inputs(batch, np.arange(53))
    one_pass = model._val_trans(val, chunk=10**6)
    pred = (model._frozen_rt(val) * val.m[..., None]).sum(dim=(1, 2))
    assert one_pass == pytest.approx(float(((val.q - pred) ** 2).mean()), rel=1e-5)
    assert model._val_trans(val, chunk=7) == pytest.approx(one_pass, rel=1e-5)
    rt = model._frozen_rt(val)
    with torch.no_grad():
        full = float(model.phi_inv.loss(val, rt, torch.Generator().manual_seed(4)))
    chunked = model.phi_inv.heldout_loss(val, rt, torch.Generator().manual_seed(4), chunk=7)
    assert chunked == pytest.approx(full, rel=1e-5)
    assert model._val_elbo_fn(val, chunk=7)(None) == pytest.approx(
        model._val_elbo_fn(val, chunk=10**6)(None), rel=1e-5)
    stats = []  # the latent conventions (calibrate) too
    for chunk in (10**6, 7):
        model.phi_inv.calibrate(val, rt, chunk=chunk)
        stats.append((model.phi_inv.orientation.copy(), copy.deepcopy(model.phi_inv.latent_stats)))
    np.testing.assert_array_equal(stats[0][0], stats[1][0])
    for net in ("phi_enc", "phi_f"):
        for one, chunked in zip(stats[0][1][net], stats[1][1][net]):
            np.testing.assert_allclose(chunked, one, rtol=1e-5)


def test_phi_trans_starts_at_the_baseline_and_trains() -> None:
    """Phi_trans's output layer starts at 0 (decision "zero-init-trans"): the first held-out
    L_trans is that of predicting Q by its running per-agent-step baseline (about 1 in units
    of std(Q)); the network still learns (its output varies after a fit)."""
    batch, _ = _small()
    model = _model()
    model._update_statistics(batch)
    loss = model._val_trans(model._inputs(batch, np.arange(batch.n_episodes)))
    assert loss == pytest.approx(1.0, abs=0.3)
    model.fit(batch, trans_steps=20, inv_steps=5, batch_size=32)
    assert model.transformed_rewards(batch)[batch.mask].std() > 1e-3


def test_observation_statistics_are_exact_and_chunked(monkeypatch) -> None:
    """The running observation statistics equal the real steps' mean / std, and updating
    them never copies the whole buffer (at N=15 a float64 copy of 40k episodes is ~9 GB)."""
    import tracemalloc

    from cast_rllib.decomposition import base

    monkeypatch.setattr(base, "STATS_CHUNK", 64)  # episodes per update (default 1024)

    batch, _ = synthetic_batch(6000, horizon=8, n_agents=3, obs_dim=16, seed=2)
    lengths = np.random.default_rng(0).integers(3, 9, size=batch.n_episodes)
    batch = TrajectoryBatch(obs=batch.obs, actions=batch.actions,
                            episode_return=batch.episode_return,
                            mask=np.arange(8)[None, :] < lengths[:, None])
    model = CASTModel(CASTConfig(obs_dim=16, n_actions=5, n_agents=3))
    tracemalloc.start()
    model._update_statistics(batch)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 0.25 * batch.obs.nbytes  # a whole-buffer copy alone would be 1x (f64: 2x)
    real = batch.obs[batch.mask].reshape(-1, 16).astype(np.float64)
    np.testing.assert_allclose(model.obs_stats.mean, real.mean(axis=0), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(model.obs_stats.std(0.0), real.std(axis=0), rtol=1e-9)


def test_obs_vectors_add_log_lengths_masked_by_both_dimensions() -> None:
    """With obs_vectors, the statistics and every network input are
    [o, log(|(o_i, o_j)| + eps)]; in the iVAE a length is masked by C_i * C_j; the vectors
    are part of a state's structure."""
    import torch

    from cast_rllib.decomposition.base import OBS_NORM_EPS

    batch, _ = _small()
    vectors, eps = [(0, 1), (3, 2)], 1e-3
    model = _model(obs_vectors=vectors)
    assert model.config.obs_vectors == ((0, 1), (3, 2))
    model.fit(batch, trans_steps=3, inv_steps=3, batch_size=32)

    def features(o):
        o = o.astype(np.float64)
        lengths = [np.log(np.hypot(o[..., i], o[..., j]) + eps) for i, j in vectors]
        return np.concatenate([o, np.stack(lengths, axis=-1)], axis=-1)

    real = features(batch.obs[batch.mask].reshape(-1, 5))
    np.testing.assert_allclose(model.obs_stats.mean, real.mean(axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(model.obs_stats.std(0.0), real.std(axis=0), rtol=1e-5)
    mean, std = model.obs_stats.mean, model.obs_stats.std(OBS_NORM_EPS)
    inp = model._inputs(batch, slice(0, 4))
    x = inp.x.numpy()
    assert x.shape[-1] == 7
    np.testing.assert_allclose(x, (features(batch.obs[:4]) - mean) / std, atol=1e-4)
    c = torch.ones(3, 5)
    c[1, 3] = 0.0  # agent 1 loses dimension 3, so its length of (3, 2)
    c[2, 0] = 0.5
    ctx = model.phi_inv.nets.masked_context(inp.x, inp.a, inp.e, c)[..., :7]
    expected = inp.x * torch.tensor([[1, 1, 1, 1, 1, 1, 1]] + [[1, 1, 1, 0, 1, 1, 0]]
                                    + [[0.5, 1, 1, 1, 1, 0.5, 1]], dtype=torch.float32)
    torch.testing.assert_close(ctx, expected)
    assert model.causal_mask().shape == (3, 5)
    assert np.isfinite(model.individual_rewards(batch)).all()
    with pytest.raises(ValueError, match="obs_vectors"):
        _model().load_state_dict(model.state_dict())
    clone = _model(obs_vectors=[[0, 1], [3, 2]])  # lists, as from JSON
    clone.load_state_dict(model.state_dict())
    np.testing.assert_array_equal(clone.individual_rewards(batch), model.individual_rewards(batch))
    from_array = _model(obs_vectors=np.array([[0, 1], [3, 2]])).config
    assert from_array.obs_vectors == ((0, 1), (3, 2))  # numpy rows, Python ints
    assert all(type(i) is int for pair in from_array.obs_vectors for i in pair)


def test_r_tilde_orientation_follows_each_agents_transformed_reward() -> None:
    """Every agent's redistributed latent covaries positively with its own Phi_trans output
    on the fit data, whatever sign the fit gave the latent (decision "orient-r-tilde")."""
    batch, _ = _small()
    model = _model()
    model.fit(batch, trans_steps=20, inv_steps=20, batch_size=32)
    rt, r = model.transformed_rewards(batch), model.individual_rewards(batch)
    real = batch.mask
    cov = ((r[real] - r[real].mean(0)) * (rt[real] - rt[real].mean(0))).mean(0)
    assert (cov > 0).all()
    model.phi_inv.orientation = -model.phi_inv.orientation  # the other sign is visible
    flipped = model.individual_rewards(batch)
    assert (((flipped[real] - flipped[real].mean(0)) * (rt[real] - rt[real].mean(0))).mean(0)
            < 0).all()


def test_metrics_on_known_values() -> None:
    rng = np.random.default_rng(0)
    true = rng.normal(size=(20, 5, 3))
    assert spearman(np.exp(true), true) == pytest.approx(1.0)
    assert spearman(-true, true) == pytest.approx(-1.0)
    assert abs(spearman(rng.normal(size=true.shape), true)) < 0.2
    np.testing.assert_allclose(spearman(true * [1, -1, 1], true, per_agent=True), [1, -1, 1])
    mask = np.ones((20, 5), dtype=bool)
    mask[:, 3:] = False
    noisy = np.where(mask[..., None], true, rng.normal(size=true.shape))
    assert spearman(noisy, true, mask) == pytest.approx(1.0)
    truth = np.array([[True, False, False], [False, True, False]])
    assert causal_mask_auroc(truth * 0.9 + 0.05, truth) == 1.0
    assert causal_mask_auroc(1 - truth * 0.9, truth) == 0.0
    q = true.sum(axis=(1, 2))
    assert return_r2(true, q) == pytest.approx(1.0)
    assert return_r2(3 * true, q, affine=True) == pytest.approx(1.0)
    assert return_r2(3 * true, q) < 0


def test_env_loader_matches_env_truth() -> None:
    batch, truth = collect_env_episodes(6, seed=0, n_predators=3, variant="nonlinear",
                                        keep_next_obs=True)
    assert batch.obs.shape == (6, 25, 3, 16) and batch.next_obs.shape == (6, 25, 3, 16)
    np.testing.assert_allclose(batch.episode_return, truth.team.sum(axis=1), rtol=1e-5)
    np.testing.assert_array_equal(batch.obs[:, 1:], batch.next_obs[:, :-1])
    mask = predator_prey_truth_mask(PredatorPreyEnv(n_predators=3).spec)
    assert mask.shape == (3, 16) and mask[:, 12:14].all() and mask.sum() == 6
    np.testing.assert_array_equal(truth.causal_mask, mask)
    lean, _ = collect_env_episodes(6, seed=0, n_predators=3, variant="nonlinear")
    assert lean.next_obs is None
    np.testing.assert_array_equal(lean.obs, batch.obs)


def test_decomposition_imports_neither_the_env_nor_ray() -> None:
    """The decomposition library is pure torch: no module of it imports ``cast_rllib.envs``
    or Ray (read from the source, so a function-level import counts too)."""
    package = Path(cast_rllib.decomposition.__file__).parent
    bad = []
    for path in sorted(package.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            else:
                continue
            bad += [f"{path.name}:{node.lineno} {name}" for name in names
                    if name == "ray" or name.startswith(("ray.", "cast_rllib.envs"))]
    assert not bad, bad


def test_decomposition_does_not_import_ray() -> None:
    code = ("import sys, cast_rllib.decomposition, cast_rllib.decomposition.synthetic, "
            "cast_rllib.decomposition.metrics; "
            "assert not [m for m in sys.modules if m == 'ray' or m.startswith('ray.')], 'ray'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_heldout_r2_of_q_tells_an_explained_return_from_noise() -> None:
    """``val_r2_trans`` (the readiness score): high when Q is a function of the episodes
    (synthetic mixture: 0.87-0.91 over three seeds), ~0 when the same returns are shuffled
    across episodes (-0.001-0.008)."""
    batch, _ = synthetic_batch(400, horizon=10, n_agents=3, obs_dim=5, seed=0)
    shuffled = TrajectoryBatch(obs=batch.obs, actions=batch.actions, mask=batch.mask,
                               episode_return=np.random.default_rng(0).permutation(
                                   batch.episode_return))
    scores = []
    for data in (batch, shuffled):
        model = CASTModel(CASTConfig(obs_dim=5, n_actions=5, n_agents=3, val_fraction=0.25))
        scores.append(model.fit(data, trans_steps=200, inv_steps=0, batch_size=32)["val_r2_trans"])
    assert scores[0] > 0.7 and scores[1] < 0.2, scores


def test_catch_attribution_credits_the_catching_predator() -> None:
    catches = np.zeros((2, 3, 3))
    catches[0, 1, 2] = 1  # predator 2 catches at step 1 of episode 0
    catches[1, 0, [0, 1]] = 1  # predators 0 and 1 both catch at step 0 of episode 1
    own = catches * 10.0 - 0.1  # the true individual reward's shape: the catcher gets +10
    assert catch_attribution(own, catches) == 1.0
    assert catch_attribution(np.zeros_like(own), catches) == 0.0  # a tie with non-catchers
    wrong = own.copy()
    wrong[0, 1] = [5.0, 0.0, 1.0]  # a non-catcher holds the largest reward at one of 2 steps
    assert catch_attribution(wrong, catches) == 0.5
    mask = np.array([[True, False, True], [True, True, True]])  # step 1 of episode 0 padded
    assert catch_attribution(wrong, catches, mask) == 1.0
    assert np.isnan(catch_attribution(own, np.zeros_like(catches)))


def test_catch_credit_measures_the_reward_on_catch_steps() -> None:
    rng = np.random.default_rng(0)
    distance = rng.uniform(0.0, 1.0, (100, 25, 3))
    catches = (rng.uniform(size=distance.shape) < 0.03).astype(float)
    truth = -0.1 * distance + 10.0 * catches  # Predator-Prey's individual reward
    z, share = catch_credit(truth, catches)
    assert z > 4.0 and share > 0.9  # the catch dominates each catching agent's episode
    # unchanged by a positive affine map of the reward, per agent
    scaled = truth * np.array([3.0, 0.5, 2.0]) + np.array([1.0, -4.0, 0.0])
    np.testing.assert_allclose(catch_credit(scaled, catches), (z, share), rtol=1e-9)
    blind_z, blind_share = catch_credit(-0.1 * distance, catches)  # no credit for the catch
    assert abs(blind_z) < 0.2 and abs(blind_share) < 0.1
    low_z, low_share = catch_credit(-truth, catches)  # the catch punished
    assert low_z < -4.0 and low_share < -0.9
    mask = np.ones(distance.shape[:2], dtype=bool)
    mask[:, 20:] = False  # padded steps neither count as catches nor enter the statistics
    padded = truth.copy()
    padded[:, 20:] = 1e6
    np.testing.assert_allclose(catch_credit(padded, catches, mask),
                               catch_credit(truth[:, :20], catches[:, :20]), rtol=1e-9)
    assert all(np.isnan(catch_credit(truth, np.zeros_like(catches))))


def test_cast_l_and_ca_t_build_no_phi_inv() -> None:
    """CAST-L and CA-T neither build, train nor save a Phi_inv (no mask, no latent; a budget of
    Phi_inv updates raises); a CAST state, Phi_inv and all, loads into them."""
    batch, _ = _small()
    cast = _model(seed=1)
    info = cast.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
    assert cast.learns_causal_mask and "mask_density" in info and "phi_inv" in cast.state_dict()
    for cls in (CASTLinear, CATeam):
        model = cls(CASTConfig(obs_dim=5, n_actions=5, n_agents=3, seed=1))
        assert model.phi_inv is None and not model.learns_causal_mask
        with pytest.raises(ValueError, match="has no Phi_inv, so inv_steps must be 0"):
            model.fit(batch, trans_steps=5, inv_steps=5, batch_size=32)
        info = model.fit(batch, trans_steps=5, inv_steps=0, batch_size=32)
        assert "mask_density" not in info and "phi_inv" not in model.state_dict()
        with pytest.raises(ValueError, match="no Phi_inv"):
            model.causal_mask()
        np.testing.assert_array_equal(model.transformed_rewards(batch),
                                      cast.transformed_rewards(batch))  # Phi_trans as CAST's
        state = cast.state_dict()
        model.load_state_dict({**state, "method": model.method})
        counts = model.trans_updates, model.inv_updates
        model.fit(batch, trans_steps=1, batch_size=32)  # the default budget: no Phi_inv updates
        assert (model.trans_updates, model.inv_updates) == (counts[0] + 1, counts[1])


def test_mask_lr_steps_phi_cau_alone_at_its_own_rate() -> None:
    """``mask_lr``: phi_cau in its own Adam group; the other Phi_inv weights train as before."""
    batch, _ = _small()
    slow, fast = _model(seed=2, mask_lr=None), _model(seed=2, mask_lr=0.05)
    assert [g["lr"] for g in fast.phi_inv.opt.param_groups] == [5e-4, 0.05]
    for m in (slow, fast):
        m.fit(batch, trans_steps=10, inv_steps=20, batch_size=32)
    moved = [float((m.phi_inv.nets.phi_cau - 2.0).abs().max()) for m in (slow, fast)]
    assert moved[0] <= 20 * 5e-4 * 1.2 and moved[1] > 10 * moved[0]  # Adam: ~lr per step
    old = slow.state_dict()  # a model saved before mask_lr: one Adam group
    with pytest.raises(ValueError, match="loads with mask_lr=None"):
        _model(seed=2).load_state_dict(old)
    _model(seed=2, mask_lr=None).load_state_dict(old)
