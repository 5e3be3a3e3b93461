"""End-to-end PPO training with reward redistribution, checkpoints and reuse on another env."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from ray.rllib.algorithms.algorithm import Algorithm

from cast_rllib.algorithms.metrics import DECOMPOSITION_KEYS
from cast_rllib.connectors.episodes import episodes_to_arrays
from episodic_spread import register as register_spread
from rllib_helpers import tiny_config

FLAT_KEYS = (["eval/episode_return_mean", "eval/episode_return_std", "eval/catches_per_episode",
              "train/episode_return_mean", "perf/env_steps_per_second"]
             + ["decomposition/" + k for k in DECOMPOSITION_KEYS])
FAST_FIT = {"warmup_episodes": 8, "fit_every": 1, "trans_steps": 5, "inv_steps": 5,
            "fit_batch_size": 32}


def _connector(algo):
    return algo.learner_group._learner.reward_redistribution


def test_cast_trains_reports_metrics_and_restores_exactly(tmp_path) -> None:
    config = tiny_config("cast", variant="nonlinear", seed=1, redistribution=FAST_FIT,
                         ppo={"evaluation_interval": 1, "evaluation_episodes": 4})
    algo = config.build_algo()
    try:
        for _ in range(3):
            result = algo.train()
        for key in FLAT_KEYS:
            assert key in result, key
            # no held-out split in fits of < 20 episodes; no catch in a tiny iteration maybe
            if key not in ("decomposition/val_r2_trans", "decomposition/catch_attribution",
                           "decomposition/catch_credit_z", "decomposition/catch_share"):
                assert math.isfinite(result[key]), (key, result[key])
        # fit_every 1: background fits started at iterations 1, 2 (swapped in at 2, 3) and 3
        # (still pending when the checkpoint is taken)
        assert _connector(algo).n_fits == 2 and _connector(algo)._swap_at == 4
        sampled = algo.env_runner.sample(num_episodes=4, random_actions=True)
        probe = episodes_to_arrays(sampled).batch
        before = _connector(algo).decomposer.redistribute(probe)
        path = algo.save_to_path(str(tmp_path / "ckpt"))
    finally:
        algo.stop()
    restored = Algorithm.from_checkpoint(path)
    try:
        conn = _connector(restored)
        assert (conn.iteration, conn.n_fits, len(conn.buffer), conn._swap_at) == (3, 2, 24, 4)
        np.testing.assert_array_equal(conn.decomposer.redistribute(probe), before)
        result = restored.train()
        assert conn.iteration == 4 and conn.n_fits == 3  # the pending fit was swapped in
        assert math.isfinite(result["decomposition/spearman_individual"])
    finally:
        restored.stop()


_TOP_LEVEL_SCRIPT = """
from cast_rllib.algorithms import cast_ppo_config

config = cast_ppo_config(n_predators=3, method="cast", ppo={ppo!r}, redistribution={red!r})
algo = config.build_algo()
for _ in range(3):
    result = algo.train()
print("fits", algo.learner_group._learner.reward_redistribution.n_fits, flush=True)
algo.stop()
"""


def test_background_fit_from_a_top_level_script(tmp_path) -> None:
    """The library snippet (docs/library.md) pasted into a file without an ``if __name__ ==
    "__main__":`` guard trains through background fits (the fit worker never re-imports the
    script)."""
    from rllib_helpers import TINY_PPO

    script = tmp_path / "user_script.py"
    script.write_text(_TOP_LEVEL_SCRIPT.format(ppo=TINY_PPO, red=FAST_FIT))
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    assert "fits 2" in done.stdout  # swapped in at iterations 2 and 3


def test_cast_ppo_config_reuse_on_another_env() -> None:
    name = register_spread()
    config = tiny_config("cast", env=name, env_config={"N": 3, "max_cycles": 25},
                         redistribution=FAST_FIT)
    algo = config.build_algo()
    try:
        for _ in range(2):
            result = algo.train()
        conn = _connector(algo)
        assert conn.n_fits == 1 and conn._pending is not None  # second fit in the background
        assert conn.decomposer.config.obs_dim == 18
        assert math.isfinite(result["decomposition/loss_trans"])
        assert math.isfinite(result["train/episode_return_mean"])
        # no ground truth in this env's infos: the recovery metric is absent, not invented
        assert math.isnan(result["decomposition/spearman_individual"])
    finally:
        algo.stop()


@pytest.mark.parametrize("method", ["gt_team", "episodic", "cast_l"])
def test_other_methods_train(method) -> None:
    algo = tiny_config(method, redistribution=FAST_FIT).build_algo()
    try:
        result = algo.train()
        assert math.isfinite(result["train/episode_return_mean"])
        if method == "episodic":
            assert _connector(algo).decomposer is None
    finally:
        algo.stop()
