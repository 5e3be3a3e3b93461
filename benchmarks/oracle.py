"""Oracle diagnostic: does PPO learn from a CAST reward that is already good?

A CAST model is fitted offline, to a large budget, on episodes of uniform-random predators in
the training env (flee prey: what the initial PPO policy sees), then frozen inside PPO (no
fits during training) for a learning run beside the online CAST of the defaults. If PPO on the
frozen model approaches PPO on the true individual rewards, the online fit is what is too
weak; if it does not, the redistributed reward itself is not useful enough (or stops being so
once the policy leaves the random-policy state distribution: the live Spearman shows which).

Printed: the offline held-out Spearman (against the true individual reward; evaluation only)
after each fitting stage, then per evaluation the greedy return and the live Spearman.

    python benchmarks/oracle.py [--variant nonlinear] [--episodes 10000] [--iterations 250]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from cast_rllib.algorithms import cast_ppo_config
from cast_rllib.connectors import register_method
from cast_rllib.decomposition import CASTConfig, CASTModel, TrajectoryBatch
from cast_rllib.decomposition.metrics import catch_attribution, spearman
from cast_rllib.envs.episodes import collect_env_episodes

TEST_SEED = 1  # held-out episodes (the fitting episodes use seed 0)


class FrozenDecomposer:
    """A fitted decomposer that is never fitted again (``fit`` is a no-op)."""

    method = "cast_frozen"

    def __init__(self, model: CASTModel) -> None:
        self.model = model

    def fit(self, batch: TrajectoryBatch, **kwargs) -> dict[str, float]:
        return {}

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        return self.model.redistribute(batch)

    def state_dict(self) -> dict:
        return self.model.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state)


def fit_offline(n: int, variant: str, episodes: int, trans: int, inv: int, seed: int,
                batch_size: int) -> CASTModel:
    batch, _ = collect_env_episodes(episodes, seed=0, n_predators=n, variant=variant,
                                    prey_policy="flee")
    test, truth = collect_env_episodes(1000, seed=TEST_SEED, n_predators=n, variant=variant,
                                       prey_policy="flee")
    model = CASTModel(CASTConfig(obs_dim=batch.obs_dim, n_actions=5, n_agents=n, seed=seed))
    stages = [(trans, 0), (0, min(200, inv))] + [(0, 700)] * max(0, (inv - 200) // 700)
    for ts, iv in stages:
        start = time.perf_counter()
        info = model.fit(batch, trans_steps=ts, inv_steps=iv, batch_size=batch_size)
        pred = model.redistribute(test)
        print(f"fit +{ts} trans +{iv} inv ({time.perf_counter() - start:.0f} s): held-out "
              f"R^2 {info.get('val_r2_trans', float('nan')):.3f}, Spearman "
              f"{spearman(pred, truth.individual, test.mask):.3f}, catch attribution "
              f"{catch_attribution(pred, truth.catches, test.mask):.3f}", flush=True)
    return model


def train(model: CASTModel, n: int, variant: str, seed: int, iterations: int) -> list[dict]:
    register_method("cast_frozen", lambda *args: FrozenDecomposer(model))
    config = cast_ppo_config(n, variant, "cast_frozen", seed=seed,
                             redistribution={"async_fit": False, "warmup_episodes": 1},
                             ppo={"evaluation_interval": 10, "evaluation_episodes": 30})
    algo = config.build_algo()
    rows = []
    try:
        for it in range(1, iterations + 1):
            result = algo.train()
            if it % 10 == 0:
                row = {"iteration": it, "env_steps": result["num_env_steps_sampled_lifetime"],
                       "eval_return": result["eval/episode_return_mean"],
                       "spearman": result["decomposition/spearman_individual"],
                       "catch_attribution": result["decomposition/catch_attribution"]}
                rows.append(row)
                print(json.dumps(row), flush=True)
    finally:
        algo.stop()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=3)
    ap.add_argument("--variant", default="nonlinear")
    ap.add_argument("--episodes", type=int, default=10000)
    ap.add_argument("--trans", type=int, default=3000)
    ap.add_argument("--inv", type=int, default=3000)
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--iterations", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the offline fit")
    ap.add_argument("--out", default="/tmp/cast_oracle.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = fit_offline(args.n, args.variant, args.episodes, args.trans, args.inv, args.seed,
                        args.batch_size)
    torch.set_num_threads(1)
    rows = train(model, args.n, args.variant, args.seed, args.iterations)
    last = rows[-5:]
    print(f"final (last {len(last)} evaluations): return "
          f"{np.mean([r['eval_return'] for r in last]):.1f}, live Spearman "
          f"{np.mean([r['spearman'] for r in last]):.3f}")
    Path(args.out).write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
