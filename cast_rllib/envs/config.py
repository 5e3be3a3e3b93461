"""Configuration of the episodic Predator-Prey task (paper Appendix G.1).

Presets follow the scenario files of the STAS code base the paper was built on:

=====  ======  ===========  ============  =======================================
 N      prey    landmarks    spawn radius  entity sizes (predator/prey/landmark)
=====  ======  ===========  ============  =======================================
 3      1       2            1.0           0.075 / 0.05 / 0.2 (mpe2 defaults)
 6      2       3            1.5           0.075 / 0.05 / 0.2
 15     5       5            1.0           0.02  / 0.01 / 0.1
other  max(1, N // 3)  2     1.0           0.075 / 0.05 / 0.2
=====  ======  ===========  ============  =======================================

Agents spawn uniformly in ``[-radius, radius]^2`` and landmarks in
``[-(radius - 0.1), radius - 0.1]^2`` (for N=3 this is exactly mpe2's ``simple_tag``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Union

import numpy as np

from cast_rllib.configuration import check_keys

ENV_NAME = "cast_predator_prey"  # the env's name in RLlib's / Tune's registry
VARIANTS = ("linear", "nonlinear")
REWARD_MODES = ("episodic", "team", "individual", "transformed")
PREY_POLICIES = ("flee", "random", "still")

PreyPolicy = Union[str, Callable[[np.ndarray], Any]]


@dataclass(frozen=True)
class Preset:
    """Scenario constants that depend on the number of predators."""

    n_prey: int
    n_landmarks: int
    spawn_radius: float
    predator_size: float = 0.075
    prey_size: float = 0.05
    landmark_size: float = 0.2


PRESETS: dict[int, Preset] = {
    3: Preset(n_prey=1, n_landmarks=2, spawn_radius=1.0),
    6: Preset(n_prey=2, n_landmarks=3, spawn_radius=1.5),
    15: Preset(
        n_prey=5, n_landmarks=5, spawn_radius=1.0,
        predator_size=0.02, prey_size=0.01, landmark_size=0.1,
    ),
}


def preset_for(n_predators: int) -> Preset:
    """The preset for ``n_predators`` (documented defaults for N outside {3, 6, 15})."""
    if n_predators in PRESETS:
        return PRESETS[n_predators]
    return Preset(n_prey=max(1, n_predators // 3), n_landmarks=2, spawn_radius=1.0)


@dataclass(frozen=True)
class PredatorPreyConfig:
    """Every constructor keyword of :class:`PredatorPreyEnv` (and RLlib ``env_config`` key).

    Attributes:
        n_predators: number of learning agents (predators), ``>= 1``.
        variant: ``"linear"`` (team reward = sum of individual rewards) or ``"nonlinear"``
            (sum of the transformed individual rewards of Listings 1-3 / Eq. A41).
        reward_mode: what ``step`` returns as reward: ``"episodic"`` (0 until the last step,
            then Q = sum_t R_t to every predator), ``"team"`` (R_t), ``"individual"`` (r_t^i)
            or ``"transformed"`` (the transformed individual reward).
        max_steps: episode length T; the episode *terminates* at T.
        prey_policy: ``"flee"``, ``"random"``, ``"still"`` or a callable
            ``prey_obs [n_prey, prey_obs_dim] -> ints in 0..4``.
        n_prey / n_landmarks: ``None`` = preset.
        seed: seed of the env's random generator (spawn positions, random prey).
        time_feature: append t / T to each predator observation (off: mpe2 layout).
        agent_id_feature: append the predator's one-hot index (length N) to its observation
            (after the time feature), for parameter-shared value methods such as QMIX.
    """

    n_predators: int = 3
    variant: str = "linear"
    reward_mode: str = "episodic"
    max_steps: int = 25
    prey_policy: PreyPolicy = "flee"
    n_prey: int | None = None
    n_landmarks: int | None = None
    seed: int | None = None
    time_feature: bool = False
    agent_id_feature: bool = False

    def __post_init__(self) -> None:
        _check_int("n_predators", self.n_predators, minimum=1)
        _check_choice("variant", self.variant, VARIANTS)
        _check_choice("reward_mode", self.reward_mode, REWARD_MODES)
        _check_int("max_steps", self.max_steps, minimum=1)
        if self.n_prey is not None:
            _check_int("n_prey", self.n_prey, minimum=1)
        if self.n_landmarks is not None:
            _check_int("n_landmarks", self.n_landmarks, minimum=0)
        if self.seed is not None:
            _check_int("seed", self.seed, minimum=0)
        for name in ("time_feature", "agent_id_feature"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if isinstance(self.prey_policy, str):
            _check_choice("prey_policy", self.prey_policy, PREY_POLICIES)
        elif not callable(self.prey_policy):
            raise ValueError(
                f"prey_policy must be one of {PREY_POLICIES} or a callable "
                f"prey_obs -> actions, got {self.prey_policy!r}"
            )

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any] | None) -> "PredatorPreyConfig":
        """Build from a dict (e.g. RLlib's ``env_config``); unknown keys raise ``ValueError``."""
        config = dict(config or {})
        check_keys(cls, config, "Predator-Prey config key")
        return cls(**config)

    @property
    def preset(self) -> Preset:
        return preset_for(self.n_predators)

    @property
    def resolved_n_prey(self) -> int:
        return self.preset.n_prey if self.n_prey is None else self.n_prey

    @property
    def resolved_n_landmarks(self) -> int:
        return self.preset.n_landmarks if self.n_landmarks is None else self.n_landmarks


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
