"""Phi_trans learning curve on random-policy Predator-Prey episodes (prints a markdown table).

Trains only Phi_trans (``inv_steps=0``) and reports, every ``--every`` updates, the R^2 of Q
explained by ``sum_t sum_n r_tilde`` on 1000 training episodes and on 500 held-out ones, and
CAST-L's pooled |Spearman| against the true individual reward (ground truth for that column
only). ``--config`` takes extra CASTConfig fields as JSON; ``{"val_fraction": 0.0}`` turns
held-out selection off so the raw trajectory shows (benchmarks/README.md 3j).

    python benchmarks/trans_probe.py --agents 15 --episodes 80000 --updates 2000 \\
        --config '{"val_fraction": 0.0}'
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from cast_rllib.decomposition import CASTConfig, CASTModel
from cast_rllib.decomposition.metrics import return_r2, spearman
from decomposition import env_data  # benchmarks/decomposition.py: the same data as section 3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--agents", type=int, default=15)
    ap.add_argument("--variant", default="nonlinear", choices=("linear", "nonlinear"))
    ap.add_argument("--episodes", type=int, default=80000)
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--config", type=json.loads, default={}, help="extra CASTConfig fields")
    args = ap.parse_args()
    torch.set_num_threads(1)
    n = args.agents
    train, test, truth = env_data(args.episodes, n, args.variant, "random",
                                  bool(args.config.get("use_next_obs", False)))
    seen = train.select(np.arange(min(1000, args.episodes)))
    model = CASTModel(CASTConfig(obs_dim=train.obs_dim, n_actions=5, n_agents=n,
                                 batch_size=args.batch_size, **args.config))
    print(f"N={n} {args.variant}, {args.episodes} episodes, config {args.config}\n")
    print("| updates | train R^2 | held-out R^2 | CAST-L | s/update |\n|---|---|---|---|---|")
    done, start = 0, time.perf_counter()
    while done < args.updates:
        model.fit(train, trans_steps=args.every, inv_steps=0)
        done += args.every
        rt = model.transformed_rewards(test)
        fit_r2 = return_r2(model.transformed_rewards(seen), seen.episode_return, seen.mask)
        print(f"| {done} | {fit_r2:.3f} | {return_r2(rt, test.episode_return, test.mask):.3f} "
              f"| {abs(spearman(rt, truth.individual, test.mask)):.3f} "
              f"| {(time.perf_counter() - start) / done:.3f} |", flush=True)


if __name__ == "__main__":
    main()
