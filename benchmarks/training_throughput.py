"""End-to-end PPO training throughput (env steps per wall second), side by side in one run.

Rows, for N = 3/6/15 predators (nonlinear episodic Predator-Prey):

* ``anchor``: plain RLlib PPO (stock learner, stock EnvRunner) on mpe2 ``simple_tag_v3``
  wrapped predators-only (random prey), 10 envs per runner, minibatch 250 x 5 epochs,
  2000 env steps per iteration -- the reference configuration of the notes;
* ``gt``: ``cast_ppo_config`` with ground-truth individual rewards (no reward model);
* ``cast, fit_every M``: the same with the CAST reward model, synchronous fits every M
  iterations;
* ``cast async, fit_every M``: pipelined background fits (``async_fit=True``: the fit started
  at iteration k is swapped in at k + M).

All ``cast_ppo_config`` rows use its defaults (80 envs per runner, minibatch 500 x 3 epochs,
2000 env steps per iteration, fits of 50 + 60 updates of 512 episodes) and no evaluation.
Each row: two warm-up iterations (they hold the first, synchronous fit), then ``--iterations``
timed iterations, a multiple of every M so that each row pays for its share of fits.

    python benchmarks/training_throughput.py [--iterations 40] [--n 3 6 15] [--fit-every 10 20]
        [--rows gt "cast async"]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from mpe2 import simple_tag_v3
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.tune.registry import register_env

from cast_rllib.algorithms import cast_ppo_config
from cast_rllib.envs import preset_for


class Mpe2Predators(MultiAgentEnv):
    """mpe2 simple_tag_v3 with only the adversaries exposed (random prey), episodic Q."""

    def __init__(self, config=None) -> None:
        super().__init__()
        n = int((config or {}).get("n_predators", 3))
        p = preset_for(n)
        self.env = simple_tag_v3.parallel_env(num_good=p.n_prey, num_adversaries=n,
                                              num_obstacles=p.n_landmarks, max_cycles=30)
        self.possible_agents = [f"adversary_{i}" for i in range(n)]
        self.agents = list(self.possible_agents)
        self.observation_spaces = {a: self.env.observation_space(a) for a in self.possible_agents}
        self.action_spaces = {a: self.env.action_space(a) for a in self.possible_agents}
        self.prey = [a for a in self.env.possible_agents if a not in self.possible_agents]
        self.rng = np.random.default_rng(0)

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed)
        self.t, self.q = 0, 0.0
        self.agents = list(self.possible_agents)
        return {a: obs[a] for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        acts = dict(actions)
        acts.update({a: int(self.rng.integers(5)) for a in self.prey})
        obs, rew, _, _, _ = self.env.step(acts)
        self.t += 1
        self.q += sum(rew[a] for a in self.possible_agents)
        done = self.t >= 25
        rewards = {a: (self.q if done else 0.0) for a in self.possible_agents}
        terms = {a: done for a in self.possible_agents} | {"__all__": done}
        truncs = {a: False for a in self.possible_agents} | {"__all__": False}
        if done:
            self.agents = []
        return ({a: obs[a] for a in self.possible_agents}, rewards, terms, truncs,
                {a: {} for a in self.possible_agents})


def anchor_config(n: int) -> PPOConfig:
    register_env("mpe2_predators", lambda cfg: Mpe2Predators(cfg))
    return (PPOConfig().environment("mpe2_predators", env_config={"n_predators": n})
            .env_runners(num_env_runners=0, num_envs_per_env_runner=10,
                         batch_mode="complete_episodes")
            .multi_agent(policies={"shared"}, policy_mapping_fn=lambda aid, *a, **k: "shared")
            .training(lr=1e-4, gamma=1.0, train_batch_size_per_learner=2000,
                      minibatch_size=250, num_epochs=5, vf_clip_param=float("inf"))
            .learners(num_learners=0).debugging(seed=0))


def measure(config: PPOConfig, iterations: int, warmup: int = 2) -> tuple[float, float]:
    """Env steps per second over ``iterations`` after ``warmup`` untimed iterations (two: the
    buffer reaches the 160 warm-up episodes and the first, synchronous fit happens)."""
    algo = config.build_algo()
    try:
        for _ in range(warmup):
            algo.train()
        steps, start = 0, time.perf_counter()
        for _ in range(iterations):
            steps += algo.train()["env_runners"]["num_env_steps_sampled"]
        return steps / (time.perf_counter() - start), steps
    finally:
        algo.stop()


NO_EVAL = {"evaluation_interval": 0}


def cast_row(fit_every: int, async_fit: bool, batch_size: int | None):
    redistribution = {"fit_every": fit_every, "async_fit": async_fit}
    if batch_size:
        redistribution["decomposer"] = {"batch_size": batch_size}
    return lambda n: cast_ppo_config(n, "nonlinear", "cast", ppo=NO_EVAL,
                                     redistribution=redistribution)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--iterations", type=int, default=40,
                    help="timed iterations (a multiple of every fit_every measured)")
    ap.add_argument("--n", type=int, nargs="+", default=[3, 6, 15])
    ap.add_argument("--rows", nargs="+", default=None,
                    help="run only the rows whose names start with one of these")
    ap.add_argument("--fit-every", type=int, nargs="+", default=[10, 20],
                    help="fit intervals of the cast rows (sync and async each)")
    ap.add_argument("--batch-size", type=int, default=None,
                    help="episodes per decomposer minibatch of the cast rows (default: config)")
    ap.add_argument("--anchor-max-n", type=int, default=6,
                    help="skip the slow mpe2 anchor above this N")
    args = ap.parse_args()
    rows = {"anchor (RLlib PPO, mpe2)": anchor_config,
            "gt": lambda n: cast_ppo_config(n, "nonlinear", "gt", ppo=NO_EVAL)}
    for m in args.fit_every:
        rows[f"cast, fit_every {m}"] = cast_row(m, False, args.batch_size)
        rows[f"cast async, fit_every {m}"] = cast_row(m, True, args.batch_size)
    print(f"{args.iterations} timed iterations of 2000 env steps after two warm-up ones\n")
    print("| N | run | env steps/s | x anchor | x gt |\n|---|---|---|---|---|")
    for n in args.n:
        speeds: dict[str, float] = {}
        for name, make in rows.items():
            if name.startswith("anchor") and n > args.anchor_max_n:
                continue
            if args.rows and not any(name.startswith(r) for r in args.rows):
                continue
            speeds[name], _ = measure(make(n), args.iterations)
            ratios = [f"{speeds[name] / speeds[ref]:.2f}" if ref in speeds else ""
                      for ref in ("anchor (RLlib PPO, mpe2)", "gt")]
            print(f"| {n} | {name} | {speeds[name]:,.0f} | {ratios[0]} | {ratios[1]} |",
                  flush=True)


if __name__ == "__main__":
    main()
