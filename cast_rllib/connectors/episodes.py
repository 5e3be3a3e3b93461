"""Conversion between RLlib ``MultiAgentEpisode``s and :class:`TrajectoryBatch` arrays.

Only *complete* episodes are accepted (``env_t_started == 0`` and done): a chunk of an episode
has no episodic return, so it must never be decomposed. Every agent must act at every step
(a fixed team, as in the paper). Arrays are stacked with agents in sorted AgentID order.

The episodic return Q of an episode is the mean over agents of each agent's summed env reward
(a cooperative env gives every agent the team's episodic reward, so this is Q itself).
Ground-truth rewards from the infos are extracted separately, for metrics and GT methods only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cast_rllib.decomposition import TrajectoryBatch

INFO_KEYS = ("individual_reward", "transformed_reward", "team_reward", "catches")


class IncompleteEpisodeError(ValueError):
    """An episode chunk (not a whole episode) reached the reward redistribution."""


@dataclass
class EpisodeArrays:
    """A batch of complete episodes: the model's view plus (separately) the infos' truth."""

    batch: TrajectoryBatch  # obs, actions, Q, mask, next_obs
    agent_ids: list[str]
    lengths: np.ndarray  # [B]
    env_rewards: np.ndarray  # [B, T, N]: the rewards the env paid (episodic: Q at the end)
    infos: dict[str, np.ndarray]  # INFO_KEYS -> [B, T, N] (NaN where absent)


def is_complete(episode) -> bool:
    """``True`` for a whole episode: from env step 0 and done (decision "complete-episodes")."""
    return episode.env_t_started == 0 and episode.is_done


def check_complete(episodes: Sequence) -> None:
    fragments = [ep.id_ for ep in episodes if not is_complete(ep)]
    if fragments:
        raise IncompleteEpisodeError(
            f"{len(fragments)} of {len(episodes)} episodes are fragments (not started at t=0 "
            f"or not done), e.g. {fragments[0]!r}. Reward redistribution needs whole episodes: "
            "use env_runners(batch_mode='complete_episodes') and a train batch that is a "
            "multiple of the episode length per learner.")


def episodes_to_arrays(episodes: Sequence, agent_ids: list[str] | None = None,
                       with_infos: bool = True) -> EpisodeArrays:
    """Stack complete multi-agent episodes (before RLlib's ``AddOneTsToEpisodesAndTruncate``)."""
    if not episodes:
        raise ValueError("episodes_to_arrays: no episodes")
    check_complete(episodes)
    ids = sorted(episodes[0].agent_ids) if agent_ids is None else list(agent_ids)
    lengths = np.array([len(ep) for ep in episodes], dtype=np.int64)
    b, t_max, n = len(episodes), int(lengths.max()), len(ids)
    first = episodes[0].agent_episodes[ids[0]].get_observations(0)
    if np.ndim(first) != 1:
        raise ValueError(f"reward redistribution needs flat (1-D) observations, got shape "
                         f"{np.shape(first)}")
    d = int(np.shape(first)[0])
    obs = np.zeros((b, t_max + 1, n, d), dtype=np.float32)
    actions = np.zeros((b, t_max, n), dtype=np.int64)
    rewards = np.zeros((b, t_max, n), dtype=np.float32)
    infos = {k: np.full((b, t_max, n), np.nan, dtype=np.float64) for k in INFO_KEYS}
    for i, ep in enumerate(episodes):
        if sorted(ep.agent_ids) != sorted(ids):
            raise ValueError(f"episode {ep.id_!r} has agents {sorted(ep.agent_ids)}, expected "
                             f"{ids}: the team must be fixed")
        t = int(lengths[i])
        for j, aid in enumerate(ids):
            sa = ep.agent_episodes[aid]
            if len(sa) != t:
                raise ValueError(f"agent {aid!r} acted {len(sa)} times in a {t}-step episode: "
                                 "every agent must act at every step")
            obs[i, : t + 1, j] = np.asarray(sa.get_observations(slice(0, t + 1)))
            actions[i, :t, j] = np.asarray(sa.get_actions(slice(0, t)))
            rewards[i, :t, j] = np.asarray(sa.get_rewards(slice(0, t)))
            if with_infos:
                step_infos = sa.get_infos(slice(1, t + 1))
                for key in INFO_KEYS:
                    if all(key in info for info in step_infos):  # the usual case: one copy
                        infos[key][i, :t, j] = [info[key] for info in step_infos]
                    else:
                        for step, info in enumerate(step_infos):
                            if key in info:
                                infos[key][i, step, j] = info[key]
    mask = np.arange(t_max)[None, :] < lengths[:, None]
    q = rewards.sum(axis=1).mean(axis=1)
    batch = TrajectoryBatch(obs=obs[:, :t_max], actions=actions, episode_return=q, mask=mask,
                            next_obs=obs[:, 1:])
    return EpisodeArrays(batch=batch, agent_ids=ids, lengths=lengths, env_rewards=rewards,
                         infos=infos)


def write_rewards(episodes: Sequence, arrays: EpisodeArrays, new_rewards: np.ndarray) -> None:
    """Overwrite every agent's per-step rewards (steps ``0..T-1``) in place."""
    for i, ep in enumerate(episodes):
        t = int(arrays.lengths[i])
        for j, aid in enumerate(arrays.agent_ids):
            sa = ep.agent_episodes[aid]
            data = getattr(sa.rewards, "data", None)
            # Read-only arrays after a process boundary; decision "writable-rewards".
            if isinstance(data, np.ndarray) and not data.flags.writeable:
                sa.rewards.data = data.copy()
            sa.set_rewards(new_data=np.asarray(new_rewards[i, :t, j], dtype=np.float32),
                           at_indices=slice(0, t))
