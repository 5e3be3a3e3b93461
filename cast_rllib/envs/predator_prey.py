"""Episodic Predator-Prey as a PettingZoo ``ParallelEnv`` (paper Sec. 3, Appendix G.1).

Only the predators ``predator_0 .. predator_{N-1}`` are agents; the prey are moved inside the
env by ``prey_policy``. Physics and predator observations equal mpe2 ``simple_tag_v3``
(predators are mpe2's adversaries), see :mod:`cast_rllib.envs.physics`.

Rewards, computed on the post-step state as in MPE (Appendix G.1):

* individual: ``r_t^i = -0.1 * min_j d_t^{ij} + 10 * #{prey j colliding with i}``;
* transformed: ``r_tilde_t = g(r_t)`` -- identity for ``variant="linear"``, the mixture of
  Listings 1-3 with Eq. A41 for ``"nonlinear"`` (:mod:`cast_rllib.envs.mixtures`);
* team: ``R_t = sum_i r_tilde_t^i``; episodic return ``Q = sum_{t=1}^T R_t``.

``reward_mode="episodic"`` (default) gives every predator 0 before the last step and Q at it.
Whatever the mode, ``infos[agent]`` carries that step's ``individual_reward``,
``transformed_reward``, ``team_reward`` and ``catches``. **They are ground truth for evaluation
metrics and the GT ablations only: a reward model must never read them.**

The horizon is part of the task: at ``t = max_steps`` every predator gets ``terminated=True``
(never ``truncated``), so value bootstrapping does not add V(s_T) on top of Q.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from cast_rllib.envs.config import PredatorPreyConfig
from cast_rllib.envs.mixtures import mixing_matrix, transform_a41
from cast_rllib.envs.physics import N_ACTIONS, World, WorldSpec, predator_prey_truth_mask
from cast_rllib.envs.prey import RandomPrey, make_prey_policy



def _action_index(action: Any) -> int | None:
    """An action as a Python int when it is an integer in ``0..N_ACTIONS - 1`` (a Python int,
    a numpy integer or a 0-d integer array; never a bool or a float), else None."""
    if type(action) is int:
        value = action
    elif isinstance(action, np.integer) or (isinstance(action, np.ndarray) and action.ndim == 0
                                            and action.dtype.kind in "iu"):
        value = int(action)
    else:
        return None
    return value if 0 <= value < N_ACTIONS else None


_DIST_COEF = np.array(-0.1)  # r_i = -0.1 * min_j d_ij + 10 * #catches (Appendix G.1)
_CATCH_BONUS = np.array(10.0)
STATE_KEYS = ("predator_pos", "predator_vel", "prey_pos", "prey_vel", "landmark_pos")


def spawn(rng: np.random.Generator, spec: WorldSpec, radius: float
          ) -> tuple[np.ndarray, np.ndarray]:
    """Initial agent positions ``[n_agents, 2]`` and landmark positions (config presets)."""
    pos = rng.uniform(-radius, radius, size=(spec.n_agents, 2))
    landmarks = rng.uniform(-(radius - 0.1), radius - 0.1, size=(spec.n_landmarks, 2))
    return pos, landmarks


def individual_rewards(world: World) -> tuple[np.ndarray, np.ndarray]:
    """``r_i = -0.1 * min_j d_ij + 10 * #catches_i`` and the catch counts (Appendix G.1),
    ``[..., n_predators]`` (one row per world of a batched ``world``)."""
    d = world.predator_prey_distances()
    if d.shape[-1] == 1:  # one prey: no reductions needed
        d = d[..., 0]
        caught = d < world.catch_dist
        return d * _DIST_COEF + caught * _CATCH_BONUS, caught
    catches = (d < world.catch_dist).sum(axis=-1)
    return d.min(axis=-1) * _DIST_COEF + catches * _CATCH_BONUS, catches


def transformed_rewards(individual: np.ndarray, mixing_t: np.ndarray | None) -> np.ndarray:
    """``g(r) = transform_a41(r @ W^T)`` (the identity for the linear variant), summed over the
    agent axis in index order (never the last axis), so a batch row equals a single env's."""
    if mixing_t is None:
        return individual
    return transform_a41((individual[..., :, None] * mixing_t).sum(axis=-2))


def predator_observations(world: World, config: PredatorPreyConfig, t: int) -> np.ndarray:
    """Predator observations ``[..., n_predators, obs_dim]`` float32 at step ``t`` (with the
    optional time and agent-index features)."""
    time_value = t / config.max_steps if config.time_feature else None
    obs = world.predator_observations(time_value).astype(np.float32)
    if config.agent_id_feature:
        n = obs.shape[-2]
        ids = np.broadcast_to(np.eye(n, dtype=np.float32), obs.shape[:-1] + (n,))
        obs = np.concatenate([obs, ids], axis=-1)
    return obs


def team_reward(transformed: np.ndarray) -> np.ndarray:
    """``R_t = sum_i g(r)_i`` accumulated agent by agent (Python's ``sum`` order)."""
    total = transformed[..., 0].copy()
    for i in range(1, transformed.shape[-1]):
        total += transformed[..., i]
    return total


class PredatorPreyEnv(ParallelEnv):
    """Episodic Predator-Prey with the paper's linear and nonlinear team rewards.

    Keywords are those of :class:`~cast_rllib.envs.config.PredatorPreyConfig`; unknown or
    invalid ones raise ``ValueError`` naming the key and the allowed values.
    """

    metadata = {"name": "cast_predator_prey_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, **kwargs: Any) -> None:
        self.config = PredatorPreyConfig.from_mapping(kwargs)
        cfg, preset = self.config, self.config.preset
        self.spec = WorldSpec(
            n_predators=cfg.n_predators,
            n_prey=cfg.resolved_n_prey,
            n_landmarks=cfg.resolved_n_landmarks,
            predator_size=preset.predator_size,
            prey_size=preset.prey_size,
            landmark_size=preset.landmark_size,
        )
        self.spawn_radius = preset.spawn_radius
        self.world = World(self.spec)
        self.max_steps = cfg.max_steps
        self.possible_agents = [f"predator_{i}" for i in range(cfg.n_predators)]
        self.agents: list[str] = []
        obs_dim = (self.spec.predator_obs_dim + int(cfg.time_feature)
                   + cfg.n_predators * int(cfg.agent_id_feature))
        obs_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}
        state_dim = 4 * self.spec.n_agents + 2 * self.spec.n_landmarks
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(state_dim,), dtype=np.float32)
        self._rng = np.random.default_rng(cfg.seed)
        self._prey_actions = make_prey_policy(cfg.prey_policy, lambda: self._rng)
        # r_tilde = transform_a41(r @ W^T): the listing's mixing as one matrix product.
        self._mixing_t = mixing_matrix(cfg.n_predators).T if cfg.variant == "nonlinear" else None
        self._joint_actions = np.zeros(self.spec.n_agents, dtype=np.int64)
        self.t = 0
        self.episode_return = 0.0

    # ---------------------------------------------------------------- spaces
    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def observation_vectors(self) -> tuple[tuple[int, int], ...]:
        """The ``(x, y)`` dimension pairs of a predator's observation: its velocity and
        position, the landmarks' and other agents' relative positions and the prey's
        velocities (everything but the time and agent-index features), for
        ``CASTConfig.obs_vectors``."""
        return tuple((2 * k, 2 * k + 1) for k in range(self.spec.predator_obs_dim // 2))

    def observation_names(self) -> list[str]:
        """A name per dimension of a predator's observation (mpe2's layout, then the time
        and agent-index features when on); ``cast-rllib explain`` labels its figures with
        them."""
        names = self.spec.predator_obs_labels()
        names += ["time"] * int(self.config.time_feature)
        return names + [f"id {i}" for i in range(self.config.n_predators)
                        if self.config.agent_id_feature]

    def reward_dimensions(self) -> np.ndarray:
        """``bool [n_predators, obs_dim]``: the dims a predator's individual reward is computed
        from, the prey's relative positions (a catch is a collision; Fig. 4's true
        structure). For evaluation only: no reward model may read it."""
        return predator_prey_truth_mask(self.spec, len(self.observation_names()))

    # ----------------------------------------------------------------- state
    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of all positions/velocities, each of shape ``(k, 2)``."""
        n = self.spec.n_predators
        w = self.world
        return {
            "predator_pos": w.pos[:n].copy(), "predator_vel": w.vel[:n].copy(),
            "prey_pos": w.pos[n:].copy(), "prey_vel": w.vel[n:].copy(),
            "landmark_pos": w.landmark_pos.copy(),
        }

    def state(self) -> np.ndarray:
        """The flattened ``get_state()`` (PettingZoo global state), float32."""
        s = self.get_state()
        return np.concatenate([s[k].ravel() for k in STATE_KEYS]).astype(np.float32)

    def _set_state(self, state: dict[str, Any]) -> None:
        expected = {
            "predator_pos": self.spec.n_predators, "predator_vel": self.spec.n_predators,
            "prey_pos": self.spec.n_prey, "prey_vel": self.spec.n_prey,
            "landmark_pos": self.spec.n_landmarks,
        }
        missing = sorted(set(expected) - set(state))
        extra = sorted(set(state) - set(expected))
        if missing or extra:
            raise ValueError(f"options['state'] needs keys {list(STATE_KEYS)}; "
                             f"missing {missing}, unknown {extra}")
        arrays = {}
        for key, k in expected.items():
            arr = np.asarray(state[key], dtype=np.float64)
            if arr.shape != (k, 2) or not np.all(np.isfinite(arr)):
                raise ValueError(f"options['state'][{key!r}] must be a finite array of shape "
                                 f"({k}, 2), got shape {arr.shape}")
            arrays[key] = arr
        self.world.set_state(
            np.concatenate([arrays["predator_pos"], arrays["prey_pos"]]),
            np.concatenate([arrays["predator_vel"], arrays["prey_vel"]]),
            arrays["landmark_pos"],
        )

    # ------------------------------------------------------------- generator
    def rng_state(self) -> dict[str, Any]:
        """The env's random state between episodes (its generator, and a random prey's
        pre-drawn actions), for a checkpoint: ``set_rng_state`` continues from it exactly."""
        prey = self._prey_actions
        drawn = prey.state(self._rng) if isinstance(prey, RandomPrey) else None
        return {"bit_generator": self._rng.bit_generator.state, "random_prey": drawn}

    def set_rng_state(self, state: dict[str, Any]) -> None:
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = state["bit_generator"]
        if isinstance(self._prey_actions, RandomPrey) and state.get("random_prey") is not None:
            self._prey_actions.load_state(state["random_prey"], self._rng)

    # ------------------------------------------------------------- episode
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if options is None:
            options = {}
        # keys other than "state" are ignored, as Gymnasium/PettingZoo envs do (their API
        # tests pass some)
        if not isinstance(options, dict):
            raise ValueError("reset(options=...) takes None or a dict (key 'state'), got "
                             f"{options!r}")
        if "state" in options:
            if not isinstance(options["state"], dict):
                raise ValueError(f"options['state'] must be a dict with keys {list(STATE_KEYS)},"
                                 f" got {options['state']!r}")
            self._set_state(options["state"])
        else:
            pos, landmarks = spawn(self._rng, self.spec, self.spawn_radius)
            self.world.set_state(pos, np.zeros_like(pos), landmarks)
        self.t = 0
        self.episode_return = 0.0
        self.agents = self.possible_agents[:]
        obs = self._observations()
        return obs, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        agents = self.possible_agents
        n = self.spec.n_predators
        joint = self._joint_actions
        if len(actions) != n or not all(a in actions for a in agents):
            missing = [a for a in agents if a not in actions]
            unknown = sorted(str(a) for a in set(actions) - set(agents))
            raise ValueError(f"actions must name exactly the agents {agents}; missing "
                             f"{missing}, unknown {unknown}")
        pred = [_action_index(actions[a]) for a in agents]
        if None in pred:
            raise ValueError(f"actions must be integers in 0..{N_ACTIONS - 1} (not bools or "
                             f"floats), got {actions!r}")
        joint[:n] = pred
        joint[n:] = self._prey_actions(self.world)
        self.world.step(joint)
        self.t += 1

        individual, catches = individual_rewards(self.world)
        transformed = transformed_rewards(individual, self._mixing_t)
        ind_list, tr_list = individual.tolist(), transformed.tolist()
        team = sum(tr_list)  # what team_reward computes, faster on one env's list
        self.episode_return += team
        done = self.t >= self.max_steps
        mode = self.config.reward_mode
        if mode == "episodic":
            rewards = dict.fromkeys(agents, self.episode_return if done else 0.0)
        elif mode == "team":
            rewards = dict.fromkeys(agents, team)
        else:
            rewards = dict(zip(agents, ind_list if mode == "individual" else tr_list))
        infos = {
            a: {"individual_reward": ri, "transformed_reward": rt, "team_reward": team,
                "catches": c}
            for a, ri, rt, c in zip(agents, ind_list, tr_list, map(int, catches.tolist()))
        }
        terminations = dict.fromkeys(agents, done)
        truncations = dict.fromkeys(agents, False)
        if done:
            self.agents = []
        return self._observations(), rewards, terminations, truncations, infos

    # ------------------------------------------------------------- helpers
    def _observations(self) -> dict[str, np.ndarray]:
        return dict(zip(self.possible_agents, predator_observations(self.world, self.config,
                                                                   self.t)))

    render_mode = None

    def render(self) -> None:
        """No rendering (``render_mode`` is None); mpe2 renders the same physics."""
        return None

    def close(self) -> None:
        pass
