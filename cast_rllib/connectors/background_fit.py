"""Decomposer fits in a worker process, overlapping PPO's sampling (``async_fit``).

A thread is not enough: the sampler (env stepping, RLlib connectors) and a fit's many small
torch ops both need the GIL, so a fit thread only progresses in the gaps of the sampler and the
two end up serialised (measured: ``benchmarks/training_throughput.py``). One spawned worker
process per Python process (shared by every connector in it, started on first use) runs the
fits instead; the model and the buffer snapshot travel by pickling, and the fitted model comes
back the same way, so a background fit computes exactly what the same fit would in-process.

The worker exits by itself when the process that started it is gone: a trial killed hard
(``SIGKILL``, a lost node, Tune stopping a stuck actor) runs no ``atexit``, and the pool's
worker would otherwise sleep on forever as an orphan, one per killed trial.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

_EXECUTOR: ProcessPoolExecutor | None = None
PARENT_POLL_SECONDS = 1.0  # how often the worker checks that its parent is still alive


def exit_with_parent(parent_pid: int, poll_seconds: float) -> None:
    """Worker initializer: a daemon thread ends the worker once it has been re-parented (its
    parent died without shutting the pool down). Polling ``os.getppid`` works on every POSIX
    system, unlike Linux's ``PR_SET_PDEATHSIG``."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_seconds)
        os._exit(0)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def executor() -> ProcessPoolExecutor:
    """The process's fit worker pool (one spawned worker), started on first use."""
    global _EXECUTOR
    if _EXECUTOR is None:
        _EXECUTOR = ProcessPoolExecutor(max_workers=1,
                                        mp_context=multiprocessing.get_context("spawn"),
                                        initializer=exit_with_parent,
                                        initargs=(os.getpid(), PARENT_POLL_SECONDS))
        atexit.register(shutdown)
    return _EXECUTOR


def _fit_job(model: Any, data: Any, trans_steps: int, inv_steps: int, threads: int):
    import torch

    torch.set_num_threads(threads)
    batch = data.as_batch() if hasattr(data, "as_batch") else data
    start = time.perf_counter()
    info = model.fit(batch, trans_steps=trans_steps, inv_steps=inv_steps)
    return model, info, time.perf_counter() - start


def submit_fit(model: Any, data: Any, trans_steps: int, inv_steps: int,
               threads: int = 1) -> Future:
    """Fit ``model`` on ``data`` (a ``TrajectoryBatch``, or a buffer snapshot with
    ``as_batch()``) in the worker process; the future yields ``(fitted model, fit info, fit
    seconds)``. ``model`` itself is left untouched. Both are pickled later, by the executor's
    feeder thread: pass objects that nothing else changes meanwhile."""
    return executor().submit(_fit_job, model, data, trans_steps, inv_steps, threads)


def shutdown() -> None:
    """Stop the worker process (it is started again on the next ``submit_fit``)."""
    global _EXECUTOR
    if _EXECUTOR is not None:
        _EXECUTOR.shutdown(wait=True, cancel_futures=True)
        _EXECUTOR = None
