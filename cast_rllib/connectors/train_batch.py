"""PPO's train batch from complete episodes in one pass (a learner connector and its GAE).

RLlib's PPO learner pipeline turns episodes into the train batch with seven pieces that each
walk every agent's episode (``AddOneTsToEpisodesAndTruncate`` appends the artificial bootstrap
step to each episode, the next ones copy columns item by item, ``AgentToModuleMapping`` and
``BatchIndividualItems`` regroup and stack them); at N=15 that is 1,200 agent-episodes and
about 0.8 s of an iteration. :class:`CompleteEpisodesToTrainBatch` replaces them: where every
episode is complete, numpy-ized, of one length, and every agent acts at every step (what
complete-episode sampling of a fixed team gives), it stacks each column with one
``np.concatenate`` per module, rows and values exactly as those pieces produce them -- per
module, episode after episode, agents in ``MultiAgentEpisode.agent_ids`` order, each agent's
``T`` steps followed by the bootstrap row (last observation, duplicated action and model
outputs, reward 0, ``loss_mask`` False). It leaves the episodes as they are and tells
:class:`GeneralAdvantageEstimationFromLengths` their lengths (``T + 1``) through
``shared_data``. Any other input (chunks, ragged teams, a stateful module) goes through the
stock pieces, which the piece holds (``tests/test_train_batch.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from ray.rllib.connectors.common import (AddObservationsFromEpisodesToBatch,
                                         AddStatesFromEpisodesToBatch,
                                         AddTimeDimToBatchAndZeroPad, AgentToModuleMapping,
                                         BatchIndividualItems)
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.connectors.learner import (AddColumnsFromEpisodesToTrainBatch,
                                          AddOneTsToEpisodesAndTruncate,
                                          GeneralAdvantageEstimation)
from ray.rllib.core.columns import Columns

# The stock pieces this one stands for, in pipeline order.
REPLACED = (AddOneTsToEpisodesAndTruncate, AddObservationsFromEpisodesToBatch,
            AddColumnsFromEpisodesToTrainBatch, AddTimeDimToBatchAndZeroPad,
            AddStatesFromEpisodesToBatch, AgentToModuleMapping, BatchIndividualItems)
LENGTHS_KEY = "cast_episode_lengths"  # shared_data: [(module_id, length)] in batch order


class CompleteEpisodesToTrainBatch(ConnectorV2):
    """See the module docstring."""

    def __init__(self, input_observation_space=None, input_action_space=None, *,
                 stock_pieces: list[ConnectorV2] | None = None, **kwargs) -> None:
        super().__init__(input_observation_space, input_action_space, **kwargs)
        self.stock_pieces = stock_pieces or []

    def __call__(self, *, rl_module, batch, episodes, explore=None, shared_data=None,
                 metrics=None, **kwargs):
        if batch or not self._fast(rl_module, episodes):
            for piece in self.stock_pieces:
                batch = piece(rl_module=rl_module, batch=batch, episodes=episodes,
                              explore=explore, shared_data=shared_data, metrics=metrics,
                              **kwargs)
            return batch
        rows: dict[str, dict[str, list[np.ndarray]]] = {}
        lengths: list[tuple[str, int]] = []
        for episode in episodes:
            for aid in episode.agent_ids:
                sa = episode.agent_episodes[aid]
                columns = rows.setdefault(sa.module_id, {})
                for name, data in _agent_rows(sa).items():
                    columns.setdefault(name, []).append(data)
                lengths.append((sa.module_id, len(sa) + 1))
        for mid, columns in rows.items():
            batch[mid] = {name: np.concatenate(parts) for name, parts in columns.items()}
        if shared_data is not None:
            shared_data["_added_loss_mask_for_valid_episode_ts"] = True
            shared_data[LENGTHS_KEY] = lengths
        return batch

    @staticmethod
    def _fast(rl_module, episodes) -> bool:
        if not episodes or not hasattr(episodes[0], "agent_episodes"):
            return False
        length = len(episodes[0])
        for episode in episodes:
            if episode.env_t_started != 0 or not episode.is_done or len(episode) != length:
                return False
            for sa in episode.agent_episodes.values():
                if (len(sa) != length or not sa.is_terminated or sa.is_truncated
                        or not sa.observations.finalized or sa.observations.lookback):
                    return False
        return not any(rl_module[mid].is_stateful() for mid in rl_module.keys())


def _agent_rows(sa) -> dict[str, np.ndarray]:
    """One agent-episode's ``T + 1`` train-batch rows per column (see module docstring)."""
    t_len = len(sa)
    mask = np.ones(t_len + 1, dtype=bool)
    mask[-1] = False
    terminated = np.zeros(t_len + 1, dtype=bool)
    terminated[-2] = True
    out = {Columns.LOSS_MASK: mask, Columns.TERMINATEDS: terminated,
           Columns.TRUNCATEDS: np.zeros(t_len + 1, dtype=bool),
           Columns.OBS: sa.observations.data,
           Columns.ACTIONS: _with_last_repeated(sa.actions.data),
           Columns.REWARDS: np.append(sa.rewards.data, 0.0)}
    for key, buf in sa.extra_model_outputs.items():
        out[key] = _with_last_repeated(buf.data)
    return out


def _with_last_repeated(x: np.ndarray) -> np.ndarray:
    return np.concatenate([x, x[-1:]])


class GeneralAdvantageEstimationFromLengths(GeneralAdvantageEstimation):
    """RLlib's GAE, reading the episode lengths that :class:`CompleteEpisodesToTrainBatch`
    recorded (GAE reads nothing else from the episodes); stock behaviour otherwise."""

    def __call__(self, *, rl_module, batch, episodes, explore=None, shared_data=None,
                 **kwargs) -> Any:
        self._lengths = (shared_data or {}).get(LENGTHS_KEY)
        try:
            return super().__call__(rl_module=rl_module, batch=batch, episodes=episodes,
                                    explore=explore, shared_data=shared_data, **kwargs)
        finally:
            self._lengths = None

    def single_agent_episode_iterator(self, episodes, agents_that_stepped_only=True,
                                      zip_with_batch_column=None):
        if getattr(self, "_lengths", None) is None:
            yield from super().single_agent_episode_iterator(
                episodes, agents_that_stepped_only, zip_with_batch_column)
            return
        for module_id, length in self._lengths:
            yield _Length(module_id, length)


class _Length:
    """What GAE asks of an agent-episode: its module and its length."""

    __slots__ = ("module_id", "length")

    def __init__(self, module_id: str, length: int) -> None:
        self.module_id, self.length = module_id, length

    def __len__(self) -> int:
        return self.length
