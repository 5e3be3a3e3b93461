"""Complete ``MultiAgentEpisode``s built in bulk from arrays (the batched EnvRunner's output).

RLlib's EnvRunner grows every episode step by step (``add_env_step``: a few dozen Python calls
per agent and step) and numpy-izes it at the end. When every env of a runner steps in lockstep
and every agent acts at every step, the same episodes can be assembled once they end, from
arrays holding all envs: :func:`finished_episodes` fills each (empty, freshly created) episode
with one ``SingleAgentEpisode`` per agent whose buffers are already the numpy arrays (views
of one contiguous block per column) that ``to_numpy()`` would have produced. The result is
field for field what the stock path returns (``tests/test_batched_sampling.py``).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import tree
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.env.single_agent_episode import SingleAgentEpisode
from ray.rllib.env.utils.infinite_lookback_buffer import InfiniteLookbackBuffer
from ray.rllib.utils.spaces.space_utils import get_base_struct_from_space


@dataclass
class EpisodeBlock:
    """Arrays of ``B`` episodes of ``T`` steps for ``N`` agents (agents in ``agent_ids``
    order), time-major as they were sampled."""

    agent_ids: list[str]
    obs: np.ndarray  # [T + 1, B, N, D]
    actions: np.ndarray  # [T, B, N]
    rewards: np.ndarray  # [T, B, N] float64
    # column -> [T, B, N, ...], or a dict of such arrays (``STATE_OUT``: a module state)
    extra_model_outputs: dict[str, Any]
    infos: list[list[list[dict[str, Any]]]]  # [B][N] -> T + 1 info dicts (reset's first)
    terminated: bool
    start_time: float


def _per_episode(x: np.ndarray) -> np.ndarray:
    """``[T, B, N, ...]`` -> contiguous ``[B, N, T, ...]``: one episode-agent per slice."""
    return np.ascontiguousarray(np.moveaxis(x, 0, 2))


def finished_episodes(episodes: Sequence[MultiAgentEpisode], block: EpisodeBlock,
                      count: int | None = None) -> list[MultiAgentEpisode]:
    """Fill the first ``count`` (default all) empty ``episodes`` from ``block``; returns them.

    Each episode is left as the stock EnvRunner leaves a finished, numpy-ized episode: env
    step and agent step coincide (``env_t_to_agent_t`` = 0..T), observations ``[T + 1, D]``,
    actions, rewards and every extra model output ``[T, ...]`` (a dict of such arrays for a
    nested one, e.g. a module's ``STATE_OUT``), infos a list of ``T + 1`` dicts, and the
    start/last-step times set (for ``get_duration_s``).
    """
    count = len(episodes) if count is None else count
    obs, actions = _per_episode(block.obs), _per_episode(block.actions)
    rewards = _per_episode(block.rewards)
    extras = {k: tree.map_structure(_per_episode, v)
              for k, v in block.extra_model_outputs.items()}
    t_len = block.actions.shape[0]
    end_time = time.perf_counter()
    out = []
    spaces: dict[str, tuple] = {}  # agent -> (obs space, its struct, action space, struct)
    for b, episode in enumerate(episodes[:count]):
        for j, aid in enumerate(block.agent_ids):
            if aid not in spaces:
                obs_space, act_space = episode.observation_space.get(aid), \
                    episode.action_space.get(aid)
                spaces[aid] = (obs_space, get_base_struct_from_space(obs_space),
                               act_space, get_base_struct_from_space(act_space))
            obs_space, obs_struct, act_space, act_struct = spaces[aid]
            sa = _single_agent_episode(
                observations=_buffer(obs[b, j], obs_space, obs_struct),
                infos=_buffer(block.infos[b][j]),
                actions=_buffer(actions[b, j], act_space, act_struct),
                rewards=_buffer(rewards[b, j], _REWARD_SPACE, _REWARD_STRUCT),
                extra_model_outputs={k: _buffer(_take(v, b, j)) for k, v in extras.items()},
                terminated=block.terminated, agent_id=aid,
                module_id=episode.module_for(aid), multi_agent_episode_id=episode.id_,
                observation_space=obs_space, action_space=act_space)
            sa._start_time, sa._last_step_time = block.start_time, end_time
            sa._last_added_observation = obs[b, j, -1]
            sa._last_added_infos = block.infos[b][j][-1]
            episode.agent_episodes[aid] = sa
            episode.env_t_to_agent_t[aid] = _buffer(list(range(t_len + 1)))
            episode.agent_t_started[aid] = 0
        episode.env_t = episode.env_t_started + t_len
        episode.is_terminated = block.terminated
        episode._start_time, episode._last_step_time = block.start_time, end_time
        out.append(episode)
    return out


def _take(x, b: int, j: int):
    """Episode ``b``, agent ``j`` of a ``[B, N, ...]`` array or of a dict of them."""
    if isinstance(x, np.ndarray):
        return x[b, j]
    return tree.map_structure(lambda a: a[b, j], x)


def _buffer(data, space=None, struct=None) -> InfiniteLookbackBuffer:
    """An ``InfiniteLookbackBuffer`` without lookback holding ``data`` (finalized when it is an
    array), its space's struct given rather than recomputed for every buffer."""
    buf = InfiniteLookbackBuffer.__new__(InfiniteLookbackBuffer)
    buf.data, buf.lookback = data, 0
    buf.finalized = not isinstance(data, list)
    buf._space, buf._space_struct = space, struct
    return buf


def _single_agent_episode(*, observations, infos, actions, rewards, extra_model_outputs,
                          terminated, agent_id, module_id, multi_agent_episode_id,
                          observation_space, action_space) -> SingleAgentEpisode:
    """A finished ``SingleAgentEpisode`` from ready buffers: every attribute its constructor
    sets (RLlib 2.61; checked at import), without re-deriving spaces or re-validating."""
    sa = SingleAgentEpisode.__new__(SingleAgentEpisode)
    sa.id_ = uuid.uuid4().hex
    sa.agent_id, sa.module_id = agent_id, module_id
    sa.multi_agent_episode_id = multi_agent_episode_id
    sa.observations, sa.infos, sa.actions, sa.rewards = observations, infos, actions, rewards
    sa._observation_space, sa._action_space = observation_space, action_space
    sa.extra_model_outputs = extra_model_outputs
    sa.is_terminated, sa.is_truncated = terminated, False
    sa.t_started = 0
    sa.t = len(rewards.data)
    sa._custom_data = {}
    sa._start_time = sa._last_step_time = None
    sa._last_added_observation = sa._last_added_infos = None
    return sa


_SA_ATTRIBUTES = {"id_", "agent_id", "module_id", "multi_agent_episode_id", "observations",
                  "infos", "actions", "rewards", "_observation_space", "_action_space",
                  "extra_model_outputs", "is_terminated", "is_truncated", "t_started", "t",
                  "_custom_data", "_start_time", "_last_step_time", "_last_added_observation",
                  "_last_added_infos"}
if set(SingleAgentEpisode.__slots__) != _SA_ATTRIBUTES:  # another Ray version
    raise ImportError(f"SingleAgentEpisode's attributes changed: {SingleAgentEpisode.__slots__}"
                      "; update cast_rllib.algorithms.bulk_episodes")

# The space RLlib's SingleAgentEpisode gives its rewards buffer.
_REWARD_SPACE = SingleAgentEpisode().rewards.space
_REWARD_STRUCT = get_base_struct_from_space(_REWARD_SPACE)
