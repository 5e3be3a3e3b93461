"""STAS credit benchmark: how STAS's networks split the return among agents and steps.

A linear return decomposition (``Q = sum_t sum_n r_hat``) identifies only each step's sum over
the agents when every agent observes the others; how a network splits that sum among them is
its inductive bias. This fits ``STASModel`` of each form (``code``: the STAS code's network;
``skip``: the earlier one, decision "stas-network") at a fit budget on random-policy N=3
Predator-Prey episodes (random prey) and prints, after every fit, the Spearman of its
``r_hat`` with the true individual reward on held-out episodes: pooled over agent-steps,
within a step (across the agents, each step's mean removed) and of the per-step sums over the
agents. Signed: a negative value ranks against the truth. Ground truth is used for these
metrics only. One thread, arms one after another (their seconds compare).

    python benchmarks/stas_credit.py [--variant linear] [--fits 10] \
        [--arms code:80x64,skip:80x64,code:50x256]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from cast_rllib.decomposition import STASConfig, STASModel
from cast_rllib.decomposition.metrics import spearman
from cast_rllib.envs.episodes import collect_env_episodes


def credit_spearman(pred: np.ndarray, true: np.ndarray, mask: np.ndarray
                    ) -> tuple[float, float, float]:
    """(pooled, within a step, of the step sums) Spearman of ``pred`` and ``true`` [B,T,N]
    over the real steps ``mask`` [B,T]."""
    def centred(x: np.ndarray) -> np.ndarray:
        return x - x.mean(axis=-1, keepdims=True)

    return (float(spearman(pred, true, mask)), float(spearman(centred(pred), centred(true), mask)),
            float(spearman(pred.sum(-1, keepdims=True), true.sum(-1, keepdims=True), mask)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--variant", default="linear", choices=("linear", "nonlinear"))
    ap.add_argument("--episodes", type=int, default=4000, help="training episodes (seed 0)")
    ap.add_argument("--fits", type=int, default=10)
    ap.add_argument("--arms", default="code:80x64,skip:80x64,code:50x256",
                    help="FORM:UPDATESxEPISODES per fit, comma-separated")
    ap.add_argument("--seed", type=int, default=0, help="STASModel seed")
    args = ap.parse_args()
    torch.set_num_threads(1)
    kw = dict(n_predators=3, variant=args.variant, prey_policy="random")
    train, _ = collect_env_episodes(args.episodes, seed=0, **kw)
    test, truth = collect_env_episodes(500, seed=1, **kw)
    print(f"STAS credit, N=3 {args.variant}, {args.episodes} random-policy episodes, 500 held "
          f"out, model seed {args.seed}, one thread\n")
    print("| form | budget | fit | updates | pooled | within a step | step sums | fit s |")
    print("|---|---|---|---|---|---|---|---|")
    for arm in args.arms.split(","):
        form, budget = arm.split(":")
        steps, episodes = (int(v) for v in budget.split("x"))
        model = STASModel(STASConfig(obs_dim=train.obs_dim, n_actions=5, n_agents=3,
                                     seed=args.seed, form=form))
        for fit in range(1, args.fits + 1):
            start = time.perf_counter()
            model.fit(train, trans_steps=steps, batch_size=episodes)
            seconds = time.perf_counter() - start
            rho = credit_spearman(model.individual_rewards(test), truth.individual, test.mask)
            print(f"| {form} | {steps} x {episodes} | {fit} | {model.updates} | "
                  + " | ".join(f"{v:.3f}" for v in rho) + f" | {seconds:.0f} |", flush=True)


if __name__ == "__main__":
    main()
