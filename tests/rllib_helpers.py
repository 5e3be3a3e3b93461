"""Small RLlib helpers shared by tests: tiny configs, running the learner pipeline by hand."""

from __future__ import annotations

import numpy as np

from cast_rllib.algorithms import cast_ppo_config

TINY_PPO = {"train_batch_size": 200, "minibatch_size": 100, "num_epochs": 1,
            "evaluation_interval": 0, "num_envs_per_env_runner": 2}


def tiny_config(method: str, **kwargs):
    ppo = {**TINY_PPO, **kwargs.pop("ppo", {})}
    return cast_ppo_config(kwargs.pop("n_predators", 3), kwargs.pop("variant", "linear"), method,
                           ppo=ppo, **kwargs)


def run_learner_pipeline(algo, episodes):
    """The learner connector pipeline (custom piece, AddOneTs, ..., GAE) on ``episodes``."""
    learner = algo.learner_group._learner
    return learner._learner_connector(rl_module=learner.module, batch={}, episodes=episodes,
                                      shared_data={}, metrics=learner.metrics)


def blocks(batch, module: str = "shared"):
    """Split the module batch into per-(episode, agent) row blocks (ending at the artificial
    bootstrap row, where loss_mask is False)."""
    cols = {k: np.asarray(batch[module][k]) for k in ("rewards", "value_targets", "loss_mask")}
    ends = np.flatnonzero(~cols["loss_mask"].astype(bool))
    out, start = [], 0
    for end in ends:
        out.append({k: v[start:end + 1] for k, v in cols.items()})
        start = end + 1
    return out
