"""``TrackedRun``: one training run (a sweep trial or a ``cast-rllib train``) as an MLflow run.

Opened by a ``trial_id`` tag (found again after a restore or ``--resume``, never duplicated),
named by :func:`~cast_rllib.tracking.metadata.run_name`, nested under a parent run through
``mlflow.parentRunId``. It logs the resolved configuration (flat params + a YAML artifact),
the per-iteration metrics (``step = training_iteration``; a step replayed after a restore is
logged again, the later value is the valid one), ``artifacts/*`` result keys as JSON
artifacts, the nodes it ran on, and the final checkpoint's location as a tag.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import yaml

from cast_rllib.tracking.metadata import (MAX_PARAMS_TAGS_PER_BATCH, MLFLOW_PARENT_RUN_ID,
                                          axis_tags, flat_params, plain, run_name,
                                          version_tags)

METRIC_GROUPS = ("eval", "train", "decomposition", "perf")
EXTRA_METRICS = ("training_iteration", "env_steps", "time_total_s")
CONFIG_ARTIFACT = "resolved_config.yaml"
CHECKPOINT_TAG = "checkpoint"


def find_trial_runs(client, experiment_ids: list[str], trial_id: str) -> list:
    """The run tagged ``trial_id`` in ``experiment_ids`` (a list of at most one)."""
    return client.search_runs(experiment_ids, filter_string=f"tags.trial_id = '{trial_id}'",
                              max_results=1)


def metric_values(result: Mapping[str, Any]) -> dict[str, float]:
    """The result's numeric metric keys (the metric groups plus the iteration counters)."""
    out = {}
    for key, value in result.items():
        if isinstance(key, str) and (key.split("/", 1)[0] in METRIC_GROUPS
                                     or key in EXTRA_METRICS):
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                out[key] = float(value)
    return out


@dataclass
class TrackedRun:
    """An open MLflow run and the client that writes to it."""

    client: Any  # mlflow.tracking.MlflowClient
    run_id: str
    nodes: tuple[str, ...] = ()

    @classmethod
    def open(cls, client, experiment_id: str, *, trial_id: str, axes: Mapping[str, Any],
             resolved: Mapping[str, Any] | None = None, tags: Mapping[str, str] | None = None,
             parent_run_id: str | None = None) -> "TrackedRun":
        """The run tagged ``trial_id`` in the experiment (set RUNNING again), else a new one
        with the name, tags and ``resolved`` config."""
        found = find_trial_runs(client, [experiment_id], trial_id)
        if found:
            run_id = found[0].info.run_id
            client.update_run(run_id, status="RUNNING")
            nodes = tuple(filter(None, found[0].data.tags.get("node_ids", "").split(",")))
            return cls(client, run_id, nodes)
        all_tags = {**version_tags(), **(tags or {}), "trial_id": trial_id, **axis_tags(axes)}
        if parent_run_id:
            all_tags[MLFLOW_PARENT_RUN_ID] = parent_run_id
        run = client.create_run(experiment_id, run_name=run_name(axes),
                                tags=all_tags)
        tracked = cls(client, run.info.run_id)
        if resolved is not None:
            tracked.log_config(resolved)
        return tracked

    def log_config(self, resolved: Mapping[str, Any]) -> None:
        """``resolved`` as flat params (batches of MLflow's 100) and as
        ``resolved_config.yaml``."""
        from mlflow.entities import Param

        params = [Param(k, v) for k, v in sorted(flat_params(resolved).items())]
        for start in range(0, len(params), MAX_PARAMS_TAGS_PER_BATCH):
            self.client.log_batch(self.run_id,
                                  params=params[start:start + MAX_PARAMS_TAGS_PER_BATCH])
        self.client.log_text(self.run_id, yaml.safe_dump(plain(resolved), sort_keys=False),
                             CONFIG_ARTIFACT)

    def log_result(self, result: Mapping[str, Any], step: int) -> None:
        """One iteration's metrics at ``step``, its ``artifacts/NAME`` keys as ``NAME.json``,
        and its ``node_id`` (tag ``node_ids``: every node the run was on, in order)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        for key, value in result.items():
            if isinstance(key, str) and key.startswith("artifacts/"):
                self.client.log_dict(self.run_id, value, key.split("/", 1)[1] + ".json")
        metrics = [Metric(k, v, now, step) for k, v in metric_values(result).items()]
        for start in range(0, len(metrics), 1000):  # MLflow's metrics-per-batch limit
            self.client.log_batch(self.run_id, metrics=metrics[start:start + 1000])
        node = result.get("node_id")
        if node and node not in self.nodes:
            self.nodes = (*self.nodes, str(node))
            self.client.set_tag(self.run_id, "node_ids", ",".join(self.nodes))

    def end(self, status: str = "FINISHED", checkpoint: str | None = None) -> None:
        """Tag the final checkpoint's location (when there is one) and close the run."""
        if checkpoint:
            self.client.set_tag(self.run_id, CHECKPOINT_TAG, str(checkpoint))
        self.client.set_terminated(self.run_id, status)
