"""``CASTTrainable``: one sweep trial = one ``build_config`` algorithm (PPO + a method, or a
baseline), as a Tune Trainable.

Trial config: ``{"trial": {method, n_predators, variant, seed, sign}, "settings": {ppo,
redistribution, baselines, rllib, env_config, iterations}}``. Each ``step`` is one
``Algorithm.train()`` and reports the flat metric keys, ``env_steps``, the node id (for multi-node
runs) and, for learned decomposers, the causal mask as the ``artifacts/causal_mask`` artifact.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import ray
from ray import tune
from ray.tune.execution.placement_groups import PlacementGroupFactory

from cast_rllib.algorithms.metrics import causal_mask, flat_result
from cast_rllib.algorithms.registry import build_config
from cast_rllib.connectors.config import fit_worker_bundle


def build_trial_config(config: dict[str, Any]):
    trial, settings = config["trial"], config.get("settings", {})
    return build_config(trial["n_predators"], trial["variant"], trial["method"], trial["sign"],
                        trial["seed"], env_config=settings.get("env_config"),
                        ppo=settings.get("ppo"), redistribution=settings.get("redistribution"),
                        baselines=settings.get("baselines"), **settings.get("rllib", {}))


def trial_resources(cpus_per_trial: float) -> Callable[[dict[str, Any]], PlacementGroupFactory]:
    """Per trial: ``cpus_per_trial`` for the trainable, plus a bundle for the background
    reward-model fit of a learned method (``fit_worker_bundle``), so that Ray schedules and
    counts it (a CAST trial takes both CPUs of a 2-CPU machine)."""

    def resources(config: dict[str, Any]) -> PlacementGroupFactory:
        trial, settings = config["trial"], config.get("settings", {})
        bundles = [{"CPU": float(cpus_per_trial)}]
        fit = fit_worker_bundle(trial["method"], settings.get("redistribution"))
        return PlacementGroupFactory(bundles + ([fit] if fit else []))
    return resources


class CASTTrainable(tune.Trainable):
    def setup(self, config: dict[str, Any]) -> None:
        self.algo = build_trial_config(config).build_algo()

    def step(self) -> dict[str, Any]:
        result = flat_result(self.algo.train())
        result.pop("iteration", None)
        result["env_steps"] = result.pop("env_steps") or 0
        result["node_id"] = ray.get_runtime_context().get_node_id()
        result["artifacts/causal_mask"] = causal_mask(self.algo, self.iteration + 1)
        return {k: v for k, v in result.items() if v is not None}

    def save_checkpoint(self, checkpoint_dir: str) -> None:
        self.algo.save_to_path(checkpoint_dir)

    def load_checkpoint(self, checkpoint: str) -> None:
        self.algo.restore_from_path(checkpoint)

    def cleanup(self) -> None:
        self.algo.stop()
