"""A bounded FIFO buffer of complete trajectories (paper: the generative model's replay buffer)."""

from __future__ import annotations

import numpy as np

from cast_rllib.decomposition import TrajectoryBatch


# The default capacity (decision "buffer-size"): every episode of a run to the paper's horizon
# at N=3 (2M env steps = 80k episodes), as the paper's 2e6-trajectory buffer; in agent-episodes
# (memory grows with the agents and their observations), at least 10k episodes.
BUFFER_AGENT_EPISODES = 240_000
MIN_BUFFER_EPISODES = 10_000


def default_capacity(n_agents: int) -> int:
    """Episodes the buffer keeps by default: ``max(10k, 240k / N)`` (80k at N=3, 40k at N=6,
    16k at N=15)."""
    return max(MIN_BUFFER_EPISODES, BUFFER_AGENT_EPISODES // max(1, int(n_agents)))


class TrajectoryBuffer:
    """Ring buffer of ``capacity`` episodes; the oldest are overwritten first.

    Stores ``T + 1`` observations per episode (``next_obs`` is a view of the same array), the
    actions and Q. The horizon grows if a longer episode arrives (shorter ones are padded).
    """

    def __init__(self, capacity: int | None) -> None:
        """``capacity`` episodes; None: :func:`default_capacity` of the first batch's agents."""
        if capacity is not None and capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        self.capacity = None if capacity is None else int(capacity)
        self.size = 0
        self._next = 0
        self.evicted = 0  # episodes overwritten so far (0: the slots are in insertion order)
        self._obs: np.ndarray | None = None  # [C, T+1, N, D]
        self._actions: np.ndarray | None = None  # [C, T, N]
        self._q = np.zeros(self.capacity or 0, dtype=np.float32)
        self._lengths = np.zeros(self.capacity or 0, dtype=np.int64)

    def __len__(self) -> int:
        return self.size

    def add(self, batch: TrajectoryBatch) -> None:
        b, t, n, d = batch.obs.shape
        if self.capacity is None:
            self.capacity = default_capacity(n)
            self._q = np.zeros(self.capacity, dtype=np.float32)
            self._lengths = np.zeros(self.capacity, dtype=np.int64)
        if self._obs is None:
            self._obs = np.zeros((self.capacity, t + 1, n, d), dtype=np.float32)
            self._actions = np.zeros((self.capacity, t, n), dtype=np.int64)
        elif self._obs.shape[2:] != (n, d):
            raise ValueError(f"buffer holds episodes of {self._obs.shape[2:]} (agents, obs dim), "
                             f"got {(n, d)}")
        elif t > self._actions.shape[1]:
            self._grow(t)
        t_buf = self._actions.shape[1]
        next_obs = batch.next_obs if batch.next_obs is not None else batch.obs
        for start in range(0, b, self.capacity):  # a batch larger than the buffer keeps its tail
            chunk = slice(start, min(b, start + self.capacity))
            k = chunk.stop - chunk.start
            slots = (self._next + np.arange(k)) % self.capacity
            obs = np.zeros((k, t_buf + 1, n, d), dtype=np.float32)
            obs[:, :t] = batch.obs[chunk]
            lengths = batch.lengths[chunk]
            # the observation after the last real step
            obs[np.arange(k), lengths] = next_obs[chunk][np.arange(k), lengths - 1]
            acts = np.zeros((k, t_buf, n), dtype=np.int64)
            acts[:, :t] = np.where(batch.mask[chunk][..., None], batch.actions[chunk], 0)
            self._obs[slots] = obs
            self._actions[slots] = acts
            self._q[slots] = batch.episode_return[chunk]
            self._lengths[slots] = lengths
            self._next = int((self._next + k) % self.capacity)
            self.evicted += max(0, self.size + k - self.capacity)
            self.size = min(self.capacity, self.size + k)

    def _grow(self, t: int) -> None:
        obs = np.zeros(self._obs.shape[:1] + (t + 1,) + self._obs.shape[2:], dtype=np.float32)
        obs[:, : self._obs.shape[1]] = self._obs
        acts = np.zeros((self.capacity, t) + self._actions.shape[2:], dtype=np.int64)
        acts[:, : self._actions.shape[1]] = self._actions
        self._obs, self._actions = obs, acts

    def as_batch(self) -> TrajectoryBatch:
        """All stored episodes as one batch (views, no copy of the observations)."""
        if self.size == 0 or self._obs is None:
            raise ValueError("the trajectory buffer is empty")
        s, t = self.size, self._actions.shape[1]
        mask = np.arange(t)[None, :] < self._lengths[:s, None]
        return TrajectoryBatch(obs=self._obs[:s, :t], actions=self._actions[:s],
                               episode_return=self._q[:s], mask=mask, next_obs=self._obs[:s, 1:])

    def latest(self, k: int) -> TrajectoryBatch:
        """The ``k`` most recently added episodes (fewer if the buffer holds fewer), newest
        first."""
        k = min(int(k), self.size)
        if k < 1:
            raise ValueError("the trajectory buffer is empty")
        return self.as_batch().select((self._next - 1 - np.arange(k)) % self.size)

    def episodes(self, start: int, stop: int | None = None) -> TrajectoryBatch:
        """The episodes in slots ``start..stop-1`` (insertion order while nothing has been
        evicted), e.g. those added since a background fit started."""
        return self.as_batch().select(np.arange(int(start), self.size if stop is None
                                                else int(stop)))

    def state_dict(self, size: int | None = None, horizon: int | None = None) -> dict:
        """The buffer's state; with ``size`` (and ``horizon``) the state it had when it held
        its first ``size`` episodes of at most ``horizon`` steps -- known only while nothing
        has been evicted (``ValueError`` otherwise), as a background fit's replay needs."""
        s = self.size if size is None else int(size)
        if size is not None and (self.evicted or not 0 <= s <= self.size):
            raise ValueError(f"the buffer's first {s} episodes are not all there any more "
                             f"({self.size} held, {self.evicted} evicted)")
        t = self.horizon if horizon is None else int(horizon)
        return {
            "capacity": self.capacity, "size": s, "evicted": self.evicted,
            "next": self._next if size is None else s % (self.capacity or 1),
            "obs": None if self._obs is None else self._obs[:s, : t + 1].copy(),
            "actions": None if self._actions is None else self._actions[:s, :t].copy(),
            "q": self._q[:s].copy(), "lengths": self._lengths[:s].copy(),
        }

    @property
    def horizon(self) -> int:
        """The steps each stored episode has room for (0 before the first)."""
        return 0 if self._actions is None else int(self._actions.shape[1])

    def load_state_dict(self, state: dict) -> None:
        self.__init__(state["capacity"])
        if self.capacity is None:  # saved before its first episode
            return
        s = int(state["size"])
        if state["obs"] is not None:
            self._obs = np.zeros((self.capacity,) + state["obs"].shape[1:], dtype=np.float32)
            self._actions = np.zeros((self.capacity,) + state["actions"].shape[1:], dtype=np.int64)
            self._obs[:s], self._actions[:s] = state["obs"], state["actions"]
        self._q[:s], self._lengths[:s] = state["q"], state["lengths"]
        self.size, self._next = s, int(state["next"])
        # a state saved before the count existed: unknown once full, so taken as evicted
        self.evicted = int(state.get("evicted", int(s == self.capacity)))
