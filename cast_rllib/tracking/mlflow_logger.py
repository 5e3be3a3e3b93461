"""``MLflowTrialLogger``: one MLflow run per Tune trial, kept across retries and restores.

Ray's stock ``MLflowLoggerCallback`` opens a second run when a trial is restored (notes §7).
This callback looks the trial's run up by its ``trial_id`` tag and logs into it again, so a
killed-and-resumed sweep still has exactly one run per trial. Metrics are logged with
``step = training_iteration``; an iteration replayed after a restore is logged again and the
later value is the valid one (the report keeps the last value per step).

Result keys starting with ``artifacts/`` (e.g. the learned causal mask) are written as JSON
artifacts of the run instead of metrics.
"""

from __future__ import annotations

import json
import time
from typing import Any

from ray.tune.experiment import Trial
from ray.tune.logger import LoggerCallback

METRIC_GROUPS = ("eval", "train", "decomposition", "perf")
EXTRA_METRICS = ("training_iteration", "env_steps", "time_total_s")
TAG_AXES = ("method", "n_predators", "variant", "seed", "sign")


def flatten(prefix: str, value: Any, out: dict[str, str]) -> dict[str, str]:
    if isinstance(value, dict):
        for k, v in value.items():
            flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out[prefix] = json.dumps(value) if isinstance(value, (list, tuple)) else str(value)
    return out


class MLflowTrialLogger(LoggerCallback):
    def __init__(self, tracking_uri: str, experiment_name: str, artifact_root: str | None = None,
                 tags: dict[str, str] | None = None) -> None:
        self.tracking_uri = tracking_uri
        self.experiment_name = experiment_name
        self.artifact_root = artifact_root
        self.tags = dict(tags or {})
        self._client = None
        self._experiment_id: str | None = None
        self._runs: dict[str, str] = {}
        self._nodes: dict[str, list[str]] = {}  # run id -> node ids seen (tag "node_ids")

    def __getstate__(self) -> dict[str, Any]:  # Tune pickles callbacks with the run config
        state = dict(self.__dict__)
        state["_client"], state["_runs"], state["_nodes"] = None, {}, {}
        return state

    # ------------------------------------------------------------------ setup
    @property
    def client(self):
        if self._client is None:
            from mlflow.tracking import MlflowClient

            self._client = MlflowClient(self.tracking_uri)
            exp = self._client.get_experiment_by_name(self.experiment_name)
            self._experiment_id = (exp.experiment_id if exp is not None else
                                   self._client.create_experiment(
                                       self.experiment_name, artifact_location=self.artifact_root))
        return self._client

    def run_id_for(self, trial: Trial) -> str:
        if trial.trial_id in self._runs:
            return self._runs[trial.trial_id]
        client = self.client
        found = client.search_runs([self._experiment_id],
                                   filter_string=f"tags.trial_id = '{trial.trial_id}'")
        if found:
            run_id = found[0].info.run_id
            client.update_run(run_id, status="RUNNING")
        else:
            axes = trial.config.get("trial", {})
            tags = {**self.tags, "trial_id": trial.trial_id, "trial_name": str(trial),
                    "sweep": self.experiment_name,
                    **{k: str(axes[k]) for k in TAG_AXES if k in axes}}
            run = client.create_run(self._experiment_id, run_name=str(trial), tags=tags)
            run_id = run.info.run_id
            params = flatten("", trial.config, {})
            from mlflow.entities import Param

            items = [Param(k, v[:6000]) for k, v in sorted(params.items())]
            for start in range(0, len(items), 100):
                client.log_batch(run_id, params=items[start:start + 100])
        self._runs[trial.trial_id] = run_id
        return run_id

    # -------------------------------------------------------------- callbacks
    def log_trial_start(self, trial: Trial) -> None:
        self.run_id_for(trial)

    def log_trial_result(self, iteration: int, trial: Trial, result: dict) -> None:
        from mlflow.entities import Metric

        run_id = self.run_id_for(trial)
        step = int(result.get("training_iteration", iteration))
        now = int(time.time() * 1000)
        metrics = []
        for key, value in result.items():
            if not isinstance(key, str):
                continue
            if key.startswith("artifacts/"):
                self.client.log_dict(run_id, value, key.split("/", 1)[1] + ".json")
                continue
            if key.split("/", 1)[0] in METRIC_GROUPS or key in EXTRA_METRICS:
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    metrics.append(Metric(key, float(value), now, step))
        if metrics:
            self.client.log_batch(run_id, metrics=metrics)
        node = result.get("node_id")
        if node and node not in self._nodes.setdefault(run_id, []):
            self._nodes[run_id].append(node)  # every node the trial ran on, in order
            self.client.set_tag(run_id, "node_ids", ",".join(self._nodes[run_id]))

    def log_trial_end(self, trial: Trial, failed: bool = False) -> None:
        run_id = self.run_id_for(trial)
        self.client.set_terminated(run_id, "FAILED" if failed else "FINISHED")
