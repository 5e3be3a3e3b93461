"""``MLflowTrialLogger``: one MLflow run per Tune trial, kept across retries and restores.

Ray 2.61's stock ``MLflowLoggerCallback`` opens a second run when a trial is restored.
This callback looks the trial's run up by its ``trial_id`` tag and logs into it again, so a
killed-and-resumed sweep still has exactly one run per trial (:class:`TrackedRun`). Every
trial run is named for its axes (``cast N=3 nonlinear seed 0 sign +1``) and nested under the
sweep's parent run (``mlflow.parentRunId``); it gets the trial's resolved configuration
(``resolve(trial.config)``: flat params and ``resolved_config.yaml``) and, when it ends, the
location of its last checkpoint as the ``checkpoint`` tag.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ray.tune.experiment import Trial
from ray.tune.logger import LoggerCallback

from cast_rllib.tracking.metadata import TAG_AXES
from cast_rllib.tracking.parent import open_sweep_parent
from cast_rllib.tracking.run import EXTRA_METRICS, METRIC_GROUPS, TrackedRun
from cast_rllib.tracking.store import TrackingStore

__all__ = ["EXTRA_METRICS", "METRIC_GROUPS", "MLflowTrialLogger", "TAG_AXES"]


class MLflowTrialLogger(LoggerCallback):
    """Args:
        tracking_uri, experiment_name, artifact_root: where the runs go (the experiment is
            created with ``artifact_root`` if missing).
        tags: tags of every trial run (and of the sweep's parent run).
        resolve: trial config -> the resolved configuration logged as params (a module-level
            function: Tune pickles this callback); None logs the trial config as given.
    """

    def __init__(self, tracking_uri: str, experiment_name: str, artifact_root: str | None = None,
                 tags: dict[str, str] | None = None,
                 resolve: Callable[[dict[str, Any]], dict[str, Any]] | None = None) -> None:
        self.tracking_uri = tracking_uri
        self.experiment_name = experiment_name
        self.artifact_root = artifact_root
        self.tags = dict(tags or {})
        self.resolve = resolve
        self._client = None
        self._experiment_id: str | None = None
        self._parent_id: str | None = None
        self._runs: dict[str, TrackedRun] = {}
        self._open: set[str] = set()  # trials with results logged and no end yet

    def __getstate__(self) -> dict[str, Any]:  # Tune pickles callbacks with the run config
        state = dict(self.__dict__)
        state.update(_client=None, _experiment_id=None, _parent_id=None, _runs={}, _open=set())
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        # a callback pickled into an experiment's state by an older version lacks newer fields
        self.__dict__.update({"resolve": None, "_open": set(), **state})

    # ------------------------------------------------------------------ setup
    @property
    def client(self):
        if self._client is None:
            from mlflow.tracking import MlflowClient

            store = TrackingStore(self.tracking_uri, self.artifact_root)
            self._client = MlflowClient(self.tracking_uri)
            self._experiment_id = store.experiment_id(self._client, self.experiment_name)
            self._parent_id = open_sweep_parent(self._client, self._experiment_id,
                                                self.experiment_name, self.tags)
        return self._client

    def run_for(self, trial: Trial) -> TrackedRun:
        if trial.trial_id not in self._runs:
            client = self.client
            self._runs[trial.trial_id] = TrackedRun.open(
                client, self._experiment_id, trial_id=trial.trial_id,
                axes=trial.config.get("trial", {}),
                resolved=self.resolve(trial.config) if self.resolve else trial.config,
                tags={**self.tags, "trial_name": str(trial), "sweep": self.experiment_name},
                parent_run_id=self._parent_id)
        return self._runs[trial.trial_id]

    def run_id_for(self, trial: Trial) -> str:
        return self.run_for(trial).run_id

    # -------------------------------------------------------------- callbacks
    def log_trial_start(self, trial: Trial) -> None:
        self.run_for(trial)

    def log_trial_result(self, iteration: int, trial: Trial, result: dict) -> None:
        self.run_for(trial).log_result(result, int(result.get("training_iteration", iteration)))
        self._open.add(trial.trial_id)

    def log_trial_end(self, trial: Trial, failed: bool = False) -> None:
        self._open.discard(trial.trial_id)
        checkpoint = trial.checkpoint
        self.run_for(trial).end("FAILED" if failed else "FINISHED",
                                checkpoint=checkpoint.path if checkpoint is not None else None)

    def on_experiment_end(self, trials: list[Trial], **info) -> None:
        """Close the sweep's parent run: FAILED if a trial errored; KILLED if the experiment
        ended before its trials did (Ctrl-C: Tune saves its state, marks the running trials
        TERMINATED without ending them, leaves the pending ones PENDING; their runs stay
        RUNNING for ``--resume``); else FINISHED."""
        if any(t.status == Trial.ERROR for t in trials):
            status = "FAILED"
        elif self._open or any(t.status != Trial.TERMINATED for t in trials):
            status = "KILLED"
        else:
            status = "FINISHED"
        self.client.set_terminated(self._parent_id, status)
