"""Phi_trans learning curve on random-policy Predator-Prey episodes (prints markdown tables).

Trains only Phi_trans (``inv_steps=0``) and reports, every ``--every`` updates, the R^2 of Q
explained by ``sum_t sum_n r_tilde`` on 1000 training episodes and on 500 held-out ones, and
CAST-L's pooled |Spearman| against the true individual reward (ground truth for that column
only). ``--config`` takes extra CASTConfig fields as JSON; ``{"val_fraction": 0.0}`` turns
held-out selection off so the raw trajectory shows.

``--stream CHUNK`` trains on fresh episodes instead: a producer process rolls out ``CHUNK``
episodes at a time and every chunk is fitted once (``--every`` updates) and then dropped, so no
episode is seen in more than one fit; the "train R^2" column is then each chunk's R^2 *before*
it is fitted (progressive validation), averaged over the chunks since the last row, and
``--minutes`` bounds the run (``--producers``: rollout processes, for a larger machine).
``--state FILE`` resumes from FILE when it exists and saves to it after every row, so a long
run can be continued in pieces (a resumed stream starts after the last chunk it fitted).
``--inv-fits K`` then fits the iVAE on top of the final Phi_trans (``K`` fits of
``--inv-updates`` on ``--inv-episodes`` fresh episodes, held-out selection on) and prints
section 3's columns after each fit. ``--obs-vectors`` adds the observation's 2-D vectors to
the config (``CASTConfig.obs_vectors``; decision "obs-vectors").

    python benchmarks/probes/trans_probe.py --agents 15 --episodes 80000 --updates 2000 \\
        --config '{"val_fraction": 0.0}'
    python benchmarks/probes/trans_probe.py --agents 15 --stream 2000 --every 20 --minutes 30 \\
        --inv-fits 4 --config '{"val_fraction": 0.0}'
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from cast_rllib.decomposition import CASTConfig, CASTModel
from cast_rllib.decomposition.metrics import return_r2, spearman
# benchmarks/decomposition.py: section 3's data and columns; streaming.py: the fresh chunks
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/
from decomposition import env_data, evaluate, test_data, with_obs_vectors
from streaming import StreamSpec, ivae_stage, stream


def _spec(args) -> StreamSpec:
    """The probe's fresh episodes: ``--stream``-episode chunks of random-policy episodes."""
    return StreamSpec(args.agents, args.variant, args.stream, producers=args.producers)


def _save(path: str, model: CASTModel, next_chunk: int, episodes: int) -> None:
    """Write the probe's state atomically (an interrupted write leaves the last one)."""
    tmp = f"{path}.tmp"
    torch.save({"model": model.state_dict(), "next_chunk": next_chunk, "episodes": episodes},
               tmp)
    os.replace(tmp, path)


def trans_curve(model: CASTModel, args, train, test, truth) -> None:
    """Phi_trans-only updates, a row every ``--every`` updates (``--stream``: every
    ``--rows-every`` chunks); with ``--state``, resumed from and saved to that file."""
    next_chunk = episodes = 0  # chunks below next_chunk are fitted or skipped, never reused
    if args.state and os.path.exists(args.state):
        saved = torch.load(args.state, weights_only=False)
        model.load_state_dict(saved["model"])
        next_chunk, episodes = saved["next_chunk"], saved["episodes"]
        print(f"resumed from {args.state}: {model.trans_updates} updates, {episodes} episodes\n")
    print("| updates | episodes | train R^2 | held-out R^2 | CAST-L | s/update |\n"
          "|---|---|---|---|---|---|")
    seen = None if train is None else train.select(np.arange(min(1000, args.episodes)))
    chunks = stream(_spec(args), next_chunk) if args.stream else None
    done, fresh, start = 0, [], time.perf_counter()
    rows_every = args.every * (args.rows_every if args.stream else 1)
    while (time.perf_counter() - start < args.minutes * 60) if args.stream else done < args.updates:
        if chunks is not None:
            k, train = next(chunks)
            next_chunk, episodes = max(next_chunk, k + 1), episodes + train.n_episodes
            if model.trans_updates:
                fresh.append(return_r2(model.transformed_rewards(train), train.episode_return,
                                       train.mask))
        else:
            episodes = args.episodes
        model.fit(train, trans_steps=args.every, inv_steps=0, batch_size=args.batch_size)
        done += args.every
        if done % rows_every:
            continue
        rt = model.transformed_rewards(test)
        fit_r2 = (float(np.mean(fresh[-args.rows_every:])) if chunks is not None else
                  return_r2(model.transformed_rewards(seen), seen.episode_return, seen.mask))
        print(f"| {model.trans_updates} | {episodes} | {fit_r2:.3f} "
              f"| {return_r2(rt, test.episode_return, test.mask):.3f} "
              f"| {abs(spearman(rt, truth.individual, test.mask)):.3f} "
              f"| {(time.perf_counter() - start) / done:.3f} |", flush=True)
        if args.state:
            _save(args.state, model, next_chunk, episodes)
    if chunks is not None:
        chunks.close()


def inv_stage(model: CASTModel, args, test, truth) -> None:
    """The iVAE on the final Phi_trans (which stays frozen), section 3's columns per fit."""
    staged, train = ivae_stage(model, _spec(args), args.inv_episodes)
    print(f"\niVAE on the final Phi_trans: {args.inv_episodes} fresh episodes\n\n"
          "| fit | CAST | CAST phi_f | CAST-L | mask AUROC | Phi_trans R^2 "
          "| CAST per agent (signed) | s |\n|---|---|---|---|---|---|---|---|")
    start = time.perf_counter()
    for k in range(1, args.inv_fits + 1):
        staged.fit(train, trans_steps=0, inv_steps=args.inv_updates, batch_size=args.batch_size)
        cast, cast_f, cast_l, auroc, r2, agents = evaluate(staged, test, truth)
        print(f"| {k} | {cast:.3f} | {cast_f:.3f} | {cast_l:.3f} | {auroc:.3f} | {r2:.3f} "
              f"| {agents} | {time.perf_counter() - start:.0f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=15)
    ap.add_argument("--variant", default="nonlinear", choices=("linear", "nonlinear"))
    ap.add_argument("--episodes", type=int, default=80000, help="fixed training episodes")
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--every", type=int, default=250, help="updates per fit (and per row)")
    ap.add_argument("--stream", type=int, default=0, metavar="CHUNK",
                    help="train on fresh chunks of this many episodes (0: fixed episodes)")
    ap.add_argument("--minutes", type=float, default=30.0, help="length of a --stream run")
    ap.add_argument("--rows-every", type=int, default=15, help="--stream: chunks per row")
    ap.add_argument("--producers", type=int, default=1, help="--stream: rollout processes")
    ap.add_argument("--state", default="", help="resume from / save to this file (each row)")
    ap.add_argument("--inv-fits", type=int, default=0, help="then this many iVAE fits")
    ap.add_argument("--inv-updates", type=int, default=500)
    ap.add_argument("--inv-episodes", type=int, default=20000)
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--config", type=json.loads, default={}, help="extra CASTConfig fields")
    ap.add_argument("--obs-vectors", action="store_true",
                    help="add the observation's 2-D vectors to the config")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.stream:
        train = None
        test, truth = test_data(args.agents, args.variant, "random")
    else:
        train, test, truth = env_data(args.episodes, args.agents, args.variant, "random")
    config = with_obs_vectors(args.config, args.agents, args.obs_vectors)
    model = CASTModel(CASTConfig(obs_dim=test.obs_dim, n_actions=5, n_agents=args.agents,
                                 **config))
    source = (f"stream of {args.stream}-episode chunks" if args.stream
              else f"{args.episodes} episodes")
    vectors = ", obs vectors" if args.obs_vectors else ""
    print(f"N={args.agents} {args.variant}, {source}, config {args.config}{vectors}\n")
    trans_curve(model, args, train, test, truth)
    if args.inv_fits:
        inv_stage(model, args, test, truth)


if __name__ == "__main__":
    main()
