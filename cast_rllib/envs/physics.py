"""Array-based MPE ``simple_tag`` physics: all entities at once, no Python loops in ``step``.

The arithmetic reproduces mpe2 1.1.1 (``mpe2/_mpe_utils/core.py``) operation by operation, so
trajectories agree with mpe2 bit for bit (the tests check 1e-9):

* action force: discrete action -> unit direction times ``accel`` (3.0 predators, 4.0 prey);
* contact force between every pair of colliding entities,
  ``contact_force * delta / dist * softplus(-(dist - dist_min) / margin) * margin``, summed in
  mpe2's order (own action force first, then the other entities by index);
* semi-implicit Euler: ``pos += vel * dt``; ``vel *= 1 - damping``; ``vel += force / m * dt``
  (m = 1); speeds above ``max_speed`` are rescaled to it.

Entity order equals mpe2's ``world.entities``: predators (mpe2 ``adversary_*``), prey (mpe2
``agent_*``), then landmarks (static). Implementation: one float64 buffer holds
``[agent pos | landmark pos | agent vel | constants]`` rows, so observations are a single
gather-and-subtract, and the pairwise geometry (``delta``, ``dist``) is computed once per step,
after integration, and shared by the rewards, the scripted prey and the next step's forces.

``World(spec, batch=B)`` holds ``B`` independent worlds in one state (every array gets a
leading axis of length ``B``): the same operations on larger arrays, so each world of a batch
follows exactly the trajectory a single ``World`` would (tested bit for bit). Reductions run over
entity axes that are never the last one, which numpy accumulates sequentially either way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DT = 0.1
DAMPING = 0.25
CONTACT_FORCE = 1e2
CONTACT_MARGIN = 1e-3
PREDATOR_ACCEL, PREY_ACCEL = 3.0, 4.0
PREDATOR_MAX_SPEED, PREY_MAX_SPEED = 1.0, 1.3
N_ACTIONS = 5

# The same constants as 0-d arrays: numpy ufuncs take them ~40% faster than Python floats.
_DT = np.array(DT)
_VEL_DECAY = np.array(1 - DAMPING)
_CONTACT_FORCE = np.array(CONTACT_FORCE)
_CONTACT_MARGIN = np.array(CONTACT_MARGIN)
_ZERO = np.array(0.0)

# mpe2 discrete actions: 0 no-op, 1 -x, 2 +x, 3 -y, 4 +y.
ACTION_DIRECTIONS = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])


@dataclass(frozen=True)
class WorldSpec:
    """Static description of a world: counts and per-entity sizes."""

    n_predators: int
    n_prey: int
    n_landmarks: int
    predator_size: float
    prey_size: float
    landmark_size: float

    @property
    def n_agents(self) -> int:
        return self.n_predators + self.n_prey

    @property
    def n_entities(self) -> int:
        return self.n_agents + self.n_landmarks

    @property
    def predator_obs_dim(self) -> int:
        return 4 + 2 * self.n_landmarks + 2 * (self.n_agents - 1) + 2 * self.n_prey

    def predator_obs_labels(self) -> list[str]:
        """Names of the predator observation dims (mpe2 adversary layout)."""
        labels = ["vel x", "vel y", "pos x", "pos y"]
        labels += [f"L{j} {c}" for j in range(self.n_landmarks) for c in "xy"]
        labels += [f"P{j} {c}" for j in range(self.n_predators - 1) for c in "xy"]
        labels += [f"prey{j} {c}" for j in range(self.n_prey) for c in "xy"]
        labels += [f"prey{j} v{c}" for j in range(self.n_prey) for c in "xy"]
        return labels

    @property
    def prey_obs_dim(self) -> int:
        return 4 + 2 * self.n_landmarks + 2 * (self.n_agents - 1) + 2 * (self.n_prey - 1)


class World:
    """Physical state of one Predator-Prey world, or of ``batch`` worlds side by side.

    After :meth:`set_state` or :meth:`step`, ``delta[..., j, i, :] = pos_i - pos_j`` (entity j,
    agent i) and ``dist[..., j, i] = |delta|`` (1.0 on the j == i diagonal) describe the current
    state; ``...`` is empty for one world and ``(batch,)`` for a batch.
    """

    def __init__(self, spec: WorldSpec, batch: int | None = None) -> None:
        self.spec = spec
        self.batch = batch
        b = () if batch is None else (int(batch),)
        n, m, a, e = spec.n_predators, spec.n_prey, spec.n_agents, spec.n_entities
        sizes = np.array([spec.predator_size] * n + [spec.prey_size] * m
                         + [spec.landmark_size] * spec.n_landmarks)
        accel = np.array([PREDATOR_ACCEL] * n + [PREY_ACCEL] * m)
        self._accel_b = accel[:, None]
        self.max_speed = np.array([PREDATOR_MAX_SPEED] * n + [PREY_MAX_SPEED] * m)
        self._dist_min = sizes[:, None] + sizes[None, :a]  # [e, a]
        # The self "pair" is never computed by mpe2: give it distance 1, so its force is 0.
        self._self_offset = np.zeros((e, a))
        self._self_offset[np.arange(a), np.arange(a)] = 1.0
        self.catch_dist = spec.predator_size + spec.prey_size
        # Rows of the state buffer.
        self._vel_row = e
        self._zero_row = e + a
        self._time_row = e + a + 1
        self._buf = np.zeros(b + (e + a + 2, 2))
        self._flat = self._buf.reshape(b + (-1,))  # a view: observations gather from it
        self.pos = self._buf[..., :a, :]
        self.landmark_pos = self._buf[..., a:e, :]
        self.vel = self._buf[..., e:e + a, :]
        self._all_pos = self._buf[..., :e, :]
        # [own action force; push from entity 0..e-1]
        self._force = np.zeros(b + (e + 1, a, 2))
        self._force_axis = len(b)  # the entity axis summed into the total force
        self._push = self._force[..., 1:, :, :]
        self._own = self._force[..., 0, :, :]
        self.delta = np.zeros(b + (e, a, 2))
        self.dist = np.ones(b + (e, a))
        self.dist_sq = np.ones(b + (e, a))
        self._sq = np.zeros(b + (e, a, 2))
        self._penetration = np.zeros(b + (e, a))
        # Persistent broadcast views of the buffers above (updated in place every step).
        self._dist_b = self.dist[..., None]
        self._penetration_b = self._penetration[..., None]
        self._vel_step = np.zeros(b + (a, 2))
        self._vel_sq = np.zeros(b + (a, 2))
        self._speed = np.zeros(b + (a,))
        self._speed_b = self._speed[..., None]
        self._too_fast = np.zeros(b + (a, 1), dtype=bool)
        self._max_speed_b = self.max_speed[:, None]
        self._total = np.zeros(b + (a, 2))
        # Views used by _update_geometry / step (slicing costs more than the arithmetic here).
        self._pos_b = self.pos[..., None, :, :]
        self._all_pos_b = self._all_pos[..., :, None, :]
        self._sq_x, self._sq_y = self._sq[..., 0], self._sq[..., 1]
        self._vel_sq_x, self._vel_sq_y = self._vel_sq[..., 0], self._vel_sq[..., 1]
        self._pred_obs_idx = self._obs_index(range(n), range(n, a), with_time=True)
        self._pred_obs_idx_no_time = tuple(ix[:, :-1] for ix in self._pred_obs_idx)
        self._prey_obs_idx = self._obs_index(range(n, a), None, with_time=False)

    # ------------------------------------------------------------------ state
    def set_state(self, pos: np.ndarray, vel: np.ndarray, landmark_pos: np.ndarray) -> None:
        """Positions/velocities ``[..., n_agents, 2]`` and landmarks ``[..., n_landmarks, 2]``."""
        b = self.pos.shape[:-2]
        self.pos[...] = np.asarray(pos, dtype=np.float64).reshape(b + (self.spec.n_agents, 2))
        self.vel[...] = np.asarray(vel, dtype=np.float64).reshape(b + (self.spec.n_agents, 2))
        self.landmark_pos[...] = np.asarray(landmark_pos, dtype=np.float64).reshape(
            b + (self.spec.n_landmarks, 2))
        self._update_geometry()

    def _update_geometry(self) -> None:
        np.subtract(self._pos_b, self._all_pos_b, out=self.delta)
        np.multiply(self.delta, self.delta, out=self._sq)
        np.add(self._sq_x, self._sq_y, out=self.dist_sq)
        np.add(self.dist_sq, self._self_offset, out=self.dist)
        np.sqrt(self.dist, out=self.dist)

    # ---------------------------------------------------------------- physics
    def step(self, actions: np.ndarray) -> None:
        """Advance one ``dt`` given one discrete action (0..4) per agent (predators, prey),
        ``[..., n_agents]``."""
        force = self._force
        np.multiply(ACTION_DIRECTIONS[actions], self._accel_b, out=self._own)
        pen = np.subtract(self._dist_min, self.dist, out=self._penetration)
        np.divide(pen, _CONTACT_MARGIN, out=pen)
        np.logaddexp(_ZERO, pen, out=pen)
        np.multiply(pen, _CONTACT_MARGIN, out=pen)
        push = np.multiply(self.delta, _CONTACT_FORCE, out=self._push)
        push /= self._dist_b
        push *= self._penetration_b
        # A reduction over the leading axis accumulates sequentially, as mpe2 does.
        total = np.add.reduce(force, axis=self._force_axis, out=self._total)
        vel = self.vel
        self.pos += np.multiply(vel, _DT, out=self._vel_step)
        np.multiply(vel, _VEL_DECAY, out=vel)
        np.multiply(total, _DT, out=total)
        vel += total
        np.multiply(vel, vel, out=self._vel_sq)
        speed = np.add(self._vel_sq_x, self._vel_sq_y, out=self._speed)
        np.sqrt(speed, out=speed)
        too_fast = np.greater(self._speed_b, self._max_speed_b, out=self._too_fast)
        np.divide(vel, self._speed_b, out=vel, where=too_fast)
        np.multiply(vel, self._max_speed_b, out=vel, where=too_fast)
        self._update_geometry()

    # ------------------------------------------------------------ observation
    def _obs_index(self, rows, vel_of, with_time: bool) -> tuple[np.ndarray, np.ndarray]:
        """Flat buffer indices (plus, minus) such that ``obs = flat[plus] - flat[minus]``.

        mpe2 layout: own vel, own pos, landmark positions relative to the agent, the other
        agents' positions relative to it (world order), then the velocities of the other prey
        (``vel_of``: prey indices; ``None`` = all prey except itself).
        """
        n, a, e = self.spec.n_predators, self.spec.n_agents, self.spec.n_entities
        zero = self._zero_row
        plus, minus = [], []
        for i in rows:
            pairs = [(e + i, zero), (i, zero)]
            pairs += [(j, i) for j in range(a, e)]
            pairs += [(j, i) for j in range(a) if j != i]
            prey = vel_of if vel_of is not None else [j for j in range(n, a) if j != i]
            pairs += [(e + j, zero) for j in prey]
            if with_time:
                pairs.append((self._time_row, zero))
            plus.append([2 * p + c for p, _ in pairs for c in (0, 1)])
            minus.append([2 * q + c for _, q in pairs for c in (0, 1)])
        plus_arr = np.array(plus, dtype=np.int64)
        minus_arr = np.array(minus, dtype=np.int64)
        if with_time:  # one scalar, not an (x, y) pair
            plus_arr, minus_arr = plus_arr[:, :-1], minus_arr[:, :-1]
        return plus_arr, minus_arr

    def predator_observations(self, time_value: float | None = None) -> np.ndarray:
        """Predator observations ``[n_predators, obs_dim(+1)]`` float64 (``time_value``
        appended)."""
        flat = self._flat
        if time_value is None:
            plus, minus = self._pred_obs_idx_no_time
        else:
            self._buf[..., self._time_row, 0] = time_value
            plus, minus = self._pred_obs_idx
        if self.batch is not None:
            return flat[:, plus] - flat[:, minus]
        return flat[plus] - flat[minus]

    def prey_observations(self) -> np.ndarray:
        """mpe2 good-agent observations ``[n_prey, prey_obs_dim]`` float64."""
        plus, minus = self._prey_obs_idx
        if self.batch is not None:
            return self._flat[:, plus] - self._flat[:, minus]
        return self._flat[plus] - self._flat[minus]

    # -------------------------------------------------------------- geometry
    def predator_prey_distances(self) -> np.ndarray:
        """``d[..., i, j]``: distance of predator i to prey j, as mpe2's ``is_collision``
        computes it."""
        n = self.spec.n_predators
        return self.dist[..., :n, n:]


def predator_prey_truth_mask(spec: WorldSpec, obs_dim: int | None = None) -> np.ndarray:
    """``[n_predators, obs_dim]``: the reward-relevant predator observation dims, the prey's
    relative positions (Fig. 4). ``obs_dim`` (default: the spec's layout) may add trailing
    features (time, agent index), which are not relevant."""
    relevant = [label.startswith("prey") and label.split()[1] in ("x", "y")
                for label in spec.predator_obs_labels()]
    extra = (spec.predator_obs_dim if obs_dim is None else obs_dim) - len(relevant)
    if extra < 0:
        raise ValueError(f"obs_dim {obs_dim} is smaller than the layout's {len(relevant)} dims")
    return np.tile(np.array(relevant + [False] * extra), (spec.n_predators, 1))
