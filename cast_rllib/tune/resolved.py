"""The fully resolved configuration of one training run (a sweep trial or ``cast-rllib
train``): every setting after defaults, built by the code the run trains with.

``resolved_config({"trial": axes, "settings": sections})`` returns::

    run:            method, n_predators, variant, seed, sign, iterations, algorithm
    ppo:            PPOSettings (PPO methods) / the harness keys + train_batch_size (baselines)
    redistribution: RedistributionConfig as the learner connector gets it (PPO methods)
    decomposer:     the learned decomposer's config (CASTConfig / STASConfig), as built
    baseline:       the baseline's settings dataclass (QMIX / COMA / SQDDPG)
    env_config:     PredatorPreyConfig (every env key, seed included)
    rllib:          the AlgorithmConfig overrides, read back from the built config
"""

from __future__ import annotations

import dataclasses
from typing import Any

from cast_rllib.tune.trainable import build_trial_config


def build_decomposer(trial: dict[str, Any], settings: dict[str, Any]):
    """The learned reward model a trial of a learned ``method`` starts with (on the trial's
    Predator-Prey env), as its learner connector builds it; None for other methods."""
    from cast_rllib.algorithms.harness import resolve_env
    from cast_rllib.algorithms.ppo import redistribution_config
    from cast_rllib.connectors.methods import LEARNED
    from cast_rllib.envs import PredatorPreyEnv

    if trial["method"] not in LEARNED:
        return None
    name, env_config = resolve_env(trial["n_predators"], trial["variant"], trial["seed"], None,
                                   settings.get("env_config"))
    env = PredatorPreyEnv(**env_config)
    agent = env.possible_agents[0]
    options = redistribution_config(trial["method"], trial["sign"], trial["seed"],
                                    settings.get("redistribution"), name, env_config).decomposer
    return LEARNED[trial["method"]](env.observation_space(agent).shape[0],
                                    int(env.action_space(agent).n), len(env.possible_agents),
                                    trial["seed"], options)


def resolved_config(config: dict[str, Any]) -> dict[str, Any]:
    """The resolved configuration of the run ``{"trial": axes, "settings": sections}``."""
    from cast_rllib.algorithms.ppo import PPOSettings
    from cast_rllib.algorithms.registry import HARNESS_KEYS
    from cast_rllib.algorithms.team import BASELINES
    from cast_rllib.connectors.learner import STATE_KEY
    from cast_rllib.envs import PredatorPreyConfig

    trial, settings = config["trial"], config.get("settings", {})
    algo_config = build_trial_config(config)
    ppo = dataclasses.asdict(PPOSettings(**(settings.get("ppo") or {})))
    out: dict[str, Any] = {
        "run": {**{k: trial[k] for k in ("method", "n_predators", "variant", "seed", "sign")},
                "iterations": settings.get("iterations"),
                "algorithm": algo_config.algo_class.__name__}}
    if trial["method"] in BASELINES:
        out["ppo"] = {k: v for k, v in ppo.items() if k in (*HARNESS_KEYS, "train_batch_size")}
        out["baseline"] = dataclasses.asdict(algo_config.team_settings)
    else:
        out["ppo"] = ppo
        out["redistribution"] = dict(algo_config.learner_config_dict[STATE_KEY])
        decomposer = build_decomposer(trial, settings)
        if decomposer is not None:
            out["decomposer"] = dataclasses.asdict(decomposer.config)
    out["env_config"] = dataclasses.asdict(PredatorPreyConfig.from_mapping(
        algo_config.env_config))
    out["rllib"] = {k: getattr(algo_config, k) for k in settings.get("rllib") or {}}
    return out
