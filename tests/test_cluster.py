"""A real 2-node Ray cluster on 127.0.0.1 (head 1 CPU + worker 1 CPU, ``cluster/local.sh``)
with an MLflow server: ``cast-rllib submit`` runs the smoke sweep on both nodes, and the sweep
survives the worker node being killed mid-run without losing or duplicating MLflow runs."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parents[1]
LOCAL_SH = ROOT / "cluster" / "local.sh"
SMOKE = ROOT / "tune_configs" / "smoke.yaml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pids(state: Path) -> dict[str, int]:
    return {p.stem: int(p.read_text()) for p in state.glob("*.pid")}


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    state = tmp_path_factory.mktemp("cluster")
    env = {**os.environ, "CAST_CLUSTER_DIR": str(state), "WORKERS": "1", "HEAD_CPUS": "1",
           "WORKER_CPUS": "1", "RAY_PORT": str(_free_port()),
           "DASHBOARD_PORT": str(_free_port()), "MLFLOW_PORT": str(_free_port()),
           "PORT_BASE": "23000", "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    started: dict[str, int] = {}
    try:
        subprocess.run(["bash", str(LOCAL_SH), "start"], env=env, check=True, timeout=240)
        started = _pids(state)
        values = dict(line.split("=", 1) for line in (state / "env").read_text().split())
        yield {"state": state, "env": env, **values}
    finally:
        started = started or _pids(state)
        subprocess.run(["bash", str(LOCAL_SH), "stop"], env=env, timeout=120)
        for name, pgid in started.items():  # stopped by pid, even if `stop` failed
            if _group_alive(pgid):
                os.killpg(pgid, signal.SIGKILL)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(map(_group_alive, started.values())):
            time.sleep(0.5)  # SIGKILLed processes still count until they are reaped
        assert not [n for n, pgid in started.items() if _group_alive(pgid)]


def _submit(cluster, name: str, storage: Path, **override) -> dict:
    """``cast-rllib submit`` as a user runs it, with the cluster's auth token."""
    env = {**cluster["env"], "RAY_AUTH_TOKEN_PATH": cluster["RAY_AUTH_TOKEN_PATH"]}
    out = subprocess.run(
        [sys.executable, "-m", "cast_rllib.cli", "submit", str(SMOKE), "--address",
         cluster["RAY_ADDRESS"], "--mlflow-uri", cluster["MLFLOW_TRACKING_URI"], "--storage",
         str(storage), "--override", json.dumps({"name": name, **override})],
        env=env, capture_output=True, text=True, timeout=900)
    last = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else "{}"
    return {"returncode": out.returncode, **json.loads(last), "stderr": out.stderr[-2000:]}


def _runs(cluster, experiment: str):
    client = MlflowClient(cluster["MLFLOW_TRACKING_URI"])
    exp = client.get_experiment_by_name(experiment)
    # the trial runs (the sweep's parent run, which nests them, has no trial_id)
    return client, ([] if exp is None else client.search_runs(
        [exp.experiment_id], filter_string="tags.trial_id != ''"))


def test_submit_runs_the_sweep_on_both_nodes(cluster, tmp_path) -> None:
    result = _submit(cluster, "cluster_smoke", tmp_path / "runs", iterations=2)
    assert result["status"] == "SUCCEEDED" and result["returncode"] == 0, result
    client, runs = _runs(cluster, "cluster_smoke")
    assert len(runs) == 4
    assert len({r.data.tags["trial_id"] for r in runs}) == 4
    assert all(r.info.status == "FINISHED" for r in runs)
    (parent,) = client.search_runs([runs[0].info.experiment_id],
                                   filter_string="tags.sweep_parent = 'true'")
    assert {r.data.tags["mlflow.parentRunId"] for r in runs} == {parent.info.run_id}
    nodes = {n for r in runs for n in r.data.tags["node_ids"].split(",")}
    assert len(nodes) == 2  # head and worker both ran trials


def test_sweep_survives_a_killed_worker_node(cluster, tmp_path) -> None:
    name = "cluster_kill"
    outcome: dict = {}
    # one CPU per trial, its fit worker included, so that one trial runs on each node and
    # every trial fits on the node that survives
    job = threading.Thread(target=lambda: outcome.update(
        _submit(cluster, name, tmp_path / "runs", iterations=4, cpus_per_trial=0.5,
                redistribution={"async_fit_cpus": 0.5})))
    job.start()
    deadline = time.monotonic() + 300
    killed = False
    while time.monotonic() < deadline and job.is_alive():
        _, runs = _runs(cluster, name)
        nodes = {r.data.tags.get("node_ids") for r in runs} - {None}
        if len(nodes) >= 2:  # one trial is running on each node
            subprocess.run(["bash", str(LOCAL_SH), "kill-worker", "1"], env=cluster["env"],
                           check=True, timeout=30)
            killed = True
            break
        time.sleep(1.0)
    assert killed, "never saw trials on both nodes"
    job.join(timeout=600)
    assert outcome.get("status") == "SUCCEEDED", outcome
    client, runs = _runs(cluster, name)
    assert len(runs) == 4 and len({r.data.tags["trial_id"] for r in runs}) == 4
    for run in runs:
        assert run.info.status == "FINISHED"
        steps = [m.step for m in client.get_metric_history(run.info.run_id, "training_iteration")]
        assert set(steps) == {1, 2, 3, 4}
