"""Episodic Predator-Prey (MPE ``simple_tag`` physics) with the paper's team rewards.

``PredatorPreyEnv`` is a plain PettingZoo ``ParallelEnv``; ``register()`` (imports Ray) makes it
available to RLlib as ``"cast_predator_prey"``.
"""

from __future__ import annotations

from typing import Any

from cast_rllib.envs.config import ENV_NAME, PRESETS, PredatorPreyConfig, preset_for
from cast_rllib.envs.mixtures import linear_mixing, mixing_matrix, nonlinear_mixture, transform_a41
from cast_rllib.envs.predator_prey import STATE_KEYS, PredatorPreyEnv

__all__ = [
    "ENV_NAME", "PRESETS", "STATE_KEYS", "PredatorPreyConfig", "PredatorPreyEnv",
    "PredatorPreyMultiAgentEnv", "linear_mixing", "mixing_matrix", "nonlinear_mixture",
    "preset_for", "register", "transform_a41",
]


def register(name: str = ENV_NAME) -> str:
    """Register ``"cast_predator_prey"`` with RLlib/Tune (see :mod:`.registration`)."""
    from cast_rllib.envs.registration import register as _register

    return _register(name)


def __getattr__(name: str) -> Any:
    if name == "PredatorPreyMultiAgentEnv":
        from cast_rllib.envs.registration import PredatorPreyMultiAgentEnv

        return PredatorPreyMultiAgentEnv
    raise AttributeError(name)
