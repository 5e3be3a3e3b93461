"""The ``RewardDecomposer`` protocol: what the RLlib connector drives (CAST, CAST-L, CA-T, STAS)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from cast_rllib.decomposition.batch import TrajectoryBatch


@runtime_checkable
class RewardDecomposer(Protocol):
    """A model of per-step, per-agent rewards fitted from episodic returns only."""

    method: str

    def fit(self, batch: TrajectoryBatch, *, trans_steps: int, inv_steps: int,
            batch_size: int) -> dict[str, float]:
        """Continue training on ``batch`` with this budget (the caller's, decision
        "fit-budget"; the connector passes ``inv_steps = 0`` where the model's ``trains_inv``
        is False); return final losses (names are model-specific)."""

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        """Rewards ``[B, T, N]`` for policy learning; 0 at masked steps."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore the model exactly (weights, optimisers, statistics)."""

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`."""
