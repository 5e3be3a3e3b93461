"""The parent run of a sweep: one per experiment, the trial runs nested under it
(``mlflow.parentRunId``, the MLflow UI's convention), found again on ``--resume`` and by the
report, which logs its files there."""

from __future__ import annotations

from collections.abc import Mapping

from cast_rllib.tracking.metadata import version_tags

PARENT_TAG = "sweep_parent"  # "true" on the parent run of a sweep
REPORT_TAG = "report"  # "true" on the run that holds the report's files
REPORT_DIR = "report"  # artifact folder of the report's files on the parent run


def find_sweep_parent(client, experiment_id: str) -> str | None:
    """The run id of the experiment's sweep parent (the first one made), or None."""
    found = client.search_runs([experiment_id], filter_string=f"tags.{PARENT_TAG} = 'true'",
                               order_by=["attributes.start_time ASC"], max_results=1)
    return found[0].info.run_id if found else None


def open_sweep_parent(client, experiment_id: str, sweep: str,
                      tags: Mapping[str, str] | None = None) -> str:
    """The sweep's parent run, set RUNNING: the existing one (a resumed sweep), else a new
    run named ``sweep``."""
    run_id = find_sweep_parent(client, experiment_id)
    if run_id is not None:
        client.update_run(run_id, status="RUNNING")
        return run_id
    run = client.create_run(experiment_id, run_name=sweep,
                            tags={**version_tags(), **(tags or {}), PARENT_TAG: "true",
                                  "sweep": sweep})
    return run.info.run_id


def report_run(client, experiment_id: str) -> tuple[str, bool]:
    """``(run id, created)``: where a report is logged. The sweep's parent run, or (an
    experiment without one, e.g. a store from before parent runs) a new ``report`` run that
    the caller closes."""
    run_id = find_sweep_parent(client, experiment_id)
    if run_id is not None:
        client.set_tag(run_id, REPORT_TAG, "true")
        return run_id, False
    run = client.create_run(experiment_id, run_name="report", tags={REPORT_TAG: "true"})
    return run.info.run_id, True
