"""What a local Ray started by the project exposes: every socket it listens on outside
loopback refuses a client without the session's token (Linux: reads /proc)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from proc_sockets import LOOPBACK, listening_sockets, process_tree

pytestmark = pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")

DRIVER = textwrap.dedent("""
    import os, sys, time
    import ray
    from cast_rllib.ray_session import ensure_ray

    ensure_ray()

    @ray.remote
    def pid():
        return os.getpid()

    ray.get([pid.remote() for _ in range(2)])  # workers up and listening
    print(ray.get_runtime_context().gcs_address, os.environ["RAY_AUTH_TOKEN_PATH"], flush=True)
    sys.stdin.readline()  # hold the session until the test is done
""")


def _host(address: str) -> str:
    """A host to reach a socket bound to ``address`` (/proc's hex) from this machine."""
    if len(address) == 8 and address != "00000000":  # IPv4, little-endian
        return socket.inet_ntoa(bytes.fromhex(address)[::-1])
    if len(address) == 32 and address.strip("0"):  # IPv6: four little-endian words
        raw = b"".join(bytes.fromhex(address[i:i + 8])[::-1] for i in range(0, 32, 8))
        return f"[{socket.inet_ntop(socket.AF_INET6, raw)}]"
    return "127.0.0.1"  # a wildcard: every interface, loopback included


def _http_status(address: str, port: int, token: str | None) -> int | str:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    url = f"http://{_host(address)}:{port}/"
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers),
                                    timeout=5) as r:
            return r.status
    except urllib.error.HTTPError as err:
        return err.code
    except Exception as err:  # a gRPC (HTTP/2) server does not speak HTTP/1
        return type(err).__name__


def test_local_ray_refuses_clients_without_the_session_token() -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    driver = subprocess.Popen([sys.executable, "-c", DRIVER], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env)
    try:
        gcs, token_path = driver.stdout.readline().split()
        token = Path(token_path).read_text().strip()
        assert oct(Path(token_path).stat().st_mode & 0o777) == "0o600"
        time.sleep(1.0)
        sockets = listening_sockets(process_tree(driver.pid))
        exposed = [s for s in sockets if s[1] not in LOOPBACK]
        assert exposed, "expected Ray 2.61's servers on all interfaces (see decision)"
        grpc = []
        for name, address, port in exposed:
            status = _http_status(address, port, None)
            if isinstance(status, int):  # an HTTP agent: refused without, served with the token
                assert status == 401, (name, port, status)
                assert _http_status(address, port, token) != 401, (name, port)
            else:  # a gRPC server answers HTTP/1 with an HTTP/2 frame
                assert status in ("BadStatusLine", "RemoteDisconnected"), (name, port, status)
                grpc.append(name)
        assert "gcs_server" in grpc
        probe = subprocess.run(
            [sys.executable, "-c", f"import ray; ray.init(address={gcs!r}); print('CONNECTED')"],
            env=env, capture_output=True, text=True, timeout=120)
        assert probe.returncode != 0 and "CONNECTED" not in probe.stdout
        assert "AuthenticationError" in probe.stderr
    finally:
        driver.communicate("\n", timeout=120)
    assert not Path(token_path).exists()  # removed with the session


def test_a_killed_driver_leaves_no_ray_process_behind() -> None:
    """Ray 2.61's dashboard and runtime-env agents outlive a SIGKILLed driver (and ignore
    SIGTERM); the reaper that ensure_ray starts ends them."""
    import signal

    from cast_rllib.ray_reaper import start_time

    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    driver = subprocess.Popen([sys.executable, "-c", DRIVER], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env,
                              start_new_session=True)
    driver.stdout.readline()
    time.sleep(2.0)  # past the reaper's first look at the session
    tree = {pid: start_time(pid) for pid in process_tree(driver.pid) - {driver.pid}}
    names = {Path(f"/proc/{pid}/comm").read_text().strip() for pid in tree}
    assert {"raylet", "gcs_server"} <= names and any("DashboardA" in n for n in names)
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    deadline = time.time() + 30
    alive = tree
    while time.time() < deadline:
        alive = {pid: t for pid, t in tree.items() if start_time(pid) == t}
        if not alive:
            break
        time.sleep(0.5)
    assert not alive, [Path(f"/proc/{pid}/comm").read_text().strip() for pid in alive]


def test_an_algorithm_built_in_a_plain_script_starts_the_authenticated_ray() -> None:
    """RLlib starts a Ray of its own (dashboard included, no token) when none runs; the
    project's algorithm starts the project's instead."""
    script = textwrap.dedent("""
        import os, ray
        from cast_rllib.algorithms import cast_ppo_config
        algo = cast_ppo_config(method="gt", ppo={"evaluation_interval": 0}).build_algo()
        print(ray.is_initialized(), os.environ.get("RAY_AUTH_MODE"))
        algo.stop()
    """)
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300, check=True).stdout.split()
    assert out[-2:] == ["True", "token"]
