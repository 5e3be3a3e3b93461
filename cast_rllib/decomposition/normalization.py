"""Running feature statistics (Chan et al.'s parallel update), stored in model state dicts."""

from __future__ import annotations

import numpy as np


class RunningMoments:
    """Per-feature running mean and variance over all rows ever seen."""

    def __init__(self, n_features: int) -> None:
        self.count = 0.0
        self.mean = np.zeros(n_features, dtype=np.float64)
        self.m2 = np.zeros(n_features, dtype=np.float64)

    def update(self, rows: np.ndarray) -> None:
        """Add ``rows [M, F]`` to the statistics."""
        rows = np.asarray(rows, dtype=np.float64).reshape(-1, self.mean.shape[0])
        m = rows.shape[0]
        if m == 0:
            return
        batch_mean = rows.mean(axis=0)
        batch_m2 = ((rows - batch_mean) ** 2).sum(axis=0)
        total = self.count + m
        delta = batch_mean - self.mean
        self.mean = self.mean + delta * (m / total)
        self.m2 = self.m2 + batch_m2 + delta**2 * (self.count * m / total)
        self.count = total

    def std(self, eps: float) -> np.ndarray:
        var = self.m2 / self.count if self.count > 0 else np.ones_like(self.m2)
        return np.maximum(np.sqrt(var), eps)

    def state_dict(self) -> dict:
        return {"count": self.count, "mean": self.mean.copy(), "m2": self.m2.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.count = float(state["count"])
        self.mean = np.array(state["mean"], dtype=np.float64)
        self.m2 = np.array(state["m2"], dtype=np.float64)
