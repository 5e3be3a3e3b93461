"""The batched sampling path gives exactly the episodes, metrics and training of RLlib's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cast_rllib.envs import PredatorPreyEnv
from cast_rllib.envs.batched import PredatorPreyBatch
from episodic_spread import register as register_spread
from rllib_helpers import tiny_config

ENVS = 8
# 8 envs per runner, 8 episodes per iteration, 10 evaluation episodes (two rounds of 8: the
# second round continues the sub-envs' generators and only two of its episodes are kept).
SMALL = {"num_envs_per_env_runner": ENVS, "train_batch_size": 25 * ENVS, "minibatch_size": 100,
         "num_epochs": 2, "evaluation_interval": 1, "evaluation_episodes": 10}


@pytest.mark.parametrize("n_predators, variant, prey, mode", [
    (3, "nonlinear", "flee", "episodic"), (6, "linear", "random", "individual"),
    (15, "nonlinear", "random", "team")])
def test_batch_env_matches_single_envs(n_predators, variant, prey, mode) -> None:
    kw = dict(n_predators=n_predators, variant=variant, prey_policy=prey, reward_mode=mode,
              time_feature=True, agent_id_feature=n_predators == 3)
    singles = [PredatorPreyEnv(**kw, seed=i) for i in range(4)]
    batch = PredatorPreyBatch([PredatorPreyEnv(**kw, seed=i) for i in range(4)])
    rng = np.random.default_rng(0)
    for episode in range(2):
        seeds = [10 + i for i in range(4)] if episode == 0 else None  # reseed, then continue
        obs = batch.reset(seeds)
        for i, env in enumerate(singles):
            first, _ = env.reset(seed=None if seeds is None else seeds[i])
            assert np.array_equal(obs[i], np.stack(list(first.values())))
        for _ in range(env.max_steps):
            actions = rng.integers(0, 5, size=(4, n_predators))
            step = batch.step(actions)
            for i, env in enumerate(singles):
                o, r, term, _, info = env.step(dict(zip(env.possible_agents, actions[i].tolist())))
                assert np.array_equal(step.obs[i], np.stack(list(o.values())))
                assert step.rewards[i].tolist() == list(r.values())
                assert step.individual[i].tolist() == [x["individual_reward"]
                                                       for x in info.values()]
                assert step.transformed[i].tolist() == [x["transformed_reward"]
                                                        for x in info.values()]
                assert all(x["team_reward"] == step.team[i] for x in info.values())
                assert step.catches[i].tolist() == [x["catches"] for x in info.values()]
                assert step.done == term[env.possible_agents[0]]
    with pytest.raises(RuntimeError, match="reset"):
        batch.step(actions)


def test_row_order_is_rllibs_for_any_agent_names() -> None:
    """The forward pass batches agents in the order RLlib's env-to-module pipeline iterates
    them (a set, whose order depends on the names' hashes): checked on many name sets."""
    from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

    from cast_rllib.algorithms.batched_env_runner import _RowLayout

    for n in range(1, 41):
        for prefix in ("predator_", "agent", "a"):
            ids = [f"{prefix}{i}" for i in range(n)]
            episode = MultiAgentEpisode()
            episode.add_env_reset(observations={a: np.zeros(2) for a in ids},
                                  infos={a: {} for a in ids})
            layout = _RowLayout(ids, [episode])
            expected = [ids.index(a) for a in episode.get_agents_that_stepped()]
            assert layout.by_module[next(iter(layout.by_module))].tolist() == expected


def _equal(x, y) -> bool:
    """Deep equality of episode data: same types, dtypes, shapes and values."""
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        return (type(x) is type(y) and x.dtype == y.dtype and x.shape == y.shape
                and np.array_equal(x, y))
    if isinstance(x, dict):
        return isinstance(y, dict) and x.keys() == y.keys() and all(_equal(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)):
        return len(x) == len(y) and all(_equal(u, v) for u, v in zip(x, y))
    return type(x) is type(y) and x == y


def _assert_same_episode(a, b) -> None:
    assert (a.env_t, a.env_t_started, a.is_terminated, a.is_truncated) == \
        (b.env_t, b.env_t_started, b.is_terminated, b.is_truncated)
    assert list(a.agent_episodes) == list(b.agent_episodes)
    assert dict(a.agent_t_started) == dict(b.agent_t_started)
    assert a._agent_to_module_mapping == b._agent_to_module_mapping
    assert a.get_return() == b.get_return()
    for aid, sa in a.agent_episodes.items():
        sb = b.agent_episodes[aid]
        assert a.env_t_to_agent_t[aid].data == b.env_t_to_agent_t[aid].data
        for name in ("observations", "actions", "rewards", "infos"):
            ba, bb = getattr(sa, name), getattr(sb, name)
            assert _equal(ba.data, bb.data), (aid, name)
            assert (ba.lookback, ba.finalized, ba.space) == (bb.lookback, bb.finalized, bb.space)
        assert sa.extra_model_outputs.keys() == sb.extra_model_outputs.keys()
        for key, buf in sa.extra_model_outputs.items():
            assert _equal(buf.data, sb.extra_model_outputs[key].data), (aid, key)
            assert buf.finalized == sb.extra_model_outputs[key].finalized
        assert (sa.t, sa.t_started, sa.is_terminated, sa.agent_id, sa.module_id) == \
            (sb.t, sb.t_started, sb.is_terminated, sb.agent_id, sb.module_id)
        assert sa.multi_agent_episode_id == a.id_ and sb.multi_agent_episode_id == b.id_


METRICS = ("train/episode_return_mean", "eval/episode_return_mean", "eval/catches_per_episode",
           "decomposition/spearman_individual")


def _run(batched: bool, n_predators: int, method: str, reseed: bool = False):
    algo = tiny_config(method, n_predators=n_predators, variant="nonlinear",
                       ppo={**SMALL, "batched_sampling": batched,
                            "reseed_every_sample": reseed}).build_algo()
    return _sample_and_train(algo, batched)


def _sample_and_train(algo, batched: bool, stateful: bool = False):
    """Two samples, two training iterations and the trained weights of ``algo`` (stopped)."""
    try:
        assert getattr(algo.env_runner, "batched", False) is batched
        assert algo.get_module("shared").is_stateful() is stateful
        samples = [algo.env_runner.sample() for _ in range(2)]
        results = [algo.train() for _ in range(2)]
        weights = {k: v.detach().clone()
                   for k, v in algo.get_module("shared").state_dict().items()}
        return samples, results, weights
    finally:
        algo.stop()


@pytest.mark.parametrize("n_predators, method, reseed", [(3, "gt", False), (3, "gt", True),
                                                         (15, "episodic", False)])
def test_batched_runner_reproduces_rllib_runner(n_predators, method, reseed) -> None:
    """Same seed: the stock MultiAgentEnvRunner and the batched runner sample the same
    episodes (every field), report the same metrics and train the same weights, with either
    seeding (decision "env-seeding")."""
    stock = _run(False, n_predators, method, reseed)
    batched = _run(True, n_predators, method, reseed)
    for calls_a, calls_b in zip(stock[0], batched[0]):
        assert len(calls_a) == len(calls_b) == ENVS
        for a, b in zip(calls_a, calls_b):
            _assert_same_episode(a, b)
    # RLlib 2.61 reseeds every sub-env at each complete-episodes sample(), so both calls
    # replay the same initial states; by default the second call continues the generators
    for run in (stock, batched):
        starts = [np.stack([e.get_observations(0)["predator_0"] for e in call])
                  for call in run[0]]
        assert np.array_equal(starts[0], starts[1]) is reseed
        assert len({row.tobytes() for row in starts[1]}) == ENVS  # every sub-env its own
    for ra, rb in zip(stock[1], batched[1]):
        for key in METRICS:
            np.testing.assert_equal(ra[key], rb[key])
        for key in ("num_env_steps_sampled", "num_episodes", "episode_return_mean"):
            assert ra["env_runners"][key] == rb["env_runners"][key], key
        assert ra["evaluation"]["env_runners"]["num_episodes"] == \
            rb["evaluation"]["env_runners"]["num_episodes"]
    assert all(torch.equal(stock[2][k], batched[2][k]) for k in stock[2])


def _run_team(batched: bool, method: str, settings: dict):
    from cast_rllib.algorithms.team import team_config

    harness = {"num_envs_per_env_runner": ENVS, "evaluation_interval": 1,
               "evaluation_episodes": 10, "batched_sampling": batched}
    algo = team_config(method, 3, "nonlinear", seed=0, harness=harness, settings=settings,
                       train_batch_size=25 * ENVS).build_algo()
    return _sample_and_train(algo, batched, stateful=True)


@pytest.mark.parametrize("method, settings, state_keys", [
    ("qmix", {}, {"h", "a"}),  # QMIX's defaults: GRU agent with the last action as input
    ("qmix", {"rnn": False}, {"a"}),  # MLP agent, stateful through the last action only
    ("coma", {"rnn": True}, {"h"}),
    ("sqddpg", {"rnn": True, "batch_episodes": 4, "learning_starts_episodes": 4}, {"h"})])
def test_batched_runner_reproduces_rllib_runner_with_module_state(method, settings,
                                                                  state_keys) -> None:
    """Stateful (recurrent) modules: the batched runner carries the module state as RLlib's
    pipeline does, so both runners sample the same episodes -- the stored ``STATE_OUT`` of
    every step included -- and train the same weights."""
    from ray.rllib.core.columns import Columns

    small = {"batch_episodes": 8, "learning_starts_episodes": 8, "updates_per_iteration": 2}
    settings = {**(small if method == "qmix" else {"updates_per_iteration": 2}), **settings}
    if method == "sqddpg":  # one actor update and one target update within the 2 updates
        settings.update(actor_update_every=1, target_update_updates=1)
    stock, batched = _run_team(False, method, settings), _run_team(True, method, settings)
    for calls_a, calls_b in zip(stock[0], batched[0]):
        assert len(calls_a) == len(calls_b) == ENVS
        for a, b in zip(calls_a, calls_b):
            _assert_same_episode(a, b)
            for sa in b.agent_episodes.values():
                state = sa.extra_model_outputs[Columns.STATE_OUT].data
                assert set(state) == state_keys
                assert all(v.shape[0] == len(sa) for v in state.values())
    # the states really evolve (a GRU's hidden state, the one-hot last action)
    state = batched[0][0][0].agent_episodes["predator_0"].extra_model_outputs[
        Columns.STATE_OUT].data
    assert all(not np.array_equal(v[0], v[-1]) for v in state.values())
    for ra, rb in zip(stock[1], batched[1]):
        for key in ("train/episode_return_mean", "eval/episode_return_mean",
                    "eval/catches_per_episode"):
            np.testing.assert_equal(ra[key], rb[key])
        for key in ("num_env_steps_sampled", "num_episodes", "episode_return_mean"):
            assert ra["env_runners"][key] == rb["env_runners"][key], key
    assert all(torch.equal(stock[2][k], batched[2][k]) for k in stock[2])


class _Module:
    def __init__(self, state: dict | None) -> None:
        self.state = state

    def is_stateful(self) -> bool:
        return self.state is not None

    def get_initial_state(self) -> dict:
        return self.state


def test_module_states_batch_only_when_every_row_fits_one_array() -> None:
    """All stateless, or all stateful with one state structure: batched; a mix of stateful
    and stateless modules, or states of other shapes or dtypes: RLlib's stock path."""
    from cast_rllib.algorithms.batched_env_runner import _states_batchable

    gru = {"h": np.zeros(64, np.float32)}
    assert _states_batchable([_Module(None), _Module(None)])
    assert _states_batchable([_Module(gru), _Module({"h": np.ones(64, np.float32)})])
    assert not _states_batchable([_Module(gru), _Module(None)])
    assert not _states_batchable([_Module(gru), _Module({"h": np.zeros(32, np.float32)})])
    assert not _states_batchable([_Module(gru), _Module({"h": np.zeros(64, np.int64)})])
    assert not _states_batchable([_Module(gru), _Module({**gru, "a": np.zeros(5)})])


def test_stock_path_where_not_batchable() -> None:
    """Another env, or a prey the batch cannot move, runs RLlib's own sampling."""
    name = register_spread()
    for config in (tiny_config("episodic", env=name, env_config={"N": 3, "max_cycles": 25}),
                   tiny_config("episodic", env_config={"prey_policy": "still"})):
        algo = config.build_algo()
        try:
            expected = config.env_config.get("prey_policy") == "still"
            assert algo.env_runner.batched is expected
            episodes = algo.env_runner.sample()
            assert all(ep.is_done and len(ep) == 25 for ep in episodes)
        finally:
            algo.stop()
    # a callable prey: not batchable
    cfg = tiny_config("episodic", env_config={"prey_policy": lambda obs: np.zeros(len(obs), int)})
    algo = cfg.build_algo()
    try:
        assert algo.env_runner.batched is False
        assert len(algo.train()["env_runners"]) > 0
    finally:
        algo.stop()
