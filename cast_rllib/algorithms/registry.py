"""One entry point for every ``method`` of the harness: PPO with a reward (re)distribution
(``cast``, ``stas``, ``gt``, ``episodic``, ...) or a team baseline (``qmix``, ``coma``,
``sqddpg``), so ``cast-rllib train``, sweeps and user code build any of them the same way."""

from __future__ import annotations

import dataclasses
from typing import Any

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

from cast_rllib.algorithms.harness import HarnessSettings
from cast_rllib.algorithms.ppo import PPOSettings, cast_ppo_config
from cast_rllib.algorithms.team import BASELINES, team_config
from cast_rllib.configuration import check_keys
from cast_rllib.connectors.methods import all_methods

HARNESS_KEYS = tuple(f.name for f in dataclasses.fields(HarnessSettings))


def experiment_methods() -> tuple[str, ...]:
    """Every method name: the reward-redistribution methods, then the team baselines."""
    return all_methods() + tuple(BASELINES)


def check_baseline_settings(baselines: dict[str, Any] | None) -> None:
    """``{"qmix": {...}, ...}``: known baselines, known setting names (``ValueError`` else)."""
    for method, values in (baselines or {}).items():
        if method not in BASELINES:
            raise ValueError(f"baselines: {method!r} is not one of {sorted(BASELINES)}")
        if not isinstance(values, dict):
            raise ValueError(f"baselines.{method} must be a mapping, got {values!r}")
        settings_class = BASELINES[method].settings_class
        check_keys(settings_class, values, f"baselines.{method} setting")
        settings_class(**values)


def build_config(n_predators: int = 3, variant: str = "nonlinear", method: str = "cast",
                 sign: int = 1, seed: int = 0, *, env_config: dict[str, Any] | None = None,
                 ppo: dict[str, Any] | None = None, redistribution: dict[str, Any] | None = None,
                 baselines: dict[str, Any] | None = None, **overrides: Any) -> AlgorithmConfig:
    """The config of ``method`` on Predator-Prey.

    For the team baselines, ``ppo``'s sampling/evaluation keys (:class:`HarnessSettings`) and
    ``train_batch_size`` apply too (same env steps per iteration, same evaluation); its other
    keys and ``redistribution`` are PPO's only. ``baselines[method]`` overrides the
    baseline's settings dataclass. ``sign`` must be +1 for them (no learned reward to flip).
    """
    if method not in BASELINES:
        return cast_ppo_config(n_predators, variant, method, sign, seed, env_config=env_config,
                               ppo=ppo, redistribution=redistribution, **overrides)
    if sign != 1:
        raise ValueError(f"sign={sign}: {method} learns from the env's reward; the sign "
                         "applies to learned reward decompositions only")
    ppo = dict(ppo or {})
    check_keys(PPOSettings, ppo, "PPO setting")
    check_baseline_settings(baselines)
    return team_config(method, n_predators, variant, seed, env_config=env_config,
                       harness={k: v for k, v in ppo.items() if k in HARNESS_KEYS},
                       settings=(baselines or {}).get(method),
                       train_batch_size=ppo.get("train_batch_size",
                                                PPOSettings.train_batch_size), **overrides)
