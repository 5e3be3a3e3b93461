"""Decomposer fits in a Ray actor, overlapping PPO's sampling (``async_fit``).

A thread is not enough: the sampler (env stepping, RLlib connectors) and a fit's many small
torch ops both need the GIL, so a fit thread only progresses in the gaps of the sampler and the
two end up serialised (measured: ``benchmarks/training_throughput.py``). A :class:`FitWorker`
actor runs the fits instead, on a CPU that Ray schedules and accounts for (a Tune trial
reserves it as a bundle of its placement group, see ``connectors.config.fit_worker_bundle``).
Ray runs it without re-importing the user's ``__main__``, so a plain script without an ``if
__name__ == "__main__":`` guard, a notebook and a Tune trial all work alike, and Ray ends it
with its owner (a trial killed hard leaves no orphan).

The worker keeps a replica of the trajectory buffer (fed with each iteration's new episodes,
in order, so it equals the learner's buffer whenever a fit starts) and the model it trains; a
fit returns a copy of the fitted model, so a background fit computes exactly what the same fit
would in-process, and only the new episodes travel per iteration. A checkpoint taken while a
fit runs holds the fit's :class:`FitReplay` instead of waiting for it; the restored run starts
the same fit again (decision "fit-replay").
"""

from __future__ import annotations

import copy
import dataclasses
import os
import time
from typing import Any

from cast_rllib.connectors.buffer import TrajectoryBuffer
from cast_rllib.ray_session import ensure_ray

# how long a new worker may take to get its CPU and start (importing torch on a machine whose
# cores are all busy took over 120 s here) before we give up
START_TIMEOUT_SECONDS = 600.0


def resolve_device(device: str) -> str:
    """``"cpu"`` / ``"cuda"`` / ``"auto"`` (a GPU where torch sees one, else the CPU) as the
    torch device a fit runs on here; ``"cuda"`` without a visible GPU raises."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("redistribution.fit_device='cuda', but torch sees no CUDA device in "
                           "the fit's process (a CPU build of torch, or no GPU given to it)")
    return device


def on_device(model: Any, device: str) -> Any:
    """``model`` on the torch ``device`` (a decomposer without ``to_device``, e.g. a user's
    registered one, fits on the CPU only); returns the model."""
    if hasattr(model, "to_device"):
        return model.to_device(device)
    if device != "cpu":
        raise ValueError(f"fit_device {device!r}: the decomposer {type(model).__name__} has no "
                         "to_device(device); fit it on the CPU")
    return model


@dataclasses.dataclass
class FitReplay:
    """What a background fit starts from, enough to run it again bit for bit on the CPU: the
    model's state, the buffer's first ``buffer_size`` episodes (of ``horizon`` steps) and the
    budget ``steps`` (Phi_trans updates, Phi_inv updates, minibatch episodes)."""

    decomposer: dict[str, Any]
    buffer_size: int
    horizon: int
    steps: tuple[int, int, int]

    def to_dict(self) -> dict[str, Any]:
        """Its fields as a dict (no copy: the state is only read, and a checkpoint pickles it)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "FitReplay":
        return cls(values["decomposer"], int(values["buffer_size"]), int(values["horizon"]),
                   tuple(int(v) for v in values["steps"]))


class _FitWorkerActor:
    """The actor's body: a buffer replica and the model being fitted (on ``device``)."""

    def __init__(self, threads: int, device: str = "cpu") -> None:
        import torch

        torch.set_num_threads(threads)
        self.device = resolve_device(device)
        self.model: Any = None
        self.buffer: TrajectoryBuffer | None = None

    def ready(self) -> tuple[int, str]:
        """The worker's process id and fit device, once it runs."""
        return os.getpid(), self.device

    def load(self, model: Any, buffer_state: dict) -> None:
        self.model = on_device(copy.deepcopy(model), self.device)  # Ray's numpy is read-only
        self.buffer = TrajectoryBuffer(1)
        self.buffer.load_state_dict(buffer_state)

    def add(self, batch: Any) -> None:
        self.buffer.add(batch)

    def fit(self, trans_steps: int, inv_steps: int, batch_size: int
            ) -> tuple[Any, dict[str, float], float]:
        start = time.perf_counter()
        info = self.model.fit(self.buffer.as_batch(), trans_steps=trans_steps,
                              inv_steps=inv_steps, batch_size=batch_size)
        seconds = time.perf_counter() - start
        if self.device == "cpu":
            return self.model, info, seconds
        return on_device(copy.deepcopy(self.model), "cpu"), info, seconds  # the learner's CPU


class FitWorker:
    """Handle on one fit actor (started on first use, killed by :meth:`close`)."""

    def __init__(self, threads: int = 1, cpus: float = 1.0, gpus: float = 0.0,
                 device: str = "cpu") -> None:
        self.threads, self.cpus, self.gpus, self.device = int(threads), float(cpus), \
            float(gpus), device
        self._actor = None
        self.synced = False  # whether the actor's model and buffer equal the learner's
        self.started_device: str | None = None  # the device its fits run on, once started

    def _start(self):
        import ray

        ensure_ray()
        if self.gpus > 0:  # a GPU that no node has would leave the worker pending for ever
            total = float(ray.cluster_resources().get("GPU", 0.0))
            if total < self.gpus:
                raise RuntimeError(
                    f"the background reward-model fit asks Ray for {self.gpus:g} GPU "
                    f"(redistribution.async_fit_gpus) and this Ray cluster has {total:g}: run "
                    "on a node or cluster with a GPU, or set fit_device='cpu' and "
                    "async_fit_gpus=0")
        actor = ray.remote(_FitWorkerActor).options(
            num_cpus=self.cpus, num_gpus=self.gpus).remote(self.threads, self.device)
        ready, _ = ray.wait([actor.ready.remote()], timeout=START_TIMEOUT_SECONDS)
        need = f"{self.cpus:g} CPU" + (f" and {self.gpus:g} GPU" if self.gpus else "")
        if not ready:
            ray.kill(actor)
            raise RuntimeError(
                f"the background reward-model fit needs {need}, and its worker did not "
                f"get it or did not start within {START_TIMEOUT_SECONDS:.0f} s (in a Tune "
                "trial, reserve it: "
                "the harness's algorithms and sweeps add it to their resource request; your own "
                "trainable can add fit_worker_bundle()), or set redistribution.async_fit=False "
                "to fit in the learner")
        try:
            _, self.started_device = ray.get(ready[0])
        except Exception as err:  # noqa: BLE001 - e.g. fit_device 'cuda' without a GPU there
            ray.kill(actor)
            raise RuntimeError(f"the background reward-model fit's worker ({need}) did not "
                               f"start: {err}") from None
        return actor

    def load(self, model: Any, buffer: TrajectoryBuffer) -> None:
        """Replace the actor's model and buffer replica by copies of these."""
        self._load(model, buffer.state_dict())

    def _load(self, model: Any, buffer_state: dict) -> None:
        if self._actor is None:
            self._actor = self._start()
        self._actor.load.remote(model, buffer_state)
        self.synced = True

    def replay(self, model: Any, buffer: TrajectoryBuffer, start: FitReplay):
        """Start the fit that ``start`` describes again (``model`` holds its state), then feed
        the replica the episodes the buffer gained since, so that it equals ``buffer`` again;
        the fit's ``ObjectRef``, as :meth:`fit`'s."""
        self._load(model, buffer.state_dict(start.buffer_size, start.horizon))
        ref = self.fit(*start.steps)
        if len(buffer) > start.buffer_size:
            self.add(buffer.episodes(start.buffer_size))
        return ref

    def add(self, batch: Any) -> None:
        """Append an iteration's episodes to the replica (no-op until :meth:`load`)."""
        if self.synced:
            self._actor.add.remote(batch)

    def fit(self, trans_steps: int, inv_steps: int, batch_size: int):
        """Start a fit with this budget; an ``ObjectRef`` of ``(fitted model, fit info, fit
        seconds)`` (pass it to :func:`fit_result`)."""
        return self._actor.fit.remote(int(trans_steps), int(inv_steps), int(batch_size))

    def close(self) -> None:
        """Kill the actor (a running fit is dropped). After ``ray.shutdown`` there is nothing
        to kill: Ray ended the actor with its owner."""
        import ray

        if self._actor is not None and ray.is_initialized():
            ray.kill(self._actor)
        self._actor, self.synced = None, False


def fit_result(ref) -> tuple[Any, dict[str, float], float]:
    """Wait for a fit started by :meth:`FitWorker.fit`; the model is a writable copy (Ray
    hands numpy arrays over read-only)."""
    import ray

    model, info, seconds = ray.get(ref)
    return copy.deepcopy(model), info, seconds
