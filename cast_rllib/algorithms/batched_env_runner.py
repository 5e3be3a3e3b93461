"""``BatchedMultiAgentEnvRunner``: all envs and agents of a runner moved as arrays.

RLlib's ``MultiAgentEnvRunner`` steps its vectorised envs one by one and moves every agent's
observation, action and reward through per-agent Python (the env-to-module and module-to-env
pipelines, ``MultiAgentEpisode.add_env_step``); at N=15 with 80 envs that is 1,200 agents per
step. For Predator-Prey this runner instead

* steps the runner's envs as one :class:`~cast_rllib.envs.batched.PredatorPreyBatch` (the
  same env objects, their own random generators);
* runs one module forward pass per step over every agent of every env, rows in exactly the
  order RLlib's default env-to-module pipeline builds them, and samples the actions with
  RLlib's own ``GetActions`` piece (so the torch random stream is consumed identically);
* carries the state of stateful modules (a GRU's hidden state, the last action) in arrays, as
  RLlib's pipelines do: each episode starts from ``module.get_initial_state()``, the module
  gets its observations with a time rank of 1 and ``STATE_IN`` (the previous step's
  ``STATE_OUT``) without one, and every step's ``STATE_OUT`` is stored among the episode's
  extra model outputs;
* builds the complete episodes in bulk once they end (:mod:`.bulk_episodes`).

For a fixed seed it returns the same episodes as the stock path -- observations, actions,
action logits and log-probabilities, module states, rewards, infos, metrics
(``tests/test_batched_sampling.py``) -- including RLlib's reseeding of every sub-env at each
complete-episodes ``sample()``. It takes this path only where the stock one would do nothing
more: complete-episode sampling of a batchable Predator-Prey env with RLlib's default
env-to-module/module-to-env pipelines and no per-step episode callbacks (``on_episode_end`` is
called, on the finished episode); stateful (recurrent) modules included, unless they are
mixed with stateless ones or their states differ in shape. Anything else -- another env, a
custom connector, ``truncate_episodes``, random actions -- runs the stock
``MultiAgentEnvRunner`` code; ``self.batched`` says which.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Sequence

import numpy as np
import torch
import tree
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.connectors.module_to_env import GetActions
from ray.rllib.core.columns import Columns
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.utils.numpy import convert_to_numpy
from ray.rllib.utils.metrics import RLMODULE_INFERENCE_TIMER, WEIGHTS_SEQ_NO

from cast_rllib.algorithms.bulk_episodes import EpisodeBlock, finished_episodes
from cast_rllib.algorithms.env_runner import CountingMultiAgentEnvRunner
from cast_rllib.envs.batched import BatchStep, PredatorPreyBatch, batchable

# RLlib 2.61's default pipelines: the batched path reproduces exactly these.
DEFAULT_ENV_TO_MODULE = ("AddObservationsFromEpisodesToBatch", "AddTimeDimToBatchAndZeroPad",
                         "AddStatesFromEpisodesToBatch", "AgentToModuleMapping",
                         "BatchIndividualItems", "NumpyToTensor")
DEFAULT_MODULE_TO_ENV = ("GetActions", "TensorToNumpy", "UnBatchToIndividualItems",
                         "ModuleToAgentUnmapping", "RemoveSingleTsTimeRankFromBatch",
                         "NormalizeAndClipActions", "ListifyDataForVectorEnv")
PER_STEP_CALLBACKS = ("on_episode_created", "on_episode_start", "on_episode_step")
INFO_KEYS = ("individual_reward", "transformed_reward", "team_reward", "catches")


class BatchedMultiAgentEnvRunner(CountingMultiAgentEnvRunner):
    """See the module docstring. ``batched`` is False where the stock path runs."""

    def __init__(self, *args, **kwargs) -> None:
        self._batch: PredatorPreyBatch | None = None
        self._get_actions = GetActions()
        super().__init__(*args, **kwargs)
        self._batch = self._make_batch()  # the module exists only now

    @property
    def batched(self) -> bool:
        return self._batch is not None

    def make_env(self) -> None:
        super().make_env()
        self._batch = self._make_batch()

    # ------------------------------------------------------------------ eligibility
    def _make_batch(self) -> PredatorPreyBatch | None:
        """The batched env, or ``None`` where the stock path must run (see module doc)."""
        from cast_rllib.envs.registration import PredatorPreyMultiAgentEnv

        if (self.env is None or getattr(self, "module", None) is None
                or not getattr(self, "episodes_to_numpy", False)):
            return None
        if self.config.batch_mode != "complete_episodes":
            return None
        subs = [e.unwrapped for e in self.env.envs]
        if not all(isinstance(e, PredatorPreyMultiAgentEnv) and batchable(e.par_env)
                   for e in subs):
            return None
        if (tuple(type(c).__name__ for c in self._env_to_module.connectors)
                != DEFAULT_ENV_TO_MODULE
                or tuple(type(c).__name__ for c in self._module_to_env.connectors)
                != DEFAULT_MODULE_TO_ENV):
            return None
        if not _states_batchable(list(self.module.values())):
            return None
        for name in PER_STEP_CALLBACKS:
            if getattr(self.config, f"callbacks_{name}", None):
                return None
            if any(getattr(type(cb), name) is not getattr(RLlibCallback, name)
                   for cb in self._callbacks):
                return None
        return PredatorPreyBatch([e.par_env for e in subs])

    # ------------------------------------------------------------------ sampling
    def _sample(self, *, num_timesteps=None, num_episodes=None, explore, random_actions=False,
                force_reset=False):
        if self._batch is None or num_episodes is None or random_actions:
            return super()._sample(num_timesteps=num_timesteps, num_episodes=num_episodes,
                                   explore=explore, random_actions=random_actions,
                                   force_reset=force_reset)
        # Building tens of thousands of small objects (info dicts, episodes) would trigger
        # Python's cyclic garbage collector over and over; none of them form cycles that need
        # collecting before the call ends (decision "batched-sampling").
        enabled = gc.isenabled()
        gc.disable()
        try:
            return self._sample_batched(num_episodes, explore)
        finally:
            if enabled:
                gc.enable()

    def _sample_batched(self, num_episodes: int, explore: bool) -> list[MultiAgentEpisode]:
        n_envs = self._batch.n_envs
        done: list[MultiAgentEpisode] = []
        env_ts = 0
        self._shared_data = {}
        self._ongoing_episodes_for_metrics.clear()
        for round_ in range(-(-num_episodes // n_envs)):
            # As the stock path: the first reset of a call is seeded (sub-env i with seed + i)
            # when the runner needs an initial reset -- which complete-episode sampling sets
            # again at the end of every call -- and reset_seed allows it (the env's first
            # reset; decision "env-seeding"); later resets continue the generators.
            seeds = None
            seed = self.reset_seed(self._seed) if round_ == 0 and self._needs_initial_reset \
                else None
            if seed is not None:
                seeds = [seed + i for i in range(n_envs)]
            self._needs_initial_reset = False
            episodes = [self._empty_episode(i) for i in range(n_envs)]
            block, env_ts = self._run_episodes(episodes, seeds, explore, env_ts)
            keep = min(n_envs, num_episodes - len(done))
            finished = finished_episodes(episodes, block, keep)
            self._count_round(block, episodes)
            for i in range(keep):
                self._make_on_episode_callback("on_episode_end", i, finished)
            done.extend(finished)
        self._needs_initial_reset = True
        self._done_episodes_for_metrics.extend(done)
        return done

    def _empty_episode(self, env_index: int) -> MultiAgentEpisode:
        env = self.env.envs[env_index].unwrapped
        return MultiAgentEpisode(
            observation_space={a: env.get_observation_space(a) for a in env.possible_agents},
            action_space={a: env.get_action_space(a) for a in env.possible_agents},
            agent_to_module_mapping_fn=self.config.policy_mapping_fn)

    def _run_episodes(self, episodes: Sequence[MultiAgentEpisode], seeds, explore: bool,
                      env_ts: int) -> tuple[EpisodeBlock, int]:
        """Reset every env, step them to the end; the arrays of the whole round."""
        batch = self._batch
        agent_ids = list(batch.envs[0].possible_agents)
        start = time.perf_counter()
        obs = [batch.reset(seeds)]
        rows = _RowLayout(agent_ids, episodes)
        states = self._initial_states(rows)  # every episode starts here
        actions, rewards, extras, steps = [], [], [], []
        while True:
            acts, extra, states = self._act(rows, obs[-1], states, explore, env_ts)
            step = batch.step(acts)
            env_ts += batch.n_envs
            actions.append(acts)
            extras.append(extra)
            rewards.append(step.rewards)
            steps.append(step)
            obs.append(step.obs)
            if step.done:
                break
        extra_arrays = {k: tree.map_structure(lambda *xs: np.stack(xs), *[e[k] for e in extras])
                        for k in extras[0]}
        block = EpisodeBlock(agent_ids=agent_ids, obs=np.stack(obs), actions=np.stack(actions),
                             rewards=np.stack(rewards).astype(np.float64),
                             extra_model_outputs=extra_arrays, infos=_infos(steps),
                             terminated=True, start_time=start)
        return block, env_ts

    def _initial_states(self, rows: "_RowLayout") -> dict[str, object]:
        """Module -> ``STATE_IN`` of its rows at an episode's first step, as RLlib's
        ``AddStatesFromEpisodesToBatch`` and ``BatchIndividualItems`` build it: the module's
        initial state (numpy) stacked once per row. Stateless modules have none."""
        states = {}
        for mid, idx in rows.by_module.items():
            module = self.module[mid]
            if module.is_stateful():
                initial = convert_to_numpy(module.get_initial_state())
                states[mid] = tree.map_structure(
                    lambda s, n=len(idx): np.stack([s] * n), initial)
        return states

    def _act(self, rows: "_RowLayout", obs: np.ndarray, states: dict[str, object],
             explore: bool, env_ts: int
             ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, object]]:
        """One forward pass over every agent of every env (RLlib's row order), actions
        sampled by RLlib's ``GetActions``; returns actions ``[B, N]``, the extra model
        outputs ``[B, N, ...]`` the stock path stores in the episodes (``STATE_OUT`` among
        them: a dict of arrays) and the next step's ``STATE_IN`` per stateful module.

        A stateful module sees its observations with a time rank of 1 (``[rows, 1, D]``, as
        ``AddTimeDimToBatchAndZeroPad`` adds it) and ``STATE_IN`` without; the time rank is
        taken off every output but ``STATE_OUT`` again (``RemoveSingleTsTimeRankFromBatch``).
        """
        flat = obs.reshape(-1, obs.shape[-1])
        to_module = {}
        for mid, idx in rows.by_module.items():
            module_obs = torch.as_tensor(flat[idx], device=self._device)
            if mid in states:
                to_module[mid] = {
                    Columns.OBS: module_obs[:, None],
                    Columns.STATE_IN: tree.map_structure(
                        lambda s: torch.as_tensor(s, device=self._device), states[mid])}
            else:
                to_module[mid] = {Columns.OBS: module_obs}
        with self.metrics.log_time(RLMODULE_INFERENCE_TIMER):
            if explore:
                runners = self.config.num_env_runners or 1
                t = (self.num_env_steps_sampled_lifetime // runners + env_ts) * runners
                to_env = self.module.forward_exploration(to_module, t=t)
            else:
                to_env = self.module.forward_inference(to_module)
        to_env = self._get_actions(rl_module=self.module, batch=to_env,
                                   episodes=rows.episodes, explore=explore)
        to_env = convert_to_numpy(to_env)
        n_rows = flat.shape[0]
        out: dict[str, object] = {}
        next_states: dict[str, object] = {}
        for mid, idx in rows.by_module.items():
            for col, values in to_env[mid].items():
                if col == Columns.ACTIONS_FOR_ENV:
                    continue
                if mid in states:
                    if col == Columns.STATE_OUT:
                        next_states[mid] = values
                    else:
                        values = tree.map_structure(lambda v: np.squeeze(v, axis=1), values)
                values = tree.map_structure(np.asarray, values)
                if col not in out:
                    out[col] = tree.map_structure(
                        lambda v: np.zeros((n_rows,) + v.shape[1:], dtype=v.dtype), values)
                tree.map_structure(lambda o, v: o.__setitem__(idx, v), out[col], values)
        for mid in set(states) - set(next_states):
            # no STATE_OUT stored: RLlib's pipeline feeds the initial state again
            next_states[mid] = self._initial_states(rows)[mid]
        shape = obs.shape[:2]
        actions = out.pop(Columns.ACTIONS).reshape(shape)
        extra = {col: tree.map_structure(lambda v: v.reshape(shape + v.shape[1:]), values)
                 for col, values in out.items()}
        extra[WEIGHTS_SEQ_NO] = np.full(shape, self._weights_seq_no, dtype=np.int64)
        return actions, extra, next_states

    def _count_round(self, block: EpisodeBlock, episodes: Sequence[MultiAgentEpisode]) -> None:
        """The sampled-step counters of a round, as ``_increase_sampled_metrics`` counts them
        step by step (every env stepped and every episode finished counts, kept or not)."""
        t_len, n_envs = block.actions.shape[:2]
        self._pending_steps += t_len * n_envs
        self._pending_episodes += n_envs
        for episode in episodes:
            for aid in block.agent_ids:
                self._pending_agents[str(aid)] += t_len
                self._pending_modules[episode.module_for(aid)] += t_len
        self._log_env_steps(metric=self._metrics_num_env_steps_sampled,
                            num_steps=t_len * n_envs)


def _states_batchable(modules) -> bool:
    """All modules stateless, or all stateful with states of one structure, shapes and
    dtypes: every row's ``STATE_OUT`` then fits one array per state key."""
    stateful = [m.is_stateful() for m in modules]
    if not any(stateful):
        return True
    if not all(stateful):
        return False
    specs = set()
    for module in modules:
        state = convert_to_numpy(module.get_initial_state())
        specs.add(str(tree.map_structure(lambda s: (np.shape(s), np.asarray(s).dtype.str),
                                         state)))
    return len(specs) == 1


class _RowLayout:
    """Where each (env, agent) goes in the forward pass: RLlib's default env-to-module
    pipeline batches, per module, env after env and within an env the agents in the
    iteration order of ``MultiAgentEpisode.get_agents_that_stepped()`` (a set)."""

    def __init__(self, agent_ids: list[str], episodes: Sequence[MultiAgentEpisode]) -> None:
        self.episodes = list(episodes)
        column = {aid: j for j, aid in enumerate(agent_ids)}
        n = len(agent_ids)
        # get_agents_that_stepped() is set(<the last observation dict>.keys()): a set grown key
        # by key (set(a_dict) would be presized and may iterate in another order)
        order = list(set(dict.fromkeys(agent_ids).keys()))
        by_module: dict[str, list[int]] = {}
        for b, episode in enumerate(self.episodes):
            for aid in order:
                by_module.setdefault(episode.module_for(aid), []).append(b * n + column[aid])
        self.by_module = {mid: np.array(idx, dtype=np.int64) for mid, idx in by_module.items()}


def _infos(steps: Sequence[BatchStep]) -> list[list[list[dict]]]:
    """Per env and agent, the ``T + 1`` info dicts the scalar env returns (reset's ``{}``)."""
    individual = np.stack([s.individual for s in steps])  # [T, B, N]
    team = np.broadcast_to(np.stack([s.team for s in steps])[..., None], individual.shape)
    columns = (individual, np.stack([s.transformed for s in steps]), team,
               np.stack([s.catches for s in steps]))
    lists = [np.moveaxis(c, 0, 2).tolist() for c in columns]  # [B][N][T] Python scalars
    n_envs, n_agents = individual.shape[1:]
    return [[[{}] + [dict(zip(INFO_KEYS, values)) for values in zip(*(c[b][j] for c in lists))]
             for j in range(n_agents)] for b in range(n_envs)]
