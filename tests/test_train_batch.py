"""The one-pass train batch equals RLlib's seven-piece one, and PPO trains the same on it."""

from __future__ import annotations

import numpy as np
import torch
from ray.rllib.connectors.connector_v2 import ConnectorV2

from rllib_helpers import run_learner_pipeline, tiny_config

SYNC_FIT = {"warmup_episodes": 8, "trans_steps": 3, "inv_steps": 3, "fit_every": 1,
            "async_fit": False, "decomposer": {"inv_restarts": 1}}
PPO = {"num_envs_per_env_runner": 8, "train_batch_size": 200, "minibatch_size": 100,
       "num_epochs": 2}


def _run(bulk: bool, method: str, n_predators: int):
    config = tiny_config(method, n_predators=n_predators, variant="nonlinear", ppo=PPO,
                         redistribution=SYNC_FIT)
    config.learner_config_dict["bulk_train_batch"] = bulk
    algo = config.build_algo()
    try:
        learner = algo.learner_group._learner
        names = [type(c).__name__ for c in learner._learner_connector.connectors]
        batch = run_learner_pipeline(algo, algo.env_runner.sample())["shared"]
        results = [algo.train() for _ in range(3)]
        weights = {k: v.detach().clone()
                   for k, v in algo.get_module("shared").state_dict().items()}
        return names, batch, results, weights
    finally:
        algo.stop()


def test_bulk_train_batch_equals_stock_pipeline() -> None:
    for method, n in (("cast", 3), ("gt", 6)):
        stock, bulk = _run(False, method, n), _run(True, method, n)
        assert "AddOneTsToEpisodesAndTruncate" in stock[0]
        assert bulk[0] == ["RewardRedistribution", "CompleteEpisodesToTrainBatch",
                           "NumpyToTensor", "GeneralAdvantageEstimationFromLengths"]
        assert stock[1].keys() == bulk[1].keys()
        assert {"advantages", "value_targets", "loss_mask", "obs", "rewards"} <= set(bulk[1])
        for key, value in stock[1].items():
            assert value.dtype == bulk[1][key].dtype and torch.equal(value, bulk[1][key]), key
        for ra, rb in zip(stock[2], bulk[2]):
            np.testing.assert_equal(ra["learners"]["shared"]["policy_loss"],
                                    rb["learners"]["shared"]["policy_loss"])
            np.testing.assert_equal(ra["decomposition/spearman_individual"],
                                    rb["decomposition/spearman_individual"])
        assert all(torch.equal(stock[3][k], bulk[3][k]) for k in stock[3])


class _Identity(ConnectorV2):
    def __call__(self, *, batch, **kwargs):
        return batch


def test_user_learner_connector_keeps_stock_pieces() -> None:
    config = tiny_config("gt").learners(learner_connector=lambda *a, **k: _Identity())
    algo = config.build_algo()
    try:
        pipeline = algo.learner_group._learner._learner_connector
        names = [type(c).__name__ for c in pipeline.connectors]
        assert "CompleteEpisodesToTrainBatch" not in names and "_Identity" in names
        assert names.index("RewardRedistribution") + 1 == \
            names.index("AddOneTsToEpisodesAndTruncate")
        assert np.isfinite(algo.train()["train/episode_return_mean"])
    finally:
        algo.stop()
