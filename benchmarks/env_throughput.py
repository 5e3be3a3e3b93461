"""Env steps/s of cast_rllib's PredatorPreyEnv vs mpe2 simple_tag_v3, side by side.

Random predator actions, 25-step episodes with resets. mpe2 gets random actions for every agent
(it has no scripted prey); ours is timed with ``prey_policy="random"`` (like for like) and with
the default scripted ``"flee"`` prey. Prints a markdown table; the ratios are the figure of
merit (absolute speeds vary by machine and load).

    python benchmarks/env_throughput.py [--steps 20000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from mpe2 import simple_tag_v3

from cast_rllib.envs import PredatorPreyEnv, preset_for


def steps_per_second_ours(n: int, steps: int, prey_policy: str, seed: int = 0) -> float:
    env = PredatorPreyEnv(n_predators=n, seed=seed, prey_policy=prey_policy)
    rng = np.random.default_rng(seed)
    acts = rng.integers(0, 5, size=(steps, n))
    env.reset()
    agents = env.possible_agents
    start = time.perf_counter()
    for t in range(steps):
        _, _, terms, _, _ = env.step(dict(zip(agents, acts[t].tolist())))
        if terms[agents[0]]:
            env.reset()
    return steps / (time.perf_counter() - start)


def steps_per_second_mpe2(n: int, steps: int, seed: int = 0) -> float:
    p = preset_for(n)
    env = simple_tag_v3.parallel_env(num_good=p.n_prey, num_adversaries=n,
                                     num_obstacles=p.n_landmarks, max_cycles=25)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    agents = list(env.possible_agents)
    acts = rng.integers(0, 5, size=(steps, len(agents)))
    start = time.perf_counter()
    for t in range(steps):
        env.step(dict(zip(agents, acts[t].tolist())))
        if not env.agents:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print("| N (pred/prey/landmarks) | ours, random prey | ours, flee prey | mpe2 | ratio random "
          "| ratio flee |")
    print("|---|---|---|---|---|---|")
    for n in (3, 6, 15):
        p = preset_for(n)
        mpe_steps = max(2000, args.steps // (1 if n == 3 else 4 if n == 6 else 20))
        rand = max(steps_per_second_ours(n, args.steps, "random") for _ in range(args.repeats))
        flee = max(steps_per_second_ours(n, args.steps, "flee") for _ in range(args.repeats))
        ref = max(steps_per_second_mpe2(n, mpe_steps) for _ in range(args.repeats))
        print(f"| {n}/{p.n_prey}/{p.n_landmarks} | {rand:,.0f} | {flee:,.0f} | {ref:,.0f} "
              f"| {rand / ref:.1f}x | {flee / ref:.1f}x |", flush=True)


if __name__ == "__main__":
    main()
