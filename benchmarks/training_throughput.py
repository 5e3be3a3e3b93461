"""End-to-end PPO training throughput (env steps per wall second), side by side in one run.

Rows, per N (nonlinear episodic Predator-Prey), all in this one process, one after another:

* ``mpe2 raw``: mpe2 ``simple_tag_v3`` stepped with random actions for every agent (no
  learning) -- the reference every ratio is taken against;
* ``anchor``: stock RLlib PPO (stock learner and EnvRunner) on mpe2 wrapped predators-only
  (random prey), 10 envs per runner, minibatch 250 x 5 epochs, 2000 env steps per iteration;
* ``gt stock``: ``cast_ppo_config(method="gt")`` on RLlib's own sampling and learner pipeline
  and torch's default threads (``batched_sampling=False, torch_threads=None``,
  ``bulk_train_batch=False``): the path before the batched one;
* ``gt``: the same with the defaults (batched sampling, one-pass train batch, one torch
  thread);
* ``cast``: the defaults with the CAST reward model (background fits every ``max(10, N)``
  iterations in the fit worker, one torch thread); ``cast, fit 2 threads``: the same fits on two threads
  (they then share the trainer's core). ``--cast JSON`` overrides their redistribution
  settings;
* ``stas``, ``stas, torch masks`` (only when named): STAS at its defaults, and with torch's
  dropout masks (``dropout_masks: torch``, decision "stas-dropout-masks");
* ``cast, checkpoints wait``: the cast row with a checkpoint's old way of handling a running
  background fit (wait for it and save the fitted model) instead of saving what the fit
  started from (decision "fit-replay"); it differs from ``cast`` only with
  ``--checkpoint-every``.

Every PPO row uses ``cast_ppo_config``'s defaults otherwise (80 envs per runner, minibatch 500
x 3 epochs, 2000 env steps per iteration) and no evaluation. Each row: ``--warmup`` untimed
iterations (default: ``fit_every`` + 4, past the first fit's swap at iteration 2 +
``fit_every``: that fit, with its iVAE restarts, is paid once per trial), then
``--iterations`` timed ones (default: 2 x ``fit_every``, so the cast row pays for its fits;
every row of an N runs the same counts); the anchor runs fewer above N=3 (``--anchor-iterations``, after
one warm-up). Besides env steps/s, each row prints where an iteration's time goes (RLlib's
timers: sampling, learner update, and inside the update the learner connector pipeline; the
rest of the update is the minibatch loop). Every row runs ``--repeats`` times, the row order
reversed every other round (ABBA), so that a drift of the machine's speed during the run
(~10-25 % between minutes on the 2-core VM) falls on every row alike; the figures pool the
rounds (env steps over wall seconds). With ``--checkpoint-every K`` every row also saves a
checkpoint (``algo.save_to_path``) after every K-th timed iteration, inside the timed wall
seconds, and the table gives a save's mean seconds (K = 3 with fit_every 10 puts the saves at
every phase of the fit window).

    python benchmarks/training_throughput.py [--n 3 6 15] [--iterations K] [--warmup K]
        [--repeats 2] [--rows "mpe2 raw" anchor "gt stock" gt cast "cast, fit 2 threads"
        "cast, checkpoints wait" stas "stas, torch masks"] [--cast JSON] [--checkpoint-every K]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from mpe2 import simple_tag_v3
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.tune.registry import register_env

from cast_rllib.algorithms import cast_ppo_config
from cast_rllib.connectors import RewardRedistribution
from cast_rllib.connectors.config import default_fit_every
from cast_rllib.envs import preset_for


def mpe2_env(n: int, max_cycles: int = 30):
    p = preset_for(n)
    return simple_tag_v3.parallel_env(num_good=p.n_prey, num_adversaries=n,
                                      num_obstacles=p.n_landmarks, max_cycles=max_cycles)


class Mpe2Predators(MultiAgentEnv):
    """mpe2 simple_tag_v3 with only the adversaries exposed (random prey), episodic Q."""

    def __init__(self, config=None) -> None:
        super().__init__()
        n = int((config or {}).get("n_predators", 3))
        self.env = mpe2_env(n)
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


def mpe2_raw(n: int, seconds: float = 5.0) -> float:
    """mpe2 env steps per second, random actions for every agent, 25-step episodes."""
    env = mpe2_env(n, max_cycles=25)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.reset()
        for _ in range(25):
            env.step({a: int(rng.integers(5)) for a in env.agents})
            steps += 1
    return steps / (time.perf_counter() - start)


NO_EVAL = {"evaluation_interval": 0}


def gt_stock(n: int) -> PPOConfig:
    config = cast_ppo_config(n, "nonlinear", "gt", ppo={**NO_EVAL, "batched_sampling": False,
                                                        "torch_threads": None})
    config.learner_config_dict["bulk_train_batch"] = False
    return config


ROWS = {
    "anchor": lambda n, red: anchor_config(n),
    "gt stock": lambda n, red: gt_stock(n),
    "gt": lambda n, red: cast_ppo_config(n, "nonlinear", "gt", ppo=NO_EVAL),
    "cast": lambda n, red: cast_ppo_config(n, "nonlinear", "cast", ppo=NO_EVAL,
                                           redistribution=red),
    "cast, fit 2 threads": lambda n, red: cast_ppo_config(
        n, "nonlinear", "cast", ppo=NO_EVAL, redistribution={**red, "async_fit_threads": 2}),
}
ROWS["cast, checkpoints wait"] = ROWS["cast"]  # the same config; checkpoints_wait patches it
DEFAULT_ROWS = tuple(ROWS)
# STAS at its defaults, and with torch's dropout masks (decision "stas-dropout-masks"); run
# only when named: their learner waits for every fit of 50 updates of 256 episodes
ROWS["stas"] = lambda n, red: cast_ppo_config(n, "nonlinear", "stas", ppo=NO_EVAL)
ROWS["stas, torch masks"] = lambda n, red: cast_ppo_config(
    n, "nonlinear", "stas", ppo=NO_EVAL, redistribution={"decomposer": {"dropout_masks": "torch"}})


@contextlib.contextmanager
def checkpoints_wait(name: str):
    """For the ``cast, checkpoints wait`` row: a checkpoint waits for a running fit (the
    learner runs in this process, so the patch reaches it)."""
    if name != "cast, checkpoints wait":
        yield
        return
    replayable = RewardRedistribution._replayable
    RewardRedistribution._replayable = lambda self: False
    try:
        yield
    finally:
        RewardRedistribution._replayable = replayable


def measure(config: PPOConfig, iterations: int, warmup: int, checkpoint_every: int = 0
            ) -> dict[str, float]:
    """Env steps and wall seconds of ``iterations`` timed ones after ``warmup`` untimed ones
    (with a checkpoint after every ``checkpoint_every``-th, inside the wall seconds), and the
    seconds (summed over them) spent sampling, in the learner update, in its connector and
    saving checkpoints."""
    threads = torch.get_num_threads()
    algo = config.build_algo()
    scratch = tempfile.TemporaryDirectory()
    try:
        for _ in range(warmup):
            algo.train()
        steps, parts, saves, saving = 0, np.zeros(3), 0, 0.0
        start = time.perf_counter()
        for i in range(iterations):
            if checkpoint_every and i and i % checkpoint_every == 0:
                began = time.perf_counter()
                algo.save_to_path(str(Path(scratch.name) / f"checkpoint_{i}"))
                saves, saving = saves + 1, saving + time.perf_counter() - began
            result = algo.train()
            steps += result["env_runners"]["num_env_steps_sampled"]
            timers = result["timers"]
            connector = result["learners"]["__all_modules__"].get(
                "learner_connector", {}).get("connector_pipeline_timer", np.nan)
            parts += [timers["env_runner_sampling_timer"], timers["learner_update_timer"],
                      connector]
        seconds = time.perf_counter() - start
        return {"steps": steps, "seconds": seconds, "iterations": iterations,
                "sample": parts[0], "learn": parts[1], "connector": parts[2],
                "saves": saves, "saving": saving}
    finally:
        algo.stop()  # also ends the fit worker: no pending fit runs on into the next row
        scratch.cleanup()
        torch.set_num_threads(threads)  # the next row starts from the process default


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, nargs="+", default=[3, 6, 15])
    ap.add_argument("--iterations", type=int, default=None,
                    help="timed iterations (default: 2 x fit_every, fit_every = max(10, N) "
                    "unless --cast sets it)")
    ap.add_argument("--warmup", type=int, default=None,
                    help="untimed iterations (default: fit_every + 4, past the first fit's swap "
                    "at iteration 2 + fit_every: the first fit, with its iVAE restarts, is paid "
                    "once per trial)")
    ap.add_argument("--cast", default="{}",
                    help="JSON of RedistributionConfig overrides for the cast rows")
    ap.add_argument("--anchor-iterations", type=int, default=3,
                    help="timed iterations of the (slow) mpe2 anchor above N=3")
    ap.add_argument("--repeats", type=int, default=2,
                    help="rounds of every row, in ABBA order (row order reversed every other "
                    "round); figures pool the rounds")
    ap.add_argument("--rows", nargs="+", default=["mpe2 raw", *DEFAULT_ROWS],
                    help="rows to run (names as in the table)")
    ap.add_argument("--checkpoint-every", type=int, default=0,
                    help="save a checkpoint after every K-th timed iteration (0: none)")
    args = ap.parse_args()
    cast = json.loads(args.cast)
    print(f"{args.repeats} rounds of timed iterations of 2000 env steps after warm-up ones; "
          "seconds are per timed iteration\n")
    print("| N | row | env steps/s | x mpe2 raw | x gt | iteration s | sample s | learner s "
          "| of which connector s | checkpoint s |\n|---|---|---|---|---|---|---|---|---|---|")
    names = [name for name in ROWS if name in args.rows]
    for n in args.n:
        fit_every = cast.get("fit_every") or default_fit_every(n)
        counts = (2 * fit_every if args.iterations is None else args.iterations,
                  fit_every + 4 if args.warmup is None else args.warmup)
        print(f"N={n}: {counts[0]} timed iterations after {counts[1]} warm-up ones "
              f"(fit_every {fit_every})", flush=True)
        totals = {name: dict.fromkeys(("steps", "seconds", "iterations", "sample", "learn",
                                       "connector", "saves", "saving"), 0.0) for name in names}
        raw = []
        for rep in range(args.repeats):  # ABBA: a drift of the machine's speed cancels
            if "mpe2 raw" in args.rows:
                raw.append(mpe2_raw(n))
            for name in names if rep % 2 == 0 else names[::-1]:
                iterations, warmup = counts
                if name == "anchor" and n > 3:
                    iterations, warmup = args.anchor_iterations, 1
                with checkpoints_wait(name):
                    m = measure(ROWS[name](n, cast), iterations, warmup, args.checkpoint_every)
                for key, value in m.items():
                    totals[name][key] += value
        speeds: dict[str, float] = {}
        if raw:
            speeds["mpe2 raw"] = float(np.mean(raw))
            print(f"| {n} | mpe2 raw | {speeds['mpe2 raw']:,.0f} | 1.00 | | | | | | |", flush=True)
        for name in names:
            t = totals[name]
            speeds[name] = t["steps"] / t["seconds"]
            ratios = [f"{speeds[name] / speeds[ref]:.2f}" if ref in speeds else ""
                      for ref in ("mpe2 raw", "gt")]
            per = {key: t[key] / t["iterations"] for key in ("seconds", "sample", "learn",
                                                              "connector")}
            save = f"{t['saving'] / t['saves']:.2f}" if t["saves"] else ""
            print(f"| {n} | {name} | {speeds[name]:,.0f} | {ratios[0]} | {ratios[1]} | "
                  f"{per['seconds']:.3f} | {per['sample']:.3f} | {per['learn']:.3f} | "
                  f"{per['connector']:.3f} | {save} |", flush=True)

if __name__ == "__main__":
    main()
