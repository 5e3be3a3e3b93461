"""The reward-redistribution learner connector inside PPO's learner pipeline."""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
import time

from pathlib import Path

import numpy as np
import pytest
import torch

from cast_rllib.connectors import RedistributionConfig, RewardRedistribution, register_method
from cast_rllib.connectors.buffer import TrajectoryBuffer
from cast_rllib.connectors.config import default_fit_every
from cast_rllib.connectors.episodes import IncompleteEpisodeError, episodes_to_arrays
from cast_rllib.decomposition import CASTConfig, CASTModel, TrajectoryBatch
from cast_rllib.decomposition.synthetic import synthetic_batch
from rllib_helpers import blocks, run_learner_pipeline, tiny_config

ROOT = Path(__file__).resolve().parents[1]


class KnownDecomposer:
    """Rewards known from the observations: r[b, t, n] = 0.01 (t + 1)(n + 1) + own x."""

    method = "known"

    def __init__(self, *args) -> None:
        self.fits = 0

    def fit(self, batch: TrajectoryBatch, **kwargs) -> dict[str, float]:
        self.fits += 1
        return {"loss_trans": 0.5}

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        b, t, n, _ = batch.obs.shape
        r = 0.01 * (np.arange(t)[None, :, None] + 1) * (np.arange(n)[None, None, :] + 1)
        return (r + batch.obs[..., 2]) * batch.mask[..., None]

    def state_dict(self) -> dict:
        return {"fits": self.fits}

    def load_state_dict(self, state: dict) -> None:
        self.fits = state["fits"]


register_method("known", lambda obs_dim, n_actions, n_agents, seed, options: KnownDecomposer())


class ScoredDecomposer(KnownDecomposer):
    """Its k-th fit reports the held-out R^2 of Q ``SCORES[k]``."""

    SCORES = (0.1, float("nan"), 0.6, 0.2)

    def fit(self, batch: TrajectoryBatch, **kwargs) -> dict[str, float]:
        self.fits += 1
        return {"loss_trans": 0.5, "val_r2_trans": self.SCORES[self.fits - 1]}


register_method("scored", lambda obs_dim, n_actions, n_agents, seed, options: ScoredDecomposer())


@pytest.fixture(scope="module")
def known_algo():
    # in-process fits: the test module that defines KnownDecomposer is not importable by Ray
    # workers
    algo = tiny_config("known", sign=-1,
                       redistribution={"warmup_episodes": 1, "async_fit": False},
                       ppo={"lambda_": 1.0}).build_algo()
    yield algo
    algo.stop()


def _expected_blocks(episodes, fn) -> np.ndarray:
    arrays = episodes_to_arrays(episodes)
    values = fn(arrays)
    return np.array([values[i, :, j] for i in range(len(episodes))
                     for j in range(len(arrays.agent_ids))])


def assert_same_sequences(got: np.ndarray, expected: np.ndarray) -> None:
    """Every row of ``got`` matches a distinct row of ``expected`` to 1e-4."""
    assert got.shape == expected.shape
    dist = np.abs(got[:, None, :] - expected[None, :, :]).max(axis=-1)
    match = dist.argmin(axis=1)
    assert len(set(match.tolist())) == len(got)
    assert dist[np.arange(len(got)), match].max() < 1e-4


def test_rewards_value_targets_come_from_redistribution(known_algo) -> None:
    episodes = known_algo.env_runner.sample(num_episodes=4, random_actions=True)
    expected = _expected_blocks(episodes, lambda a: -KnownDecomposer().redistribute(a.batch))
    q = episodes_to_arrays(episodes).batch.episode_return
    batch = run_learner_pipeline(known_algo, episodes)
    got = blocks(batch)
    assert len(got) == 12
    seqs = []
    for blk in got:
        rewards, targets = blk["rewards"], blk["value_targets"]
        assert len(rewards) == 26 and rewards[-1] == 0.0  # artificial bootstrap step keeps 0
        # gamma = lambda = 1, terminated at T: value targets are the sums of future rewards.
        np.testing.assert_allclose(targets[:25], np.cumsum(rewards[:25][::-1])[::-1], atol=1e-4)
        assert not np.isclose(targets[0], q).any()  # ... and not Q at the last step
        seqs.append(rewards[:25])
    assert_same_sequences(np.array(seqs), expected)


def test_gt_rewrites_equal_env_individual_rewards() -> None:
    algo = tiny_config("gt", variant="nonlinear").build_algo()
    try:
        episodes = algo.env_runner.sample(num_episodes=3, random_actions=True)
        expected = _expected_blocks(episodes, lambda a: a.infos["individual_reward"])
        got = blocks(run_learner_pipeline(algo, episodes))
        assert_same_sequences(np.array([b["rewards"][:25] for b in got]), expected)
    finally:
        algo.stop()


def _agent_rewards(episodes) -> dict[str, np.ndarray]:
    return {aid: np.concatenate([ep.agent_episodes[aid].get_rewards() for ep in episodes])
            for aid in episodes[0].agent_ids}


def test_gt_rank_is_a_frozen_per_agent_monotone_map_of_r() -> None:
    first, module = _episodes(20, seed=0)
    later, _ = _episodes(20, seed=1)
    truth = {ep_set: episodes_to_arrays(eps) for ep_set, eps in (("first", first),
                                                                   ("later", later))}
    piece = RewardRedistribution(config={"method": "gt_rank"})
    piece(rl_module=module, batch={}, episodes=first)
    twin = RewardRedistribution(config={"method": "gt_rank"})
    twin.set_state(copy.deepcopy(piece.get_state()))
    replay = copy.deepcopy(later)
    piece(rl_module=module, batch={}, episodes=later)
    twin(rl_module=module, batch={}, episodes=replay)  # restored: the same frozen map
    for name, episodes in (("first", first), ("later", later)):
        arrays, got = truth[name], _agent_rewards(episodes)
        mask = arrays.batch.mask
        for j, aid in enumerate(arrays.agent_ids):
            r = arrays.infos["individual_reward"][..., j][mask]
            mapped = got[aid]
            assert mapped.shape == r.shape
            order = np.argsort(r, kind="stable")  # monotone non-decreasing in r, per agent
            assert (np.diff(mapped[order]) >= -1e-9).all()
            assert np.ptp(mapped) > 1.0  # not the identity: a rank-Gauss scale
            if name == "first":  # fitted on this batch: close to N(0, 1)
                assert abs(mapped.mean()) < 0.2 and 0.7 < mapped.std() < 1.3
    for a, b in zip(_agent_rewards(later).values(), _agent_rewards(replay).values()):
        np.testing.assert_array_equal(a, b)


def _episodes(n: int = 6, seed: int = 0, n_predators: int = 3):
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    config = tiny_config("episodic", seed=seed, n_predators=n_predators)
    runner = MultiAgentEnvRunner(config=config)
    episodes = runner.sample(num_episodes=n, random_actions=True)
    module = runner.module
    runner.stop()
    return episodes, module


def test_reward_model_never_reads_infos() -> None:
    episodes, module = _episodes(40)
    piece = RewardRedistribution(config={"method": "cast", "warmup_episodes": 1, "fit_every": 1,
                                         "trans_steps": 3, "inv_steps": 3, "async_fit": False,
                                         "fit_batch_size": 16})
    twin = copy.deepcopy(piece)
    poisoned = copy.deepcopy(episodes)
    for ep in poisoned:
        for sa in ep.agent_episodes.values():
            for info in sa.infos.data if hasattr(sa.infos, "data") else sa.infos:
                for key in list(info):
                    info[key] = 1e9
    piece(rl_module=module, batch={}, episodes=episodes)
    twin(rl_module=module, batch={}, episodes=poisoned)
    for a, b in zip(episodes, poisoned):
        for aid in a.agent_ids:
            np.testing.assert_array_equal(a.agent_episodes[aid].get_rewards(),
                                          b.agent_episodes[aid].get_rewards())
    assert piece.n_fits == 1
    assert not np.allclose(episodes[0].agent_episodes["predator_0"].get_rewards()[:-1], 0)


def test_readiness_rule_keeps_q_until_a_fit_explains_it() -> None:
    """``ready_r2``: the env's episodic reward stays until a fit's held-out R^2 of Q reaches
    the threshold (a NaN score does not), then the redistributed one, also after a worse fit;
    the state survives a checkpoint."""
    episodes, module = _episodes(4)
    env_rewards = _rewards(episodes)
    config = {"method": "scored", "warmup_episodes": 1, "fit_every": 1, "async_fit": False,
              "ready_r2": 0.5}
    piece = RewardRedistribution(config=config)
    got = _run_calls(piece, module, episodes, 2)  # fits scoring 0.1, NaN
    for rewards in got:
        np.testing.assert_array_equal(rewards, env_rewards)
    assert not piece.ready
    resumed = RewardRedistribution(config=config)
    resumed.set_state(piece.get_state())
    for p in (piece, resumed):
        later = _run_calls(p, module, episodes, 2)  # fits scoring 0.6 (ready), 0.2
        assert p.ready and p.n_fits == 4
        for rewards in later:
            assert not np.array_equal(rewards, env_rewards)
    unguarded = RewardRedistribution(config={**config, "ready_r2": None})
    assert not np.array_equal(_run_calls(unguarded, module, episodes, 1)[0], env_rewards)


def test_default_cadence_is_max_10_n_iterations() -> None:
    assert [default_fit_every(n) for n in (1, 3, 6, 10, 12, 15)] == [10, 10, 10, 10, 12, 15]
    episodes, module = _episodes(2, n_predators=12)
    piece = RewardRedistribution(config={"method": "known", "warmup_episodes": 1,
                                         "async_fit": False})
    fits = []
    for _ in range(14):
        piece(rl_module=module, batch={}, episodes=copy.deepcopy(episodes))
        fits.append(piece.n_fits)
    assert fits == [1] * 12 + [2, 2]  # at calls 1 and 13: every 12 iterations at N=12
    explicit = RewardRedistribution(config={"method": "known", "warmup_episodes": 1,
                                            "async_fit": False, "fit_every": 3})
    for _ in range(4):
        explicit(rl_module=module, batch={}, episodes=copy.deepcopy(episodes))
    assert explicit.n_fits == 2 and explicit.fit_every == 3


def test_fragments_are_refused() -> None:
    episodes, module = _episodes(2)
    fragment = copy.deepcopy(episodes[1])
    fragment.env_t_started = 5  # what a continuation chunk of a cut episode looks like
    piece = RewardRedistribution(config={"method": "cast"})
    with pytest.raises(IncompleteEpisodeError, match="fragments"):
        piece(rl_module=module, batch={}, episodes=[episodes[0], fragment])
    assert len(piece.buffer) == 0  # nothing half-decomposed entered the buffer


def test_connector_state_round_trip() -> None:
    episodes, module = _episodes(30)
    cfg = {"method": "cast", "warmup_episodes": 1, "trans_steps": 4, "inv_steps": 4,
           "fit_batch_size": 16}
    piece = RewardRedistribution(config=cfg)
    piece(rl_module=module, batch={}, episodes=copy.deepcopy(episodes))
    clone = RewardRedistribution(config=cfg)
    clone.set_state(piece.get_state())
    batch = episodes_to_arrays(episodes).batch
    np.testing.assert_array_equal(piece.decomposer.redistribute(batch),
                                  clone.decomposer.redistribute(batch))
    assert len(clone.buffer) == len(piece.buffer) == 30
    with pytest.raises(ValueError, match="method"):
        RewardRedistribution(config={**cfg, "method": "cast_l"}).set_state(piece.get_state())


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "magic"}, "method must be one of"),
    ({"method": "cast", "sign": 2}, "sign must be"),
    ({"method": "cast", "batch_mode": "truncate_episodes"}, "fragments"),
    ({"method": "cast", "num_learners": 2}, "num_learners"),
    ({"method": "cast", "redistribution": {"buffer": 5}}, "unknown reward-redistribution key"),
    ({"method": "cast", "ppo": {"learning_rate": 1}}, "unknown PPO setting"),
    ({"method": "cast", "not_a_setting": 1}, "unknown AlgorithmConfig override"),
])
def test_bad_config_raises(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        tiny_config(kwargs.pop("method"), **kwargs)


ASYNC = {"method": "cast", "warmup_episodes": 1, "fit_every": 2, "trans_steps": 3,
         "inv_steps": 3, "async_fit": True, "fit_batch_size": 16}


def _rewards(episodes) -> np.ndarray:
    return np.array([ep.agent_episodes[aid].get_rewards() for ep in episodes
                     for aid in ep.agent_ids])


def _run_calls(piece, module, episodes, calls) -> list[np.ndarray]:
    """Feed ``piece`` one copy of the (shifted) episodes per call; the rewritten rewards."""
    out = []
    for _ in range(calls):
        eps = copy.deepcopy(episodes)
        piece(rl_module=module, batch={}, episodes=eps)
        out.append(_rewards(eps))
    return out


def test_async_fit_swaps_in_at_fixed_iterations() -> None:
    episodes, module = _episodes(10)
    piece = RewardRedistribution(config=ASYNC)
    env_rewards = _rewards(episodes)
    first = _run_calls(piece, module, episodes, 2)  # iteration 1 starts the first fit
    assert piece._pending is not None and piece._swap_at == 3 and piece.n_fits == 0
    for rewards in first:  # no model yet: the env's episodic rewards stay
        np.testing.assert_array_equal(rewards, env_rewards)
    _run_calls(piece, module, episodes, 1)
    assert piece.n_fits == 1 and piece._swap_at == 5  # swapped in, the next one started
    model = piece.decomposer
    _run_calls(piece, module, episodes, 1)
    assert piece.decomposer is model and piece.n_fits == 1  # not before iteration 5
    _run_calls(piece, module, episodes, 1)
    assert piece.n_fits == 2 and piece.decomposer is not model
    assert piece.decomposer.trans_updates == 6  # the worker's copy carries on the updates
    assert piece._swap_at == 7
    piece.close()


def test_warmup_fit_waits_for_its_episodes_and_makes_its_own_updates() -> None:
    episodes, module = _episodes(10)
    piece = RewardRedistribution(config={**ASYNC, "warmup_episodes": 20,
                                         "warmup_trans_steps": 7, "warmup_inv_steps": 4})
    env_rewards = _rewards(episodes)
    for rewards in _run_calls(piece, module, episodes, 3):  # first fit starts at call 2
        np.testing.assert_array_equal(rewards, env_rewards)  # PPO keeps Q meanwhile
    assert piece._swap_at == 4 and piece.n_fits == 0
    _run_calls(piece, module, episodes, 1)
    model = piece.decomposer
    assert piece.n_fits == 1 and (model.trans_updates, model.inv_updates) == (7, 4)
    assert model.q_stats.count == 20  # fitted on the 20 warm-up episodes
    _run_calls(piece, module, episodes, 2)
    model = piece.decomposer
    assert piece.n_fits == 2 and (model.trans_updates, model.inv_updates) == (10, 7)
    piece.close()


@pytest.mark.parametrize("buffer_size", [None, 25])
def test_async_fit_is_reproducible_and_resumes_exactly(buffer_size) -> None:
    """A checkpoint while a background fit runs: with nothing evicted from the buffer it
    holds what the fit started from and does not wait (the restored run starts the fit again,
    decision "fit-replay"); once the buffer has evicted episodes (25 slots, 10 episodes a
    call) it waits and holds the fitted model. Either way the run goes on bit for bit."""
    config = {**ASYNC, "buffer_size": buffer_size}
    episodes, module = _episodes(10)
    a, b = RewardRedistribution(config=config), RewardRedistribution(config=config)
    ra = _run_calls(a, module, episodes, 7)
    a.close()  # one fit worker at a time (each holds one of the test machine's CPUs)
    rb = _run_calls(b, module, episodes, 4)  # the fit started at call 3 is swapped in at 5
    for x, y in zip(ra, rb):
        np.testing.assert_array_equal(x, y)
    assert b._pending is not None  # checkpoint while a background fit is in flight
    state = b.get_state()
    b.close()
    pending = state["pending_fit"]
    if buffer_size is None:
        assert set(pending) == {"replay", "swap_at"}
        assert pending["replay"]["buffer_size"] == 30 and pending["replay"]["steps"] == (3, 3, 16)
    else:
        assert b.buffer.evicted == 15 and "replay" not in pending and "decomposer" in pending
    twice = RewardRedistribution(config=config)  # restored and saved again before any call
    twice.set_state(state)
    state = twice.get_state()
    resumed = RewardRedistribution(config=config)
    resumed.set_state(state)
    assert resumed._pending is not None and resumed._swap_at == b._swap_at
    for x, y in zip(ra[4:], _run_calls(resumed, module, episodes, 3)):
        np.testing.assert_array_equal(x, y)
    resumed.close()
    assert resumed.n_fits == a.n_fits == 3
    assert not np.array_equal(ra[3], ra[4])  # the replayed fit, swapped in, changed them


def test_background_fit_equals_an_in_process_fit() -> None:
    import torch

    from cast_rllib.connectors.background_fit import FitWorker, fit_result
    from cast_rllib.connectors.buffer import TrajectoryBuffer
    from cast_rllib.decomposition import CASTConfig, CASTModel
    from cast_rllib.decomposition.synthetic import synthetic_batch

    batch, _ = synthetic_batch(64, horizon=4, n_agents=3, obs_dim=5, seed=0)
    model = CASTModel(CASTConfig(obs_dim=5, n_actions=5, n_agents=3))
    buffer = TrajectoryBuffer(50)
    buffer.add(batch.select(np.arange(40)))
    worker = FitWorker()
    try:
        worker.load(model, buffer)
        worker.add(batch.select(np.arange(40, 64)))  # the replica turns over like the buffer
        fitted, info, seconds = fit_result(worker.fit(3, 3, 16))
    finally:
        worker.close()
    buffer.add(batch.select(np.arange(40, 64)))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the worker's setting (async_fit_threads)
    try:
        expected = model.fit(buffer.as_batch(), trans_steps=3, inv_steps=3, batch_size=16)
    finally:
        torch.set_num_threads(threads)
    assert info == expected and seconds > 0
    np.testing.assert_array_equal(fitted.redistribute(batch), model.redistribute(batch))
    assert fitted.trans_updates == model.trans_updates == 3
    fitted.fit(batch, trans_steps=1, inv_steps=1)  # the returned copy is writable


_PARENT_SCRIPT = """
import time
import ray
from cast_rllib.connectors.background_fit import FitWorker
from cast_rllib.connectors.buffer import TrajectoryBuffer
worker = FitWorker()
worker.load(None, TrajectoryBuffer(1))
print(ray.get(worker._actor.ready.remote())[0], flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    if os.path.isdir("/proc/self"):  # Linux: a zombie (unreaped by a container's init) is gone
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] != "Z"
        except FileNotFoundError:
            return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_fit_worker_exits_when_its_parent_is_killed() -> None:
    """A trial killed with SIGKILL runs no atexit: its fit worker must not stay as an orphan."""
    parent = subprocess.Popen([sys.executable, "-c", _PARENT_SCRIPT], stdout=subprocess.PIPE,
                              text=True)
    try:
        worker = int(parent.stdout.readline())
        assert worker != parent.pid and _alive(worker)
    finally:
        parent.kill()
        parent.wait()
    deadline = time.monotonic() + 60  # the worker polls every second; generous for a slow CI
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.2)
    alive = _alive(worker)
    if alive:
        os.kill(worker, signal.SIGKILL)
    assert not alive, f"fit worker {worker} outlived its killed parent {parent.pid}"


def test_the_connectors_batches_carry_the_next_observation() -> None:
    """The batches carry o_{t+1} (the obs shifted by one step, the final observation last)."""
    episodes, module = _episodes(10)
    batch = episodes_to_arrays(episodes).batch
    np.testing.assert_array_equal(batch.next_obs[:, :-1], batch.obs[:, 1:])
    assert not np.array_equal(batch.next_obs[:, -1], batch.obs[:, -1])


@pytest.mark.parametrize("method, inv", [("cast", 7), ("cast_l", 0), ("stas", 0)])
def test_the_connector_owns_the_fit_budget(method: str, inv: int) -> None:
    """trans_steps, inv_steps and fit_batch_size go to every fit (the warm-up fit's updates
    first; 0 Phi_inv updates for a model without one); a budget key (or the sign) among the
    decomposer options names the reward-redistribution key that owns it; unset, STAS's are
    the STAS code's (50 updates of 256 episodes), the others' 80 of 64."""
    from cast_rllib.connectors import RedistributionConfig

    piece = RewardRedistribution(config={"method": method, "trans_steps": 5, "inv_steps": 7,
                                         "warmup_trans_steps": 2, "fit_batch_size": 16})
    piece._dims = (5, 5, 3)
    piece.decomposer = piece._new_decomposer()
    assert piece._fit_steps() == (2, min(inv, 7), 16)
    piece.n_fits = 1
    assert piece._fit_steps() == (5, inv, 16)
    for key, owner in (("batch_size", "fit_batch_size"), ("steps", "trans_steps"),
                       ("inv_steps", "inv_steps"), ("sign", "sign")):
        with pytest.raises(ValueError, match=f"sets '{key}'.*key '{owner}' instead"):
            RedistributionConfig(method=method, decomposer={key: 1})
    default = RedistributionConfig(method=method)  # unset: the method's own budget
    assert (default.trans_steps, default.fit_batch_size) == ((50, 256) if method == "stas"
                                                             else (80, 64))


@pytest.mark.parametrize("method, options, match", [
    ("cast", {"nope": 1}, r"unknown CASTConfig key\(s\) \['nope'\]"),
    ("cast", {"reward_network": "phi_g"}, "CASTConfig.reward_network must be"),
    ("cast_l", {"lr_trans": -1.0}, "CASTConfig.lr_trans must be"),
    ("stas", {"reward_network": "phi_enc"}, r"unknown STASConfig key\(s\)")])
def test_decomposer_options_are_checked_when_the_config_is_made(monkeypatch, method, options,
                                                                 match) -> None:
    """A bad decomposer option raises when the config is built, before any Ray process (the
    dims come later); a good one, any for a method without a decomposer, and any for a
    decomposer registered under a built-in's name, pass."""
    from cast_rllib.connectors import RedistributionConfig, methods

    with pytest.raises(ValueError, match=match):
        RedistributionConfig(method=method, decomposer=options)
    RedistributionConfig(method="cast", decomposer={"reward_network": "phi_enc",
                                                    "obs_vectors": [[0, 40]]})
    RedistributionConfig(method="gt", decomposer={"nope": 1})
    monkeypatch.setitem(methods.LEARNED, method, lambda *args: KnownDecomposer())
    RedistributionConfig(method=method, decomposer=options)


def test_cast_reads_the_vectors_the_env_declares_unless_told_otherwise() -> None:
    """CAST's methods add the env's observation vectors (``observation_vectors()``) to the
    decomposer's inputs by default; STAS, an env without the hook, explicit ``obs_vectors``
    and ``env_obs_vectors: false`` keep theirs (decision "obs-vectors")."""
    from cast_rllib.algorithms.ppo import cast_ppo_config
    from cast_rllib.connectors.learner import STATE_KEY
    from cast_rllib.envs import PredatorPreyEnv
    from episodic_spread import register as register_spread

    def options(method="cast", **kw):
        return cast_ppo_config(3, "nonlinear", method, **kw).learner_config_dict[STATE_KEY][
            "decomposer"]

    vectors = [list(p) for p in PredatorPreyEnv(n_predators=3).observation_vectors()]
    assert len(vectors) == 8
    for method in ("cast", "cast_l", "ca_t"):
        assert options(method) == {"obs_vectors": vectors}
    assert options("stas") == {}
    assert options(redistribution={"env_obs_vectors": False}) == {}
    assert options(redistribution={"decomposer": {"obs_vectors": [[0, 1]]}}) == {
        "obs_vectors": [[0, 1]]}
    config = cast_ppo_config(method="cast", env=register_spread(), env_config={"N": 3})
    assert config.learner_config_dict[STATE_KEY]["decomposer"] == {}  # no hook: the paper's


def test_the_fit_device_and_its_resources() -> None:
    """fit_device / async_fit_gpus: the GPU goes into the trial's resource request; bad pairs
    are refused; 'auto' fits on the CPU where torch sees no GPU, and a model's state is
    device-free (CPU tensors) whatever device it fitted on."""
    from ray.tune.execution.placement_groups import PlacementGroupFactory

    from cast_rllib.algorithms.ppo import CASTPPO, cast_ppo_config
    from cast_rllib.connectors import RedistributionConfig
    from cast_rllib.connectors.background_fit import resolve_device
    from cast_rllib.connectors.config import fit_worker_bundle
    from cast_rllib.tune.trainable import trial_resources

    gpu = {"fit_device": "cuda", "async_fit_gpus": 1}
    assert fit_worker_bundle("cast", gpu) == {"CPU": 1.0, "GPU": 1.0}
    assert fit_worker_bundle("cast", {"fit_device": "auto", "async_fit_gpus": 0.5}) == {
        "CPU": 1.0, "GPU": 0.5}
    assert fit_worker_bundle("cast", {}) == {"CPU": 1.0}
    assert fit_worker_bundle("gt", gpu) is None
    request = CASTPPO.default_resource_request(cast_ppo_config(method="cast", redistribution=gpu))
    assert request.bundles[-1] == {"CPU": 1.0, "GPU": 1.0}
    pgf = trial_resources(1.0)({"trial": {"method": "cast"}, "settings": {"redistribution": gpu}})
    assert isinstance(pgf, PlacementGroupFactory) and pgf.bundles[-1] == {"CPU": 1.0, "GPU": 1.0}
    for options, match in (({"fit_device": "tpu"}, "fit_device must be one of"),
                           ({"fit_device": "cuda"}, "set async_fit_gpus"),
                           ({"async_fit_gpus": 1}, "never uses"),
                           ({"fit_device": "cuda", "async_fit_gpus": -1}, "must be >= 0")):
        with pytest.raises(ValueError, match=match):
            RedistributionConfig.from_dict(options)
    RedistributionConfig.from_dict({"fit_device": "cuda", "async_fit": False})  # the learner's
    if not torch.cuda.is_available():
        assert resolve_device("auto") == "cpu"
        with pytest.raises(RuntimeError, match="sees no CUDA device"):
            resolve_device("cuda")
    model = CASTModel(CASTConfig(obs_dim=5, n_actions=5, n_agents=3))
    batch, _ = synthetic_batch(40, horizon=6, n_agents=3, obs_dim=5, seed=0)
    model.to_device(resolve_device("auto")).fit(batch, trans_steps=3, inv_steps=3, batch_size=8)
    state = model.state_dict()
    tensors = []

    def collect(tree):
        if isinstance(tree, torch.Tensor):
            tensors.append(tree)
        elif isinstance(tree, dict):
            for value in tree.values():
                collect(value)
    collect(state)
    assert tensors and all(t.device.type == "cpu" for t in tensors)
    other = CASTModel(CASTConfig(obs_dim=5, n_actions=5, n_agents=3)).to_device("cpu")
    other.load_state_dict(state)
    np.testing.assert_array_equal(other.redistribute(batch), model.to_device("cpu")
                                  .redistribute(batch))


def test_a_gpu_fit_without_a_gpu_fails_clearly(tmp_path) -> None:
    """A GPU that no node has: the fit worker refuses at once, naming the setting, and a sweep
    asking for it is refused before Ray starts (never a trial pending for ever)."""
    import ray

    from cast_rllib.connectors.background_fit import FitWorker
    from cast_rllib.ray_session import ensure_ray
    from cast_rllib.tune import load_sweep
    from cast_rllib.tune.runner import _check_resources

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    sweep = load_sweep(ROOT / "tune_configs" / "smoke.yaml",
                       sets=["redistribution.fit_device=cuda", "redistribution.async_fit_gpus=1"])
    with pytest.raises(ValueError, match="asks for 1 GPU"):
        _check_resources(sweep, cpus=2.0, gpus=0.0)
    ensure_ray()
    worker = FitWorker(gpus=1.0, device="cuda")
    start = time.monotonic()
    with pytest.raises(RuntimeError, match=r"async_fit_gpus\) and this Ray cluster has 0"):
        worker.load(None, TrajectoryBuffer(1))
    assert time.monotonic() - start < 30 and ray.is_initialized()


@pytest.mark.parametrize("kind", ["rank_gauss", "r_tilde"])
def test_reward_map_is_a_per_agent_monotone_map_refitted_at_each_swap(kind) -> None:
    """reward_map: the redistributed reward through a per-agent increasing map fitted on the
    buffer's latest episodes when a new model is swapped in, kept until the next swap, and
    restored exactly from a checkpoint (decision "reward-map")."""
    from cast_rllib.decomposition.rt_normalisation import RankGauss

    first, module = _episodes(40, seed=0)
    later, _ = _episodes(20, seed=1)
    cfg = {"method": "cast", "warmup_episodes": 1, "fit_every": 2, "trans_steps": 3,
           "inv_steps": 3, "async_fit": False, "fit_batch_size": 16, "reward_map": kind,
           "reward_map_episodes": 30}
    piece = RewardRedistribution(config=cfg)
    piece(rl_module=module, batch={}, episodes=first)  # fit 1, map fitted on it
    model, fitted = piece.decomposer, piece._reward_map
    sample = piece.buffer.latest(30)
    expected = RankGauss(3)
    expected.fit(model.redistribute(sample)[sample.mask],
                 model.transformed_rewards(sample)[sample.mask] if kind == "r_tilde" else None)
    np.testing.assert_allclose(fitted.knots, expected.knots)
    np.testing.assert_allclose(fitted.targets, expected.targets)
    arrays = episodes_to_arrays(first)
    raw = model.redistribute(arrays.batch)
    got = _agent_rewards(first)
    for j, aid in enumerate(arrays.agent_ids):
        values = raw[..., j][arrays.batch.mask]
        order = np.argsort(values, kind="stable")
        assert (np.diff(got[aid][order]) >= -1e-9).all()  # increasing in the latent
    if kind == "r_tilde":  # the latent's order on the scale of each agent's own r_tilde
        rt = model.transformed_rewards(sample)[sample.mask]
        assert np.ptp(got[arrays.agent_ids[0]]) == pytest.approx(
            np.ptp(np.clip(rt[:, 0], *expected.targets[0, [0, -1]])), rel=0.5)
    twin = RewardRedistribution(config=cfg)
    twin.set_state(copy.deepcopy(piece.get_state()))
    assert twin._map_fits == piece._map_fits == 1
    replay = copy.deepcopy(later)
    piece(rl_module=module, batch={}, episodes=later)  # no swap (fit_every 2): the same map
    twin(rl_module=module, batch={}, episodes=replay)
    assert piece._reward_map is fitted and piece.n_fits == 1
    for a, b in zip(_agent_rewards(later).values(), _agent_rewards(replay).values()):
        np.testing.assert_array_equal(a, b)
    piece(rl_module=module, batch={}, episodes=copy.deepcopy(later))  # fit 2: refitted
    assert piece.n_fits == 2 and piece._map_fits == 2 and piece._reward_map is not fitted


def test_reward_map_ramp_blends_the_own_scale_into_the_map() -> None:
    """reward_map_ramp [1, 3]: iteration 1 the decomposer's own scale, 2 the halfway blend,
    3 and later the map (decision "reward-map"); the weight is logged and resumes exactly."""
    from cast_rllib.connectors.reward_redistribution import _apply

    first, module = _episodes(40, seed=0)
    later, _ = _episodes(20, seed=1)
    cfg = {"method": "cast", "warmup_episodes": 1, "fit_every": 100, "trans_steps": 3,
           "inv_steps": 3, "async_fit": False, "fit_batch_size": 16, "reward_map": "r_tilde",
           "reward_map_episodes": 30, "reward_map_ramp": [1, 3]}
    piece = RewardRedistribution(config=cfg)
    weights = []
    for episodes in (first, copy.deepcopy(later), copy.deepcopy(later), copy.deepcopy(later)):
        piece(rl_module=module, batch={}, episodes=episodes)
        weights.append(piece.map_weight)
        arrays = episodes_to_arrays(episodes)
        raw = piece.decomposer.redistribute(arrays.batch)
        got = _agent_rewards(episodes)
        mapped = (None if piece._reward_map is None
                  else _apply(piece._reward_map, raw, arrays.batch.mask))
        want = {0.0: raw, 1.0: mapped}.get(weights[-1])
        if want is None:
            want = 0.5 * raw + 0.5 * mapped
        for j, aid in enumerate(arrays.agent_ids):
            np.testing.assert_allclose(got[aid], want[..., j][arrays.batch.mask], atol=1e-9)
    assert weights == [0.0, 0.5, 1.0, 1.0] and piece.n_fits == 1
    assert not np.allclose(mapped, raw)  # the ramp's ends differ
    twin = RewardRedistribution(config=cfg)
    twin.set_state(copy.deepcopy(piece.get_state()))
    assert twin.map_weight == 1.0 and twin.iteration == 4


@pytest.mark.parametrize("sign", [1, -1])
def test_reward_map_transformed_ramps_from_cast_to_phi_trans_r_tilde(sign) -> None:
    """reward_map "transformed" with a ramp [1, 3]: CAST's latent (times the sign) at
    iteration 1, the halfway blend with Phi_trans's r_tilde (CAST-L's reward) at 2, r_tilde
    itself from 3 on, never sign-flipped (it is oriented by Q); masked steps stay out
    (decision "reward-map")."""
    first, module = _episodes(40, seed=0)
    later, _ = _episodes(20, seed=1)
    cfg = {"method": "cast", "warmup_episodes": 1, "fit_every": 100, "trans_steps": 3,
           "inv_steps": 3, "async_fit": False, "fit_batch_size": 16, "sign": sign,
           "reward_map": "transformed", "reward_map_ramp": [1, 3]}
    piece = RewardRedistribution(config=cfg)
    for step, episodes in enumerate((first, copy.deepcopy(later), copy.deepcopy(later))):
        piece(rl_module=module, batch={}, episodes=episodes)
        arrays = episodes_to_arrays(episodes)
        raw = piece.decomposer.redistribute(arrays.batch)
        rt = piece.decomposer.transformed_rewards(arrays.batch)
        weight = step / 2
        want = (1.0 - weight) * sign * raw + weight * rt
        got = _agent_rewards(episodes)
        for j, aid in enumerate(arrays.agent_ids):
            np.testing.assert_allclose(got[aid], want[..., j][arrays.batch.mask], atol=1e-9)
        np.testing.assert_allclose(piece.policy_rewards(arrays.batch)[arrays.batch.mask],
                                   want[arrays.batch.mask], atol=1e-12)
    assert piece._reward_map is None and piece.n_fits == 1  # nothing fitted for the map
    assert not np.allclose(rt, raw)
    with pytest.raises(ValueError, match="reads CAST's Phi_trans output"):
        RedistributionConfig.from_dict({"method": "stas", "reward_map": "transformed"})


def test_reward_map_settings_are_checked() -> None:
    from cast_rllib.connectors import RedistributionConfig

    for options, match in (({"reward_map": "sigmoid"}, "reward_map must be one of"),
                           ({"method": "stas", "reward_map": "r_tilde"}, "has none"),
                           ({"reward_map_episodes": 0}, "reward_map_episodes must be >= 1"),
                           ({"reward_map": "r_tilde", "reward_map_ramp": [5, 2]},
                            r"reward_map_ramp must be \[start, end\]"),
                           ({"reward_map": "r_tilde", "reward_map_ramp": [1, 2, 3]},
                            "reward_map_ramp must be"),
                           ({"method": "stas", "reward_map_ramp": [0, 10]},
                            "which is 'none'"),
                           ({"reward_map": "none", "reward_map_ramp": [0, 10]},
                            "which is 'none'"),
                           ({"reward_map": "r_tilde", "reward_map_ramp": "soon"},
                            "must be a list of integers")):
        with pytest.raises(ValueError, match=match):
            RedistributionConfig.from_dict(options)
    RedistributionConfig.from_dict({"method": "stas", "reward_map": "rank_gauss"})


def test_reward_map_defaults_by_method() -> None:
    """reward_map unset: CAST hands PPO over to Phi_trans's r_tilde over iterations 400-500
    (a ramp set by the user moves it); every other method keeps its own scale; an explicit
    "none" keeps CAST's latent throughout (decision "reward-map")."""
    def resolved(**options):
        cfg = RedistributionConfig.from_dict(options)
        return cfg.reward_map, cfg.reward_map_ramp

    assert resolved() == ("transformed", (400, 500))
    assert resolved(reward_map_ramp=[100, 200]) == ("transformed", (100, 200))
    assert resolved(reward_map="none") == ("none", None)
    assert resolved(reward_map="transformed") == ("transformed", None)
    for method in ("cast_l", "ca_t", "stas", "gt", "episodic"):
        assert resolved(method=method) == ("none", None)
    again = RedistributionConfig.from_dict(RedistributionConfig.from_dict({}).to_dict())
    assert (again.reward_map, again.reward_map_ramp) == ("transformed", (400, 500))


def test_the_default_buffer_keeps_240k_agent_episodes() -> None:
    """buffer_size None: max(10k, 240k / N) episodes, resolved from the first batch's agents
    (decision "buffer-size")."""
    from cast_rllib.connectors.buffer import default_capacity

    assert [default_capacity(n) for n in (3, 6, 15, 30)] == [80_000, 40_000, 16_000, 10_000]
    buffer = TrajectoryBuffer(None)
    assert len(buffer) == 0 and buffer.capacity is None
    empty = TrajectoryBuffer(1)
    empty.load_state_dict(buffer.state_dict())  # saved before its first episode
    assert empty.capacity is None and len(empty) == 0
    batch, _ = synthetic_batch(5, horizon=4, n_agents=3, obs_dim=5, seed=0)
    buffer.add(batch)
    assert buffer.capacity == 80_000 and len(buffer) == 5
    restored = TrajectoryBuffer(1)
    restored.load_state_dict(buffer.state_dict())
    assert restored.capacity == 80_000
    np.testing.assert_array_equal(restored.latest(2).obs, buffer.latest(2).obs)
    assert RewardRedistribution(config={"method": "cast"}).buffer.capacity is None


def test_the_buffer_gives_its_earlier_state_until_it_evicts() -> None:
    """``state_dict(size, horizon)``: the state the buffer had when it held its first
    ``size`` episodes (what a background fit's replay loads), refused once it has evicted."""
    batch, _ = synthetic_batch(12, horizon=4, n_agents=3, obs_dim=5, seed=0)
    longer, _ = synthetic_batch(3, horizon=6, n_agents=3, obs_dim=5, seed=1)
    buffer, then = TrajectoryBuffer(20), TrajectoryBuffer(20)
    buffer.add(batch.select(np.arange(8)))
    then.add(batch.select(np.arange(8)))
    buffer.add(longer)  # the horizon grows from 4 to 6
    past = TrajectoryBuffer(1)
    past.load_state_dict(buffer.state_dict(8, horizon=4))
    for key, value in then.state_dict().items():
        np.testing.assert_array_equal(past.state_dict()[key], value)
    np.testing.assert_array_equal(buffer.episodes(8).obs, longer.obs)
    buffer.add(batch)  # 23 episodes in 20 slots
    assert buffer.evicted == 3 and len(buffer) == 20
    with pytest.raises(ValueError, match="first 8 episodes are not all there"):
        buffer.state_dict(8, horizon=4)
    restored = TrajectoryBuffer(1)
    restored.load_state_dict(buffer.state_dict())
    assert restored.evicted == 3


@pytest.mark.parametrize("method", ["gt", "qmix"])
@pytest.mark.parametrize("threads", [2, None])
def test_a_remote_learner_runs_the_harness_torch_threads(method, threads) -> None:
    """``num_learners=1``: the Learner's own process sets ``torch_threads`` (PPO's and the team
    baselines' Learner); None leaves Ray's default for an actor, its one assigned CPU
    (decision "torch-threads")."""
    import torch

    harness = {"torch_threads": threads}
    if method == "qmix":
        from cast_rllib.algorithms.team import team_config

        config = team_config("qmix", 3, "nonlinear", seed=0, num_learners=1,
                             harness={"num_envs_per_env_runner": 2, **harness})
    else:
        config = tiny_config(method, ppo=harness, num_learners=1)
    algo = config.build_algo()
    try:
        seen = [result.get() for result in algo.learner_group.foreach_learner(
            lambda learner: torch.get_num_threads())]
    finally:
        algo.stop()
    assert seen == [threads or 1]
