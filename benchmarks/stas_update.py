"""STAS update benchmark: seconds per fit update by how the dropout masks are drawn.

STAS's fits are ~93 % of a figure3 STAS trial's wall clock (benchmarks/README.md, "Where
STAS's time goes"). This times one Adam update of ``STASModel.fit`` at the STAS code's budget
(minibatches of 256 episodes of 25 steps, the STAS code's network, dropout 0.5) for each
``STASConfig.dropout_masks`` ("torch": torch's dropout and encoder forward; "bits": masks from
random bits and this package's forward, decision "stas-dropout-masks"), the arms interleaved
on one thread so that their ratio is fair; the per-update time is
``(fit(updates) - fit(0)) / updates``, the median over repeats. Observation sizes are the
Predator-Prey ones (N=3: 16, N=6: 28).

    python benchmarks/stas_update.py [--agents 3,6] [--updates 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from cast_rllib.decomposition import STASConfig, STASModel
from cast_rllib.decomposition.synthetic import synthetic_batch
from cast_rllib.decomposition.temporal import DROPOUT_MASKS

OBS_DIM = {3: 16, 6: 28, 15: 62}  # Predator-Prey observation sizes
BATCH = 256  # the STAS code's minibatch (decision "stas-network")
FIT_UPDATES = 50  # the STAS code's updates per fit


def fit_seconds(model: STASModel, batch, updates: int) -> float:
    start = time.perf_counter()
    model.fit(batch, trans_steps=updates, batch_size=BATCH)
    return time.perf_counter() - start


def seconds_per_update(n_agents: int, updates: int, repeats: int) -> dict[str, float]:
    """Median seconds per update of each arm of :data:`DROPOUT_MASKS`, interleaved."""
    batch, _ = synthetic_batch(2 * BATCH, horizon=25, n_agents=n_agents,
                               obs_dim=OBS_DIM[n_agents], seed=0)
    models = {masks: STASModel(STASConfig(obs_dim=OBS_DIM[n_agents], n_actions=5,
                                          n_agents=n_agents, dropout_masks=masks))
              for masks in DROPOUT_MASKS}
    for model in models.values():
        model.fit(batch, trans_steps=2, batch_size=BATCH)  # warm-up
    samples: dict[str, list[float]] = {masks: [] for masks in models}
    for _ in range(repeats):
        for masks, model in models.items():
            full, fixed = fit_seconds(model, batch, updates), fit_seconds(model, batch, 0)
            samples[masks].append((full - fixed) / updates)
    return {masks: statistics.median(values) for masks, values in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default="3,6")
    parser.add_argument("--updates", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| N | dropout masks | s / update | s / fit of 50 updates | speed-up |")
    print("|---|---|---|---|---|")
    for n in (int(v) for v in args.agents.split(",")):
        secs = seconds_per_update(n, args.updates, args.repeats)
        for masks, value in secs.items():
            print(f"| {n} | {masks} | {value:.2f} | {value * FIT_UPDATES:.0f} | "
                  f"{secs['torch'] / value:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
