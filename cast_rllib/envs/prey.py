"""Scripted prey policies (the paper used a pretrained prey that is not published).

``flee`` (default) is deterministic: each prey sums the vectors pointing away from the
predators within ``FLEE_RADIUS``, weighted by ``1 / d^2 - 1 / FLEE_RADIUS^2`` (times the
away vector: strongest for the nearest), and adds an inward pull of
``INWARD_GAIN`` times its excess beyond ``BORDER`` on each axis; it then takes the discrete
action (0..4) whose direction has the largest dot product with that vector (no-op if the
vector is zero). ``random`` draws uniform actions from the env's generator; ``still`` always
takes the no-op. A user callable gets mpe2 good-agent observations ``[n_prey, prey_obs_dim]``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from cast_rllib.envs.physics import ACTION_DIRECTIONS, N_ACTIONS, World

FLEE_RADIUS = 1.0
BORDER = 0.8
INWARD_GAIN = 20.0


_INV_RADIUS_SQ = np.array(1.0 / FLEE_RADIUS**2)
_EPS = np.array(1e-12)
_BORDER = np.array(BORDER)
_NEG_BORDER = np.array(-BORDER)
_GAIN = np.array(INWARD_GAIN)
_ZERO = np.array(0.0)
_DIRECTIONS_T = np.ascontiguousarray(ACTION_DIRECTIONS.T)


def flee_actions(world: World) -> np.ndarray:
    """Deterministic escape action for every prey (see module docstring), ``[..., n_prey]``
    (a batched world gives one row per world)."""
    n = world.spec.n_predators
    weight = np.add(world.dist_sq[..., :n, n:], _EPS)  # [..., predator, prey]
    np.reciprocal(weight, out=weight)
    weight -= _INV_RADIUS_SQ  # 1/d^2 - 1/R^2, cut at 0: continuous, zero beyond R
    np.maximum(weight, _ZERO, out=weight)
    desire = (world.delta[..., :n, n:, :] * weight[..., None]).sum(axis=-3)  # [..., prey, 2]
    prey_pos = world.pos[..., n:, :]
    beyond = prey_pos - np.minimum(np.maximum(prey_pos, _NEG_BORDER), _BORDER)
    beyond *= _GAIN
    desire -= beyond
    # The directions are 0/+-1, so these dot products are exact in any summation order.
    return (desire @ _DIRECTIONS_T).argmax(axis=-1)


def still_actions(world: World) -> np.ndarray:
    return np.zeros(world.pos.shape[:-2] + (world.spec.n_prey,), dtype=np.int64)


def validate_prey_actions(actions: Any, n_prey: int) -> np.ndarray:
    """Check a user prey policy's output: ``n_prey`` integers in ``0..4``."""
    arr = np.asarray(actions)
    if arr.shape != (n_prey,) or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(
            f"prey_policy must return {n_prey} integer actions, got {arr!r} (shape {arr.shape})"
        )
    if arr.min(initial=0) < 0 or arr.max(initial=0) >= N_ACTIONS:
        raise ValueError(f"prey_policy actions must lie in 0..{N_ACTIONS - 1}, got {arr!r}")
    return arr.astype(np.int64)


class RandomPrey:
    """Uniform random prey actions drawn in blocks from the env's generator (one draw per
    ``BLOCK`` steps instead of one per step: ``Generator.integers`` costs more than a step)."""

    BLOCK = 1024

    def __init__(self, rng_getter: Callable[[], np.random.Generator]) -> None:
        self._rng_getter = rng_getter
        self._rng: np.random.Generator | None = None
        self._block = np.zeros((0, 0), dtype=np.int64)
        self._next = 0

    def __call__(self, world: World) -> np.ndarray:
        rng = self._rng_getter()
        if rng is not self._rng or self._next >= len(self._block):
            self._rng = rng  # reseeded env -> a fresh block from the new generator
            self._block = rng.integers(0, N_ACTIONS, size=(self.BLOCK, world.spec.n_prey))
            self._next = 0
        self._next += 1
        return self._block[self._next - 1]

    def state(self, rng: np.random.Generator) -> tuple[np.ndarray, int, bool]:
        """The pre-drawn block, how much of it is used, and whether it came from ``rng`` (the
        env's current generator): what ``load_state`` needs to go on exactly."""
        return self._block.copy(), self._next, self._rng is rng

    def load_state(self, state: tuple[np.ndarray, int, bool], rng: np.random.Generator) -> None:
        """Continue from ``state`` with ``rng`` as the env's generator; a block from another
        generator is replaced at the next call, as it would have been."""
        block, used, current = state
        self._rng = rng if current else None
        self._block, self._next = np.array(block), int(used)


def make_prey_policy(
    spec: str | Callable[[np.ndarray], Any], rng_getter: Callable[[], np.random.Generator]
) -> Callable[[World], np.ndarray]:
    """A function ``world -> prey actions`` for a preset name or a user callable."""
    if spec == "flee":
        return flee_actions
    if spec == "still":
        return still_actions
    if spec == "random":
        return RandomPrey(rng_getter)
    user: Callable[[np.ndarray], Any] = spec  # type: ignore[assignment]
    return lambda world: validate_prey_actions(user(world.prey_observations()), world.spec.n_prey)
