"""Shared machinery of the episodic-return decomposers (CAST, STAS).

Input checks, running statistics (observation standardisation, Q scale and baseline), the
held-out split, minibatch sampling, torch input construction and chunked inference. The
regression target of ``L = E (Q - sum_t sum_n r_hat)^2`` is ``(Q - b * #agent-steps) / std(Q)``
with ``b`` the running mean of Q per real agent-step, so predictions map back to units of Q as
``r = std(Q) * r_hat + b``.
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch

from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.decomposition.features import ObsFeatures
from cast_rllib.decomposition.normalization import RunningMoments

INFERENCE_CHUNK = 1024  # episodes per forward pass at inference and held-out scoring
STATS_CHUNK = 1024  # episodes per update of the observation statistics
MIN_SPLIT_EPISODES = 20  # smaller batches get no held-out split (every episode trains)
# ours: the held-out episodes scored by a fit, at most (the smallest hashes of the held-out
# side): scoring the whole split of a large buffer cost more than the fit's updates (decision
# "heldout-selection")
MAX_HELDOUT_EPISODES = 1024
OBS_NORM_EPS = 1e-4  # ours: floor of the running std that standardises the observations


def cpu_state(tree: Any) -> Any:
    """A copy of a (nested) state with every tensor on the CPU: a model's ``state_dict`` is
    device-free, so a state saved on one device loads on any other."""
    if isinstance(tree, torch.Tensor):
        return tree.detach().to("cpu", copy=True)
    if isinstance(tree, dict):
        return {k: cpu_state(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(cpu_state(v) for v in tree)
    return copy.deepcopy(tree)


def move_optimizer(optimizer: torch.optim.Optimizer, device: torch.device) -> None:
    """Move an optimiser's state (e.g. Adam's moments) to ``device``, beside its parameters."""
    for state in optimizer.state.values():
        for key, value in state.items():
            if isinstance(value, torch.Tensor) and key != "step":
                state[key] = value.to(device)


class Inputs:
    """Torch inputs of a set of episodes: standardised observation features ``x``, one-hot
    ``a``/``e``, mask ``m``, scaled target ``q``."""

    def __init__(self, x: torch.Tensor, a: torch.Tensor, e: torch.Tensor, m: torch.Tensor,
                 q: torch.Tensor, idx: np.ndarray | None = None) -> None:
        self.x, self.a, self.e, self.m, self.q = x, a, e, m, q
        self.idx = idx  # the episodes' indices in the batch they were drawn from, if known

    def select(self, rows: np.ndarray) -> "Inputs":
        """The episodes at positions ``rows``."""
        pick = torch.as_tensor(rows, device=self.x.device)
        return Inputs(self.x[pick], self.a[pick], self.e[pick], self.m[pick], self.q[pick],
                      None if self.idx is None else self.idx[rows])

    @property
    def n_episodes(self) -> int:
        return int(self.m.shape[0])

    def chunks(self, size: int) -> Iterator["Inputs"]:
        """Consecutive views of at most ``size`` episodes (no copies), in order."""
        for start in range(0, self.n_episodes, size):
            sl = slice(start, start + size)
            yield Inputs(self.x[sl], self.a[sl], self.e[sl], self.m[sl], self.q[sl])


def heldout_r2(val: Inputs | None, mse: float) -> float:
    """R^2 of Q on the held-out episodes ``val`` for a mean squared return error ``mse`` (in
    the units of ``val.q``): ``1 - mse / var(Q)``, the label-free readiness score (the
    regression of L_trans, Sec. 2.3, against predicting the held-out mean). NaN without a
    held-out split."""
    if val is None or val.n_episodes < 2:
        return float("nan")
    var = float(val.q.var(unbiased=False))
    return 1.0 - mse / var if var > 0 else float("nan")


class DecomposerBase:
    """Common state and helpers; ``config`` needs ``obs_dim``, ``n_actions``, ``n_agents``,
    ``seed`` and ``obs_vectors`` (:meth:`_split`: ``val_fraction``).

    The fit budget is the caller's, passed to every ``fit`` (decision "fit-budget"); a model
    without an inverse model (``trains_inv`` False) takes ``inv_steps = 0`` only."""

    method = "base"
    trains_inv = False  # whether fit trains a Phi_inv (inv_steps)

    def __init__(self, config: Any) -> None:
        self.config = config
        self.features = ObsFeatures(config.obs_dim, config.obs_vectors)
        self.obs_stats = RunningMoments(self.features.n_features)
        self.q_stats = RunningMoments(1)
        self.steps_stats = RunningMoments(1)  # real agent-steps per episode
        self.rng = np.random.default_rng(config.seed)
        # on the CPU whatever the device: the same seed draws the same noise everywhere
        self.torch_gen = torch.Generator().manual_seed(config.seed)
        self.device = torch.device("cpu")  # of the networks and the inputs (to_device)

    # -------------------------------------------------------------- device
    def _networks(self) -> list[torch.nn.Module]:
        """The model's torch modules (moved by :meth:`to_device`)."""
        raise NotImplementedError

    def _optimizers(self) -> list[torch.optim.Optimizer]:
        raise NotImplementedError

    def to_device(self, device: str | torch.device) -> "DecomposerBase":
        """Fit and infer on ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:1"``): the networks and
        the optimisers' state move there, the inputs are built there; the minibatch sampling
        and the latent noise stay on the CPU's generators, so a fit draws the same episodes
        and noise on every device. ``state_dict`` stays on the CPU. Returns the model."""
        device = torch.device(device)
        if device.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError(f"{self.method}: fit device {str(device)!r} asked for, but torch "
                               "sees no CUDA device here (a CPU build of torch, or no GPU)")
        for module in self._networks():
            module.to(device)
        for optimizer in self._optimizers():
            move_optimizer(optimizer, device)
        self.device = device
        return self

    def _rng_state(self) -> dict[str, Any]:
        """Copies of the minibatch sampler's and the latent noise's RNG states."""
        return {"rng": copy.deepcopy(self.rng.bit_generator.state),
                "torch_gen": self.torch_gen.get_state().clone()}

    def _set_rng_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.torch_gen.set_state(state["torch_gen"])

    def _base_state(self) -> dict[str, Any]:
        return {
            "method": self.method, "config": self.config.to_dict(),
            "obs_stats": self.obs_stats.state_dict(), "q_stats": self.q_stats.state_dict(),
            "steps_stats": self.steps_stats.state_dict(), **self._rng_state(),
        }

    def state_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def _load_state(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict`; atomic: a state that does not fit (another
        structure, a key missing) raises ``ValueError`` and leaves the model as it was."""
        backup = self.state_dict()
        try:
            self._load_state(state)
        except Exception as err:
            self._load_state(backup)
            if isinstance(err, KeyError):
                raise ValueError(f"load_state_dict: the state has no {err.args[0]!r} entry "
                                 "(not a state of this model)") from None
            if not isinstance(err, ValueError):
                raise ValueError(f"load_state_dict: the state does not fit this model "
                                 f"({err})") from err
            raise

    def _load_base_state(self, state: dict[str, Any], structural: tuple[str, ...]) -> Any:
        """``structural``: config fields that must equal the saved ones; the saved config goes
        through ``from_saved`` (the migration of an earlier version's fields) and is
        returned."""
        saved = type(self.config).from_saved(state["config"])
        for key in structural:
            if getattr(saved, key) != getattr(self.config, key):
                raise ValueError(f"load_state_dict: saved {key}={getattr(saved, key)!r} differs "
                                 f"from this model's {getattr(self.config, key)!r}")
        if state.get("method") != self.method:
            raise ValueError(f"load_state_dict: state of method {state.get('method')!r}, "
                             f"this model is {self.method!r}")
        self.obs_stats.load_state_dict(state["obs_stats"])
        self.q_stats.load_state_dict(state["q_stats"])
        self.steps_stats.load_state_dict(state["steps_stats"])
        self._set_rng_state({"rng": copy.deepcopy(state["rng"]), "torch_gen": state["torch_gen"]})
        return saved

    def _check(self, batch: TrajectoryBatch) -> None:
        if not isinstance(batch, TrajectoryBatch):
            raise ValueError(f"expected a TrajectoryBatch, got {type(batch).__name__}")
        c = self.config
        batch.check_compatible(c.obs_dim, c.n_actions, c.n_agents)

    def _fit_budget(self, trans_steps: int, inv_steps: int, batch_size: int
                    ) -> tuple[int, int, int]:
        """A fit's budget as integers; a negative count, a batch below 1 or Phi_inv updates
        for a model without one raise ``ValueError``."""
        budget = int(trans_steps), int(inv_steps), int(batch_size)
        if min(budget[:2]) < 0 or budget[2] < 1:
            raise ValueError("fit: trans_steps and inv_steps must be >= 0 and batch_size >= 1, "
                             f"got {budget}")
        if budget[1] and not self.trains_inv:
            raise ValueError(f"fit: {self.method} has no Phi_inv, so inv_steps must be 0 (its "
                             f"updates are trans_steps), got {budget[1]}")
        return budget

    def _update_statistics(self, batch: TrajectoryBatch) -> None:
        """Running statistics of the real steps' observation features, Q and episode lengths;
        the observations are added ``STATS_CHUNK`` episodes at a time, so the peak extra memory
        does not grow with the buffer (a whole-buffer float64 copy of N=15 episodes is
        several times the buffer's size)."""
        for start in range(0, batch.n_episodes, STATS_CHUNK):
            sl = slice(start, start + STATS_CHUNK)
            rows = batch.obs[sl][batch.mask[sl]].reshape(-1, self.config.obs_dim)
            self.obs_stats.update(self.features(rows))
        self.q_stats.update(batch.episode_return[:, None])
        self.steps_stats.update((batch.lengths * self.config.n_agents)[:, None])

    def _q_scale(self) -> float:
        """Running std of Q: ``Phi_trans`` works in units of ``std(Q)``."""
        return float(self.q_stats.std(1e-6)[0]) if self.q_stats.count > 1 else 1.0

    def _step_baseline(self) -> float:
        """``mean(Q) / mean(real agent-steps per episode)``: the part of Q spread evenly over
        the agent-steps, so that Phi_trans regresses the centred, scaled return:
        ``r_tilde = std(Q) * Phi_trans + baseline``."""
        if self.q_stats.count == 0:
            return 0.0
        return float(self.q_stats.mean[0] / max(self.steps_stats.mean[0], 1.0))

    def _split(self, batch: TrajectoryBatch) -> tuple[np.ndarray, np.ndarray]:
        """(train, validation) episode indices, train in random order.

        An episode's side is a function of its content (a hash of its first observations and
        Q), not of its position: a buffer that grows or turns over between fits keeps every
        episode on the side it was on, so the held-out score of a later fit never rates a
        state on episodes that an earlier fit trained on. Of a held-out side larger than
        ``MAX_HELDOUT_EPISODES``, the episodes with the smallest hashes are scored.
        """
        n = batch.n_episodes
        if n < MIN_SPLIT_EPISODES or self.config.val_fraction == 0:
            return self.rng.permutation(n), np.zeros(0, dtype=np.int64)
        first = np.ascontiguousarray(batch.obs[:, 0], dtype=np.float32).reshape(n, -1)
        q = np.ascontiguousarray(batch.episode_return, dtype=np.float32)
        u = np.array([int.from_bytes(hashlib.blake2b(first[i].tobytes() + q[i].tobytes(),
                                                     digest_size=8).digest(), "little")
                      for i in range(n)], dtype=np.uint64) / float(2**64)
        is_val = u < self.config.val_fraction
        val = np.flatnonzero(is_val)
        if val.size > MAX_HELDOUT_EPISODES:  # the rest stay held out, unscored
            val = np.sort(val[np.argsort(u[val], kind="stable")[:MAX_HELDOUT_EPISODES]])
        return self.rng.permutation(np.flatnonzero(~is_val)), val

    def _minibatches(self, batch: TrajectoryBatch, idx: np.ndarray, steps: int,
                     batch_size: int) -> Iterator[Inputs]:
        size = min(batch_size, idx.size)
        for _ in range(steps):
            yield self._inputs(batch, self.rng.choice(idx, size=size, replace=False))

    def _inputs(self, batch: TrajectoryBatch, idx: np.ndarray | slice) -> Inputs:
        c = self.config
        mean = self.obs_stats.mean.astype(np.float32)
        std = self.obs_stats.std(OBS_NORM_EPS).astype(np.float32)
        x = (self.features(batch.obs[idx]) - mean) / std
        mask = batch.mask[idx]
        actions = np.where(mask[..., None], batch.actions[idx], 0)
        dev = self.device
        a = torch.nn.functional.one_hot(torch.as_tensor(actions).to(dev), c.n_actions).float()
        b, t = mask.shape
        e = torch.eye(c.n_agents, device=dev).expand(b, t, c.n_agents, c.n_agents)
        steps = mask.sum(axis=1) * c.n_agents
        q = (batch.episode_return[idx] - self._step_baseline() * steps) / self._q_scale()
        q = torch.as_tensor(q, dtype=torch.float32)
        return Inputs(torch.as_tensor(x, dtype=torch.float32).to(dev), a, e,
                      torch.as_tensor(mask, dtype=torch.float32).to(dev), q.to(dev),
                      idx if isinstance(idx, np.ndarray) else None)

    def _map(self, batch: TrajectoryBatch, fn: Callable[[Inputs], torch.Tensor],
             chunk: int = INFERENCE_CHUNK) -> np.ndarray:
        """Apply ``fn(inputs) -> [b, T, N]`` chunk-wise without gradients; masked steps -> 0."""
        out = np.zeros(batch.mask.shape + (self.config.n_agents,), dtype=np.float32)
        with torch.no_grad():
            for start in range(0, batch.n_episodes, chunk):
                sl = slice(start, start + chunk)
                inp = self._inputs(batch, sl)
                out[sl] = (fn(inp) * inp.m[..., None]).cpu().numpy()
        return out
