"""Whole-episode team batches and the episode replay buffer of the value-based baselines.

QMIX, COMA and SQDDPG learn from the *team* reward of whole episodes (here the episodic return
Q, paid at the last step), with a centralised critic or mixer over all agents. They therefore
train on ``[B, T, N, ...]`` arrays of complete episodes, the layout of
:func:`~cast_rllib.connectors.episodes.episodes_to_arrays` (agents in sorted id order, fragments
refused), rather than on RLlib's per-agent rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from cast_rllib.connectors.episodes import episodes_to_arrays


@dataclass
class TeamBatch:
    """``B`` complete episodes padded to ``T`` steps, ``N`` agents.

    Attributes:
        obs: ``[B, T+1, N, D]`` observations, including the one after the last real step.
        actions: ``[B, T, N]`` discrete actions (0 on padded steps).
        reward: ``[B, T]`` team reward (the agents' mean env reward; episodic env: Q at T).
        mask: ``[B, T]`` True on real steps.
        terminated: ``[B]`` True when the episode terminated (no bootstrap after its last
            step); False when it was truncated.
    """

    obs: np.ndarray
    actions: np.ndarray
    reward: np.ndarray
    mask: np.ndarray
    terminated: np.ndarray

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    @property
    def lengths(self) -> np.ndarray:
        return self.mask.sum(axis=1)

    def select(self, index: np.ndarray) -> "TeamBatch":
        return TeamBatch(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def as_columns(self) -> dict[str, np.ndarray]:
        """Columns for an RLlib ``SampleBatch`` (one row per episode)."""
        return {"team_" + f.name: getattr(self, f.name) for f in fields(self)}


TEAM_COLUMNS = tuple("team_" + f.name for f in fields(TeamBatch))


def team_batch_from_episodes(episodes: Sequence) -> TeamBatch:
    """Stack complete ``MultiAgentEpisode``s (the env runner's output) into a :class:`TeamBatch`."""
    arrays = episodes_to_arrays(episodes, with_infos=False)
    b = arrays.batch
    # next_obs[:, t] is the observation after step t (padded episodes hold theirs at t = T_i).
    obs = np.concatenate([b.obs, b.next_obs[:, -1:]], axis=1)
    reward = np.where(b.mask, arrays.env_rewards.mean(axis=2), 0.0).astype(np.float32)
    terminated = np.array([bool(ep.is_terminated) for ep in episodes])
    return TeamBatch(obs=obs, actions=b.actions, reward=reward, mask=b.mask,
                     terminated=terminated)


class EpisodeReplay:
    """FIFO ring of ``capacity`` whole episodes, sampled uniformly (QMIX's episode buffer)."""

    def __init__(self, capacity: int, seed: int = 0) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1 episode, got {capacity}")
        self.capacity = int(capacity)
        self.size = 0
        self._next = 0
        self._data: dict[str, np.ndarray] | None = None
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, batch: TeamBatch) -> None:
        if self._data is None:
            self._data = {f.name: np.zeros((self.capacity,) + getattr(batch, f.name).shape[1:],
                                           dtype=getattr(batch, f.name).dtype)
                          for f in fields(TeamBatch)}
        elif self._data["obs"].shape[1:] != batch.obs.shape[1:]:
            raise ValueError(f"replay holds episodes of shape {self._data['obs'].shape[1:]} "
                             f"(T+1, N, D), got {batch.obs.shape[1:]}")
        keep = np.arange(len(batch))[-self.capacity:]
        slots = (self._next + np.arange(len(keep))) % self.capacity
        for name, store in self._data.items():
            store[slots] = getattr(batch, name)[keep]
        self._next = int((self._next + len(keep)) % self.capacity)
        self.size = min(self.capacity, self.size + len(keep))

    def sample(self, n: int) -> TeamBatch:
        if self.size == 0 or self._data is None:
            raise ValueError("the episode replay is empty")
        index = self._rng.integers(0, self.size, size=n)
        return TeamBatch(**{k: v[index] for k, v in self._data.items()})

    def state_dict(self) -> dict:
        data = None if self._data is None else {k: v[: self.size].copy()
                                                for k, v in self._data.items()}
        return {"capacity": self.capacity, "size": self.size, "next": self._next,
                "data": data, "rng": self._rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.__init__(state["capacity"])
        if state["data"] is not None:
            self.add(TeamBatch(**state["data"]))
        self.size, self._next = int(state["size"]), int(state["next"])
        self._rng.bit_generator.state = state["rng"]
