"""Fresh random-policy Predator-Prey episodes for the N=15 benchmarks (shared by
``probes/trans_probe.py --stream`` and ``decomposition.py``'s N=15 row with ``--obs-vectors``).

At N=15 Phi_trans overfits a fixed buffer before it fits Q (decision
"decomposition-benchmark-plan"), and the ~150k episodes it needs do not fit in memory at once;
so Phi_trans is fitted on a stream of fresh chunks, each fitted once and dropped, and the iVAE
then on its own fresh episodes.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Iterator

import torch

from cast_rllib.decomposition import CASTModel, TrajectoryBatch
from cast_rllib.envs.episodes import collect_env_episodes

PARENT_POLL_SECONDS = 1.0  # how often a producer checks that its consumer is still alive
STREAM_SEED = 1000  # chunk k of a stream is rolled out with seed STREAM_SEED + k
INV_SEED = 5000  # the iVAE stage's fresh episodes (test episodes: seed 1)


@dataclasses.dataclass(frozen=True)
class StreamSpec:
    """What every chunk of a stream is: ``chunk`` episodes of ``agents`` uniform-random
    predators against a ``prey`` prey."""

    agents: int
    variant: str
    chunk: int
    prey: str = "random"
    producers: int = 1  # rollout processes


def exit_with_parent(parent_pid: int, poll_seconds: float) -> None:
    """A daemon thread ends this process once it has been re-parented (its parent died
    without stopping it); polling ``os.getppid`` works on every POSIX system."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_seconds)
        os._exit(0)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _rollouts(spec: StreamSpec, indices: range, queue, parent: int) -> None:
    """Producer process: put (k, chunk k) for every k of ``indices`` on ``queue`` until the
    consumer (process ``parent``) is gone, however it ended."""
    exit_with_parent(parent, PARENT_POLL_SECONDS)
    torch.set_num_threads(1)
    for k in indices:
        batch, _ = collect_env_episodes(spec.chunk, seed=STREAM_SEED + k,
                                        n_predators=spec.agents, variant=spec.variant,
                                        prey_policy=spec.prey)
        queue.put((k, batch))


def stream(spec: StreamSpec, first_chunk: int = 0) -> Iterator[tuple[int, TrajectoryBatch]]:
    """(chunk index, fresh chunk) from ``spec.producers`` spawned processes; chunk ``k`` (from
    ``first_chunk`` on) is rolled out with seed ``STREAM_SEED + k``, in the order the producers
    finish them; they end with the generator."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue(maxsize=2 + spec.producers)
    step = spec.producers
    procs = [ctx.Process(target=_rollouts, daemon=True,
                         args=(spec, range(first_chunk + j, 2**31, step), queue, os.getpid()))
             for j in range(step)]
    for proc in procs:
        proc.start()
    try:
        while True:
            yield queue.get()
    finally:
        for proc in procs:
            proc.terminate()


def ivae_stage(model: CASTModel, spec: StreamSpec, episodes: int, select_every: int = 50
               ) -> tuple[CASTModel, TrajectoryBatch]:
    """(a copy of ``model`` with held-out selection on, ``episodes`` fresh episodes of
    ``spec``'s kind, seed ``INV_SEED``) for fitting the iVAE on ``model``'s Phi_trans
    (``fit(train, trans_steps=0, ...)`` keeps Phi_trans frozen)."""
    config = dataclasses.replace(model.config, val_fraction=0.1, select_every=select_every)
    staged = CASTModel(config)
    staged.load_state_dict(model.state_dict())
    train, _ = collect_env_episodes(episodes, seed=INV_SEED, n_predators=spec.agents,
                                    variant=spec.variant, prey_policy=spec.prey)
    return staged, train
