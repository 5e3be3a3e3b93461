"""Ends what a local Ray leaves behind when its driver is killed (Linux).

Ray 2.61's dashboard agent and runtime-env agent outlive a driver killed with SIGKILL (its
raylet and GCS do not), and they ignore SIGTERM. :func:`watch` starts this module as a small
process in its own session that follows the driver's descendants and, once the driver is
gone, SIGKILLs those that are still the same processes (pid and start time), so a pid reused
by another program is never touched. After a normal ``ray.shutdown`` there is nothing left.

    python cast_rllib/ray_reaper.py DRIVER_PID
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

POLL_SECONDS = 1.0


def start_time(pid: int) -> str | None:
    """The process's start time (clock ticks since boot), or None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    return None if fields[0] == "Z" else fields[19]


def descendants(root: int) -> list[int]:
    """Every live descendant of ``root``."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = [], list(children.get(root, []))
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


def is_ray_process(pid: int) -> bool:
    """A process of Ray's (its agents, raylet, GCS, workers, log monitor), by name or path."""
    try:
        comm = Path(f"/proc/{pid}/comm").read_text().strip()
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return False
    return comm.startswith("ray::") or comm in ("raylet", "gcs_server") or "/ray/" in cmdline


def watch(driver: int) -> None:
    """Start the reaper of ``driver``'s Ray processes (a no-op off Linux)."""
    if not Path("/proc/self/stat").exists():
        return
    subprocess.Popen([sys.executable, str(Path(__file__).resolve()), str(driver)],  # stdlib only
                     start_new_session=True, stdin=subprocess.DEVNULL,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def main(argv: list[str]) -> int:
    """Every ``POLL_SECONDS`` note the driver's Ray descendants (pid -> start time); once
    the driver is gone, SIGKILL those still alive as the same processes."""
    driver = int(argv[0])
    born, me = start_time(driver), os.getpid()
    known: dict[int, str] = {}
    while born is not None and start_time(driver) == born:
        for pid in descendants(driver):
            started = start_time(pid)
            if pid != me and started is not None and pid not in known and is_ray_process(pid):
                known[pid] = started
        time.sleep(POLL_SECONDS)
    for pid, started in known.items():
        if start_time(pid) == started:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
