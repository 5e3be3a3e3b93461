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
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.env.single_agent_episode import SingleAgentEpisode
from ray.rllib.env.utils.infinite_lookback_buffer import InfiniteLookbackBuffer


@dataclass
class EpisodeBlock:
    """Arrays of ``B`` episodes of ``T`` steps for ``N`` agents (agents in ``agent_ids``
    order), time-major as they were sampled."""

    agent_ids: list[str]
    obs: np.ndarray  # [T + 1, B, N, D]
    actions: np.ndarray  # [T, B, N]
    rewards: np.ndarray  # [T, B, N] float64
    extra_model_outputs: dict[str, np.ndarray]  # column -> [T, B, N, ...]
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
    actions, rewards and every extra model output ``[T, ...]``, infos a list of ``T + 1``
    dicts, and the start/last-step times set (for ``get_duration_s``).
    """
    count = len(episodes) if count is None else count
    obs, actions = _per_episode(block.obs), _per_episode(block.actions)
    rewards = _per_episode(block.rewards)
    extras = {k: _per_episode(v) for k, v in block.extra_model_outputs.items()}
    t_len = block.actions.shape[0]
    end_time = time.perf_counter()
    out = []
    for b, episode in enumerate(episodes[:count]):
        for j, aid in enumerate(block.agent_ids):
            obs_space = episode.observation_space.get(aid)
            act_space = episode.action_space.get(aid)
            sa = SingleAgentEpisode(
                observations=InfiniteLookbackBuffer(obs[b, j], space=obs_space),
                infos=InfiniteLookbackBuffer(block.infos[b][j]),
                actions=InfiniteLookbackBuffer(actions[b, j], space=act_space),
                rewards=InfiniteLookbackBuffer(rewards[b, j], space=_REWARD_SPACE),
                extra_model_outputs={k: InfiniteLookbackBuffer(v[b, j])
                                     for k, v in extras.items()},
                terminated=block.terminated, len_lookback_buffer=0, agent_id=aid,
                module_id=episode.module_for(aid), multi_agent_episode_id=episode.id_,
                observation_space=obs_space, action_space=act_space)
            sa._start_time, sa._last_step_time = block.start_time, end_time
            sa._last_added_observation = obs[b, j, -1]
            sa._last_added_infos = block.infos[b][j][-1]
            episode.agent_episodes[aid] = sa
            episode.env_t_to_agent_t[aid] = InfiniteLookbackBuffer(list(range(t_len + 1)))
            episode.agent_t_started[aid] = 0
        episode.env_t = episode.env_t_started + t_len
        episode.is_terminated = block.terminated
        episode._start_time, episode._last_step_time = block.start_time, end_time
        out.append(episode)
    return out


# The space RLlib's SingleAgentEpisode gives its rewards buffer.
_REWARD_SPACE = SingleAgentEpisode().rewards.space
