"""``ExactSetStateMixin``: ``Algorithm.set_state`` that restores an in-memory state as a
restore from files does (decision "exact-resume").

Ray 2.61's ``Algorithm.set_state`` gets two things wrong for ``algo.set_state(
other.get_state())``: it syncs the env runners' lifetime env-step count from its metrics
before it has set the metrics (so the local runner's count goes back to 0, and with it an
exploration schedule that reads it, such as QMIX's epsilon), and it hands the local
evaluation runner the *training* runner's state. ``restore_from_path`` is not affected: it
loads each component from its own folder.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.core import COMPONENT_EVAL_ENV_RUNNER, COMPONENT_METRICS_LOGGER


class ExactSetStateMixin:
    """Put before the RLlib ``Algorithm`` class in the bases."""

    def set_state(self, state: dict[str, Any]) -> None:
        if COMPONENT_METRICS_LOGGER in state:  # first, so that the runners' sync reads it
            self.metrics.set_state(state[COMPONENT_METRICS_LOGGER])
        super().set_state(state)
        eval_runner = getattr(self, "eval_env_runner", None)
        if eval_runner is not None and COMPONENT_EVAL_ENV_RUNNER in state:
            eval_runner.set_state(state[COMPONENT_EVAL_ENV_RUNNER])
