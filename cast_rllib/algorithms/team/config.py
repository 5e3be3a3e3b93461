"""``team_config``: a ready-to-build config of a team baseline in the same harness as PPO."""

from __future__ import annotations

from typing import Any

from cast_rllib.algorithms.harness import (HarnessSettings, apply_harness, apply_overrides,
                                          env_agent_count, resolve_env)
from cast_rllib.algorithms.team.base import TeamAlgorithmConfig
from cast_rllib.algorithms.team.coma import COMAConfig
from cast_rllib.algorithms.team.qmix import QMIXConfig
from cast_rllib.algorithms.team.sqddpg import SQDDPGConfig
from cast_rllib.configuration import check_keys

BASELINES: dict[str, type[TeamAlgorithmConfig]] = {"qmix": QMIXConfig, "coma": COMAConfig,
                                                   "sqddpg": SQDDPGConfig}


def team_config(method: str, n_predators: int = 3, variant: str = "nonlinear", seed: int = 0,
                *, env: str | None = None, env_config: dict[str, Any] | None = None,
                harness: HarnessSettings | dict[str, Any] | None = None,
                settings: dict[str, Any] | None = None, train_batch_size: int = 2000,
                **overrides: Any) -> TeamAlgorithmConfig:
    """A ``QMIXConfig`` / ``COMAConfig`` / ``SQDDPGConfig`` on episodic Predator-Prey (or ``env``).

    Args:
        method: ``qmix``, ``coma`` or ``sqddpg``.
        n_predators, variant: Predator-Prey settings (ignored when ``env`` is given). The
            predators see their one-hot index (``agent_id_feature``), as in QMIX/COMA.
        seed: reaches the env, torch/RLlib and the replay sampling.
        env, env_config: another registered multi-agent env (fixed team, discrete actions).
        harness: :class:`HarnessSettings` overrides (envs per runner, evaluation).
        settings: the algorithm's settings-dataclass overrides (e.g. ``{"lr": 1e-3}``).
        train_batch_size: env steps sampled per iteration (paper I.4: 2000).
        **overrides: top-level ``AlgorithmConfig`` attributes.
    """
    if method not in BASELINES:
        raise ValueError(f"team baseline must be one of {sorted(BASELINES)}, got {method!r}")
    if harness is None or isinstance(harness, HarnessSettings):
        harness = harness or HarnessSettings()
    else:
        check_keys(HarnessSettings, harness, "harness setting")
        harness = HarnessSettings(**harness)
    env, env_config = resolve_env(n_predators, variant, seed, env, env_config,
                                  defaults={"agent_id_feature": True})
    config = BASELINES[method]()
    config.team(**(settings or {}))
    config.team(n_agents=env_agent_count(env, env_config))
    apply_harness(config, env, env_config, seed, harness, train_batch_size)
    return apply_overrides(config, overrides)
