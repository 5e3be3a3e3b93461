"""``ExactSetStateMixin``: an algorithm state that restores a run exactly, in memory or from
files (decision "exact-resume").

Ray 2.61's ``Algorithm.set_state`` gets two things wrong for ``algo.set_state(
other.get_state())``: it syncs the env runners' lifetime env-step count from its metrics
before it has set the metrics (so the local runner's count goes back to 0, and with it an
exploration schedule that reads it, such as QMIX's epsilon), and it hands the local
evaluation runner the *training* runner's state. ``restore_from_path`` is not affected: it
loads each component from its own folder.

Its state holds the local runners only; remote ones (``num_env_runners`` or
``evaluation_num_env_runners`` >= 1) would come back with fresh generators. The mixin adds
each remote runner's random state (``CountingMultiAgentEnvRunner.rng_state``: its sub-envs'
and its process's generators) by worker index, and loads them back into the runners of the
same index.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.core import COMPONENT_EVAL_ENV_RUNNER, COMPONENT_METRICS_LOGGER
from ray.rllib.env.env_runner_group import EnvRunnerGroup

REMOTE_RNG_KEY = "cast_remote_runners_rng"  # {group: {worker_index: rng_state}}


def _remote_rng_states(group: EnvRunnerGroup | None) -> dict[int, Any]:
    """``{worker_index: rng_state}`` of the group's healthy remote runners that keep one."""
    if group is None or not group.num_remote_env_runners():
        return {}
    pairs = group.foreach_env_runner(
        lambda r: (r.worker_index, r.rng_state() if hasattr(r, "rng_state") else None),
        local_env_runner=False)
    return {index: rng for index, rng in pairs if rng is not None}


def _set_remote_rng_states(group: EnvRunnerGroup | None, states: dict[int, Any]) -> None:
    if group is None or not states or not group.num_remote_env_runners():
        return

    def load(runner) -> None:
        if runner.worker_index in states and hasattr(runner, "set_rng_state"):
            runner.set_rng_state(states[runner.worker_index])

    group.foreach_env_runner(load, local_env_runner=False)


class ExactSetStateMixin:
    """Put before the RLlib ``Algorithm`` class in the bases."""

    def _runner_groups(self) -> dict[str, EnvRunnerGroup | None]:
        return {"training": getattr(self, "env_runner_group", None),
                "evaluation": getattr(self, "eval_env_runner_group", None)}

    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict[str, Any]:
        state = super().get_state(components, not_components=not_components, **kwargs)
        if self._check_component(REMOTE_RNG_KEY, components, not_components):
            remote = {name: _remote_rng_states(group)
                      for name, group in self._runner_groups().items()}
            if any(remote.values()):
                state[REMOTE_RNG_KEY] = remote
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        if COMPONENT_METRICS_LOGGER in state:  # first, so that the runners' sync reads it
            self.metrics.set_state(state[COMPONENT_METRICS_LOGGER])
        super().set_state(state)
        eval_runner = getattr(self, "eval_env_runner", None)
        if eval_runner is not None and COMPONENT_EVAL_ENV_RUNNER in state:
            eval_runner.set_state(state[COMPONENT_EVAL_ENV_RUNNER])
        for name, group in self._runner_groups().items():
            _set_remote_rng_states(group, state.get(REMOTE_RNG_KEY, {}).get(name, {}))
