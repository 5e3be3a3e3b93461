"""A run saved and restored goes on bit for bit as the uninterrupted one: the envs' generators
and the trainer process's RNGs, which RLlib's checkpoints leave out, are in the env runners'
state, a remote Learner's process RNGs in its own (decision "exact-resume")."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from cast_rllib.envs import PredatorPreyEnv
from rllib_helpers import tiny_config

FAST_FIT = {"warmup_episodes": 4, "fit_every": 1, "trans_steps": 3, "inv_steps": 3,
            "fit_batch_size": 16}
KEYS = ("train/episode_return_mean", "eval/episode_return_mean", "eval/catches_per_episode")


def test_env_rng_state_continues_the_episodes_exactly() -> None:
    """``rng_state`` taken between episodes (a random prey's pre-drawn block half used) and
    loaded into a fresh env: both go on with the same episodes."""
    def play(env, episodes: int) -> list[np.ndarray]:
        rng, out = np.random.default_rng(7), []
        for _ in range(episodes):
            obs, _ = env.reset()
            out.append(np.stack(list(obs.values())))
            for _ in range(env.max_steps):
                actions = rng.integers(0, 5, size=len(env.possible_agents)).tolist()
                obs, *_ = env.step(dict(zip(env.possible_agents, actions)))
                out.append(np.stack(list(obs.values())))
        return out

    kw = dict(n_predators=3, variant="nonlinear", prey_policy="random")
    env = PredatorPreyEnv(**kw, seed=5)
    env.reset(seed=5)
    play(env, 3)
    state = env.rng_state()
    twin = PredatorPreyEnv(**kw, seed=99)
    twin.set_rng_state(state)
    np.testing.assert_array_equal(np.stack(play(env, 2)), np.stack(play(twin, 2)))
    other = PredatorPreyEnv(**kw, seed=99)  # without the state: other episodes
    assert not np.array_equal(np.stack(play(other, 1)), np.stack(play(env, 1)))


def test_a_remote_learners_state_carries_its_process_generators() -> None:
    """``add_learner_rng`` / ``load_learner_rng``: with ``num_learners=1`` the state holds the
    process's torch, numpy and Python generators and loading it replays their draws; with
    ``num_learners=0`` (the trainer's process, whose generators the env runner keeps) and for
    a module-only state (a weight sync) it holds none."""
    import random
    from types import SimpleNamespace

    from ray.rllib.core import COMPONENT_RL_MODULE
    from ray.rllib.core.learner.learner import Learner

    from cast_rllib.process_rng import PROCESS_RNG_KEY, add_learner_rng, load_learner_rng

    def learner(num_learners: int):
        fake = SimpleNamespace(config=SimpleNamespace(num_learners=num_learners))
        fake._check_component = lambda *a: Learner._check_component(fake, *a)
        return fake

    def draws():
        return (torch.rand(3).tolist(), np.random.rand(3).tolist(), random.random())

    remote, state = learner(1), {}
    add_learner_rng(remote, state)
    expected = draws()
    load_learner_rng(remote, state)
    assert draws() == expected
    assert draws() != expected
    local, state = learner(0), {}
    add_learner_rng(local, state)
    assert PROCESS_RNG_KEY not in state
    state = {}
    add_learner_rng(remote, state, components=COMPONENT_RL_MODULE)
    assert PROCESS_RNG_KEY not in state


def _config(method: str, prey: str, runners: int = 0, learners: int = 0):
    harness = {"evaluation_interval": 1, "evaluation_episodes": 3, "num_env_runners": runners}
    if method == "qmix":
        from cast_rllib.algorithms.team import team_config

        return team_config("qmix", 3, "nonlinear", seed=3, env_config={"prey_policy": prey},
                           harness={"num_envs_per_env_runner": 2, **harness},
                           settings={"batch_episodes": 4, "learning_starts_episodes": 4,
                                     "updates_per_iteration": 2}, train_batch_size=100,
                           num_learners=learners)
    # 2 epochs: RLlib shuffles the train batch only between epochs (the learner's draws)
    return tiny_config(method, variant="nonlinear", seed=3, env_config={"prey_policy": prey},
                       redistribution=FAST_FIT if method == "cast" else None,
                       ppo={**harness, "num_epochs": 2}, num_learners=learners)


def _train(algo, iterations: int):
    results = [algo.train() for _ in range(iterations)]
    weights = {k: v.detach().clone() for k, v in algo.get_module("shared").state_dict().items()}
    return [[r[k] for k in KEYS] for r in results], weights


def _goes_on_as_the_uninterrupted_run(method: str, prey: str, save, load,
                                      runners: int = 0, learners: int = 0) -> None:
    """4 straight iterations == 2, ``save(algo)``, a fresh algorithm, ``load(algo, saved)``, 2
    more: the same sampled and evaluation returns and the same weights, bit for bit."""
    straight = _config(method, prey, runners, learners).build_algo()
    try:
        expected, weights = _train(straight, 4)
    finally:
        straight.stop()
    first = _config(method, prey, runners, learners).build_algo()
    try:
        head, _ = _train(first, 2)
        saved = save(first)
    finally:
        first.stop()
    assert head == expected[:2]
    resumed = _config(method, prey, runners, learners).build_algo()
    try:
        load(resumed, saved)
        tail, resumed_weights = _train(resumed, 2)
    finally:
        resumed.stop()
    np.testing.assert_equal(tail, expected[2:])
    assert all(torch.equal(weights[k], resumed_weights[k]) for k in weights)


@pytest.mark.parametrize("method, prey", [("gt", "random"), ("cast", "flee"),
                                          ("qmix", "random")])
def test_a_restored_run_goes_on_as_the_uninterrupted_one(tmp_path, method, prey) -> None:
    """From files, as a Tune trial restores (CASTTrainable)."""
    _goes_on_as_the_uninterrupted_run(
        method, prey, lambda algo: algo.save_to_path(str(tmp_path / "ckpt")),
        lambda algo, path: algo.restore_from_path(path))


@pytest.mark.parametrize("method", ["gt", "qmix"])
def test_a_state_set_in_memory_goes_on_as_the_uninterrupted_one(method) -> None:
    """``algo.set_state(other.get_state())`` (no files) goes on as a restore from files: RLlib's
    ``Algorithm.set_state`` hands the evaluation runner the training runner's state (gt's
    evaluation returns differ) and resets the runner's env-step count (QMIX's epsilon)."""
    _goes_on_as_the_uninterrupted_run(method, "random", lambda algo: algo.get_state(),
                                      lambda algo, state: algo.set_state(state))


_REMOTE_SCRIPT = """
import sys
sys.path[:0] = [{tests!r}]
from cast_rllib.ray_session import ensure_ray
from test_resume import _goes_on_as_the_uninterrupted_run
ensure_ray()
for method in {methods!r}:
    _goes_on_as_the_uninterrupted_run(
        method, "random", lambda algo: algo.save_to_path({ckpt!r} + method),
        lambda algo, path: algo.restore_from_path(path), **{actors!r})
    print("EXACT", method, flush=True)
"""


def _restores_exactly_in_a_fresh_process(tmp_path, methods: list[str], **actors: int) -> None:
    """The save / restore round of ``_goes_on_as_the_uninterrupted_run`` for each method in a
    fresh process under the project's own local Ray, as a sweep runs it: its workers get
    ``PYTHONHASHSEED=0`` (decision "hash-seed"; a remote actor is a new process), and this
    process's Ray, whatever an earlier test made of it, stays as it is."""
    import subprocess
    import sys
    from pathlib import Path

    script = _REMOTE_SCRIPT.format(tests=str(Path(__file__).parent), methods=methods,
                                   ckpt=str(tmp_path / "ckpt_"), actors=actors)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONHASHSEED", "RAY_ADDRESS", "RAY_AUTH_MODE", "RAY_AUTH_TOKEN_PATH")}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=900)
    exact = [line.split()[1] for line in done.stdout.splitlines() if line.startswith("EXACT")]
    assert done.returncode == 0 and exact == methods, done.stderr[-3000:]


def test_a_run_with_a_remote_env_runner_restores_exactly(tmp_path) -> None:
    """``num_env_runners=1``: the remote runner (its own actor process) samples, and RLlib's
    checkpoint holds no state of it; the algorithm's state carries its generators (gt, cast,
    QMIX)."""
    _restores_exactly_in_a_fresh_process(tmp_path, ["gt", "cast", "qmix"], runners=1)


def test_a_run_with_a_remote_learner_restores_exactly(tmp_path) -> None:
    """``num_learners=1``: the Learner is its own actor process, which RLlib seeds once, at
    ``build``, and whose generators (PPO's minibatch shuffles) its checkpoint leaves out; the
    Learner's state carries them (``process_rng.add_learner_rng``). The reward connector and
    its background fit run in that process too (cast), QMIX's updates as well."""
    _restores_exactly_in_a_fresh_process(tmp_path, ["gt", "cast", "qmix"], learners=1)

