"""Distributed overhead: trials per hour of the smoke sweep submitted as a Ray Job to
``cluster/local.sh`` clusters of the same total CPUs -- 1 node x 2 CPUs vs 2 nodes x 1 CPU --
run one after the other on this machine (prints a markdown table).

    python benchmarks/cluster_throughput.py [--iterations 4] [--repeats 1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYOUTS = {"1 node x 2 CPUs": {"WORKERS": "0", "HEAD_CPUS": "2"},
           "2 nodes x 1 CPU": {"WORKERS": "1", "HEAD_CPUS": "1", "WORKER_CPUS": "1"}}


def run_layout(layout: dict[str, str], iterations: int, tag: str) -> tuple[float, int]:
    state = Path(tempfile.mkdtemp(prefix="cast_bench_cluster_"))
    env = {**os.environ, **layout, "CAST_CLUSTER_DIR": str(state),
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    local = ["bash", str(ROOT / "cluster" / "local.sh")]
    try:
        subprocess.run(local + ["start"], env=env, check=True, capture_output=True, timeout=300)
        values = dict(line.split("=", 1) for line in (state / "env").read_text().split())
        env.update(values)
        start = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-m", "cast_rllib.cli", "submit", str(ROOT / "tune_configs" /
             "smoke.yaml"), "--address", values["RAY_ADDRESS"], "--storage", str(state / "runs"),
             "--override", json.dumps({"name": f"bench_{tag}", "iterations": iterations})],
            env=env, capture_output=True, text=True, timeout=3600)
        seconds = time.perf_counter() - start
        status = json.loads(out.stdout.strip().splitlines()[-1])["status"]
        if status != "SUCCEEDED":
            raise RuntimeError(f"job ended {status}: {out.stdout[-2000:]}")
        return seconds, 4
    finally:
        subprocess.run(local + ["stop"], env=env, capture_output=True, timeout=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    print(f"smoke sweep: 4 trials x {args.iterations} iterations, submitted with cast-rllib "
          "submit (wall time from submit to SUCCEEDED)\n")
    print("| layout | wall s | trials/hour | x 1 node |\n|---|---|---|---|")
    base = None
    for name, layout in LAYOUTS.items():
        times = [run_layout(layout, args.iterations, f"{i}_{layout['WORKERS']}")[0]
                 for i in range(args.repeats)]
        seconds = min(times)
        rate = 4 * 3600 / seconds
        base = base or rate
        print(f"| {name} | {seconds:.0f} | {rate:.0f} | {rate / base:.2f} |", flush=True)


if __name__ == "__main__":
    main()
