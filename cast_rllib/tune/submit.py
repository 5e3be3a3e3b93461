"""``cast-rllib submit``: run a sweep YAML on a Ray cluster as a Ray Job (Jobs API).

The sweep is validated here first. The job's runtime env ships this checkout's ``cast_rllib``
package (``py_modules``: the cluster runs exactly the submitted code) and a working dir
holding the YAML; the entrypoint is ``python -m cast_rllib.cli sweep ... --address auto``, so
the driver runs on the head node and Tune spreads trials over every node. The tracking store
must be a server every node reaches (``--mlflow-uri http://...`` or ``MLFLOW_TRACKING_URI``): a
file store inside the job's temporary working dir would be lost. Tune's checkpoints go to
``--storage``, which must be shared by all nodes (a path on this machine for
``cluster/local.sh``; NFS or a mounted bucket on a real cluster).
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import cast_rllib
from cast_rllib.tracking.store import TrackingStore
from cast_rllib.tune.schema import load_sweep

TERMINAL = ("SUCCEEDED", "FAILED", "STOPPED")


@dataclass
class SubmitArgs:
    config: str
    address: str
    mlflow_uri: str | None = None
    storage: str = "cast_runs"
    override: dict[str, Any] | None = None
    sets: tuple[str, ...] = ()  # --set items, applied after override
    resume: bool = False
    wait: bool = True
    poll_seconds: float = 1.0


def submit_sweep(args: SubmitArgs, stdout: TextIO | None = None) -> dict[str, Any]:
    """Submit, stream the job's logs to ``stdout`` until it ends (``wait``), return its status."""
    from ray.job_submission import JobSubmissionClient

    stdout = stdout or sys.stdout
    # bad YAML or overrides fail here, not on the cluster
    sweep = load_sweep(args.config, args.override, args.sets)
    mlflow_uri = args.mlflow_uri or os.environ.get("MLFLOW_TRACKING_URI")
    if not mlflow_uri or not mlflow_uri.startswith(("http://", "https://")):
        raise ValueError(f"submit needs an MLflow tracking server that every node reaches "
                         f"(--mlflow-uri http://HOST:PORT or MLFLOW_TRACKING_URI), got "
                         f"{mlflow_uri!r}; cluster/local.sh start runs one")
    TrackingStore.resolve(mlflow_uri).check_reachable()
    storage = args.storage if "://" in args.storage else str(Path(args.storage).resolve())
    workdir = Path(tempfile.mkdtemp(prefix="cast_job_"))
    try:
        shutil.copy(args.config, workdir / "sweep.yaml")
        entrypoint = ["python", "-m", "cast_rllib.cli", "sweep", "sweep.yaml", "--address",
                      "auto", "--mlflow-uri", mlflow_uri, "--storage", storage]
        if args.override:
            entrypoint += ["--override", json.dumps(args.override)]
        for item in args.sets:
            entrypoint += ["--set", item]
        if args.resume:
            entrypoint.append("--resume")
        client = JobSubmissionClient(args.address)
        job_id = client.submit_job(
            entrypoint=shlex.join(entrypoint), entrypoint_num_cpus=0,
            submission_id=f"cast-{sweep.name}-{time.strftime('%Y%m%d-%H%M%S')}",
            runtime_env={"working_dir": str(workdir),
                         "py_modules": [str(Path(cast_rllib.__file__).parent)],
                         "env_vars": {"RAY_AIR_NEW_OUTPUT": "0"}},
            metadata={"sweep": sweep.name, "source": str(args.config)})
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    print(f"submitted {job_id} to {args.address}", file=stdout, flush=True)
    if not args.wait:
        return {"job_id": job_id, "status": str(client.get_job_status(job_id).value)}
    return {"job_id": job_id, "status": _follow(client, job_id, stdout, args.poll_seconds)}


def _follow(client, job_id: str, stdout: TextIO, poll_seconds: float) -> str:
    """Stream new log lines until the job ends; Ctrl-C leaves the job running."""
    printed = 0
    try:
        while True:
            status = str(client.get_job_status(job_id).value)
            logs = client.get_job_logs(job_id)
            if len(logs) > printed:
                stdout.write(logs[printed:])
                stdout.flush()
                printed = len(logs)
            if status in TERMINAL:
                print(f"job {job_id}: {status}", file=stdout, flush=True)
                return status
            time.sleep(poll_seconds)
    except KeyboardInterrupt:
        print(f"\nstopped following; job {job_id} keeps running "
              f"(ray job stop {job_id} to end it)", file=stdout, flush=True)
        raise
