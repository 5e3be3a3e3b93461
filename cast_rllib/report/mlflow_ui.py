"""Serve an MLflow store to a browser: ``mlflow server`` on 127.0.0.1, for as long as a
``with`` block runs, then stopped with every process it started."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

HOST = "127.0.0.1"


def free_port(host: str = HOST) -> int:
    """A TCP port that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


@dataclass(frozen=True)
class MlflowUI:
    """A running MLflow server: its base URL and its process (the leader of its own
    process group)."""

    url: str
    process: subprocess.Popen
    log: Path


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url + "/health", timeout=5) as response:
            return response.status == 200
    except (urllib.error.URLError, OSError):
        return False


def _stop(process: subprocess.Popen, grace: float) -> None:
    """SIGTERM the server's process group, SIGKILL it after ``grace`` seconds."""
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, grace)):
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            pass
        try:
            process.wait(timeout=wait)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline:  # the group's other members (workers)
                os.killpg(process.pid, 0)
                time.sleep(0.1)
        except ProcessLookupError:
            return
        except subprocess.TimeoutExpired:
            continue


@contextmanager
def mlflow_ui(backend_store_uri: str, *, port: int | None = None, timeout: float = 120.0,
              grace: float = 15.0) -> Iterator[MlflowUI]:
    """Run ``mlflow server`` (one worker) against ``backend_store_uri`` on 127.0.0.1 until the
    block ends; waits at most ``timeout`` seconds for it to answer ``/health``. Artifacts are
    read where the runs say they are (the server does not serve uploads)."""
    port = port or free_port()
    workdir = Path(tempfile.mkdtemp(prefix="cast_mlflow_ui_"))
    log = workdir / "server.log"
    command = [sys.executable, "-m", "mlflow", "server", "--host", HOST, "--port", str(port),
               "--workers", "1", "--backend-store-uri", backend_store_uri,
               "--no-serve-artifacts", "--default-artifact-root", (workdir / "artifacts").as_uri()]
    # no job runner (8 huey consumers, for GenAI jobs): browsing runs needs none
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    with open(log, "wb") as out:
        process = subprocess.Popen(command, cwd=workdir, env=env, stdout=out,
                                   stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   start_new_session=True)
    url = f"http://{HOST}:{port}"
    try:
        deadline = time.monotonic() + timeout
        while not _answers(url):
            if process.poll() is not None:
                raise RuntimeError(f"mlflow server exited ({process.returncode}): "
                                   f"{log.read_text()[-2000:]}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"mlflow server did not answer {url} within {timeout} s: "
                                   f"{log.read_text()[-2000:]}")
            time.sleep(0.5)
        yield MlflowUI(url=url, process=process, log=log)
    finally:
        _stop(process, grace)
        shutil.rmtree(workdir, ignore_errors=True)
