"""``RewardRedistribution``: a learner ``ConnectorV2`` that drives any ``RewardDecomposer``.

Placed before RLlib's ``AddOneTsToEpisodesAndTruncate`` (so it sees the raw T-step episodes,
and GAE reads the rewritten rewards; decision "connector-placement"), on each learner update it

1. converts the iteration's complete episodes to a :class:`TrajectoryBatch` (observations,
   actions, next observations and the env's episodic return Q; **never the infos**) and
   appends them to a bounded FIFO trajectory buffer (paper: ``Phi_m`` replay buffer);
2. after ``warmup_episodes`` and then every ``fit_every`` iterations (Algorithm 1's M; by
   default ``max(10, N)``) fits the decomposer on the buffer (``trans_steps`` +
   ``inv_steps`` updates on minibatches), by default in a background worker whose fit is
   swapped in ``fit_every`` iterations later;
3. once a fitted model explains Q on held-out episodes (``ready_r2``, label-free), rewrites
   every agent's reward at steps ``0..T-1`` with ``sign * redistribute(batch)``; the
   artificial bootstrap step that PPO appends afterwards keeps reward 0. Until then, the
   env's rewards (Q at the last step) are left as they are.

Ground-truth methods (``gt``, ``gt_trans``, ``gt_team``) copy the env's infos instead
(``gt_rank``: the individual reward through a per-agent rank-Gauss map fitted on the first
batch and then frozen), and
``episodic`` rewrites nothing. The infos are also read, after the rewrite, for the live
recovery metrics (Spearman against the true individual reward, catch attribution) and
nothing else.
"""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np
import torch
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core import ALL_MODULES

from cast_rllib.connectors.background_fit import (FitReplay, FitWorker, fit_result,
                                                  on_device, resolve_device)
from cast_rllib.connectors.buffer import TrajectoryBuffer
from cast_rllib.connectors.config import RedistributionConfig, default_fit_every
from cast_rllib.connectors.episodes import EpisodeArrays, episodes_to_arrays, write_rewards
from cast_rllib.connectors.methods import GROUND_TRUTH, LEARNED, MONOTONE_MAPPED
from cast_rllib.decomposition import TrajectoryBatch
from cast_rllib.decomposition.metrics import (catch_attribution, catch_credit, pearson,
                                              spearman)
from cast_rllib.decomposition.rt_normalisation import RankGauss

METRIC_PREFIX = "decomposition/"
class RewardRedistribution(ConnectorV2):
    """Learner connector piece; see the module docstring."""

    def __init__(self, input_observation_space=None, input_action_space=None, *,
                 config: dict[str, Any] | RedistributionConfig | None = None, **kwargs) -> None:
        super().__init__(input_observation_space, input_action_space, **kwargs)
        self.cfg = (config if isinstance(config, RedistributionConfig)
                    else RedistributionConfig.from_dict(config))
        self.decomposer = None
        self._dims: tuple[int, int, int] | None = None  # obs_dim, n_actions, n_agents
        self.buffer = TrajectoryBuffer(self.cfg.buffer_size)
        self.iteration = 0
        self.since_fit = 0
        self.n_fits = 0
        self.agent_ids: list[str] | None = None
        self.last_fit: dict[str, float] = {}
        self.ready = self.cfg.ready_r2 is None  # readiness rule (latched once reached)
        self._worker = FitWorker(self.cfg.async_fit_threads, self.cfg.async_fit_cpus,
                                 self.cfg.async_fit_gpus, self.cfg.fit_device)
        # the background fit: an ObjectRef, a restored result, or a restored FitReplay (started
        # again at the next call); what it started from; the iteration it is swapped in at
        self._pending: Any = None
        self._fit_start: FitReplay | None = None
        self._swap_at: int | None = None
        self._gt_map: RankGauss | None = None  # gt_rank's frozen map (fitted on first batch)
        # reward_map: the policy-side map of a learned reward, refitted after every swap
        self._reward_map: RankGauss | None = None
        self._map_fits = 0  # the model (n_fits) it was fitted for

    # ------------------------------------------------------------------ pipeline
    def __call__(self, *, rl_module, batch, episodes, explore=None, shared_data=None,
                 metrics=None, **kwargs):
        if not episodes:
            return batch
        self.iteration += 1
        self.since_fit += 1
        arrays = episodes_to_arrays(episodes, self.agent_ids)
        self.agent_ids = arrays.agent_ids
        method = self.cfg.method
        timing = {"fit_seconds": 0.0, "fit_wait_seconds": 0.0}
        new_rewards: np.ndarray | None = None
        if method in LEARNED:
            self._ensure_decomposer(arrays, rl_module, episodes)
            if isinstance(self._pending, FitReplay):  # restored while it ran: run it again
                model = self._new_decomposer()
                model.load_state_dict(self._pending.decomposer)
                self._pending = self._worker.replay(model, self.buffer, self._fit_start)
            self.buffer.add(arrays.batch)
            self._worker.add(arrays.batch)
            if self._pending is not None and self.iteration >= self._swap_at:
                timing = self._collect_async_fit()
            if self._should_fit():
                self.since_fit = 0
                if self.cfg.async_fit:
                    self._start_async_fit()
                else:
                    start = time.perf_counter()
                    trans_steps, inv_steps, batch_size = self._fit_steps()
                    on_device(self.decomposer, resolve_device(self.cfg.fit_device))
                    try:
                        info = self.decomposer.fit(self.buffer.as_batch(), trans_steps=trans_steps,
                                                   inv_steps=inv_steps, batch_size=batch_size)
                    finally:
                        on_device(self.decomposer, "cpu")  # the redistribution runs here
                    timing["fit_seconds"] = time.perf_counter() - start
                    timing["fit_wait_seconds"] = timing["fit_seconds"]
                    self._finish_fit(info)
            if self.n_fits and self.ready:
                new_rewards = self.policy_rewards(arrays.batch)
        elif method in GROUND_TRUTH:
            new_rewards = self._ground_truth(arrays, GROUND_TRUTH[method])
            if method in MONOTONE_MAPPED:
                new_rewards = self._monotone_map(new_rewards, arrays.batch.mask)
        if new_rewards is not None:
            write_rewards(episodes, arrays, new_rewards)
        if metrics is not None:
            self._log(metrics, arrays, new_rewards, timing)
        return batch

    def _should_fit(self) -> bool:
        if self._pending is not None or len(self.buffer) < max(1, self.cfg.warmup_episodes):
            return False
        return self.n_fits == 0 or self.since_fit >= self.fit_every

    @property
    def fit_every(self) -> int:
        """Iterations between fits: ``fit_every``, or by default :func:`default_fit_every` of
        the episodes' number of agents."""
        if self.cfg.fit_every is not None:
            return int(self.cfg.fit_every)
        if self._dims is None:
            raise RuntimeError("fit_every=None needs the number of agents: no episodes seen yet")
        return default_fit_every(self._dims[2])

    def _fit_steps(self) -> tuple[int, int, int]:
        """The next fit's budget, passed whole to the decomposer's ``fit``: (Phi_trans
        updates, Phi_inv updates -- 0 for a decomposer without one --, minibatch episodes);
        the warm-up fit's updates for the first."""
        c = self.cfg
        trans, inv = c.trans_steps, c.inv_steps
        if self.n_fits == 0:
            trans = trans if c.warmup_trans_steps is None else c.warmup_trans_steps
            inv = inv if c.warmup_inv_steps is None else c.warmup_inv_steps
        return trans, inv if getattr(self.decomposer, "trains_inv", True) else 0, c.fit_batch_size

    def _finish_fit(self, info: dict[str, float]) -> None:
        self.last_fit = {k: float(v) for k, v in info.items()}
        self.n_fits += 1
        if not self.ready:  # a decomposer that reports no score (STAS) is not gated
            score = self.last_fit.get("val_r2_trans")
            self.ready = score is None or (np.isfinite(score) and score >= self.cfg.ready_r2)

    def _start_async_fit(self) -> None:
        """Start a fit of the decomposer on the buffer in the fit worker (see ``async_fit``);
        the decomposer in use stays as it is until the swap."""
        if not self._worker.synced:
            self._worker.load(self.decomposer, self.buffer)
        steps = self._fit_steps()
        self._fit_start = FitReplay(copy.deepcopy(self.decomposer.state_dict()),
                                    len(self.buffer), self.buffer.horizon, steps)
        self._pending = self._worker.fit(*steps)
        self._swap_at = self.iteration + self.fit_every

    def _pending_result(self) -> tuple[Any, dict[str, float], float]:
        if isinstance(self._pending, tuple):  # restored from a checkpoint
            return self._pending
        return fit_result(self._pending)

    def _collect_async_fit(self) -> dict[str, float]:
        """Swap in the pending background fit, waiting for it if it is still running."""
        start = time.perf_counter()
        model, info, seconds = self._pending_result()
        wait = time.perf_counter() - start
        self._pending, self._fit_start, self._swap_at = None, None, None
        self.decomposer = model
        self._finish_fit(info)
        return {"fit_seconds": seconds, "fit_wait_seconds": wait}

    def close(self) -> None:
        """Stop the fit worker (a pending fit is dropped)."""
        self._worker.close()

    def _ensure_decomposer(self, arrays: EpisodeArrays, rl_module, episodes) -> None:
        dims = (arrays.batch.obs_dim, _n_actions(rl_module, episodes, arrays.agent_ids[0]),
                arrays.batch.n_agents)
        if self.decomposer is None:
            self._dims = dims
            self.decomposer = self._new_decomposer()
        elif dims != self._dims:
            raise ValueError(f"episodes changed shape (obs_dim, n_actions, n_agents) from "
                             f"{self._dims} to {dims}")

    def _new_decomposer(self):
        model = LEARNED[self.cfg.method](*self._dims, self.cfg.seed, dict(self.cfg.decomposer))
        if self.cfg.ready_r2 is not None and getattr(getattr(model, "config", None),
                                                     "val_fraction", None) == 0:
            raise ValueError("ready_r2 reads the held-out R^2 of Q, but the decomposer holds "
                             "no episodes out (val_fraction=0): set ready_r2=None or "
                             "val_fraction > 0")
        return model

    @staticmethod
    def _ground_truth(arrays: EpisodeArrays, key: str) -> np.ndarray:
        values = arrays.infos[key]
        if np.isnan(values[arrays.batch.mask]).any():
            raise ValueError(f"ground-truth method needs infos[agent][{key!r}] at every step; "
                             "the env does not provide it")
        return np.where(arrays.batch.mask[..., None], values, 0.0)

    def _monotone_map(self, values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """``gt_rank``: each agent's ``values [B, T, N]`` through a rank-Gauss map fitted on
        the first batch's valid steps and frozen from then on (masked steps stay 0)."""
        if self._gt_map is None:
            self._gt_map = RankGauss(values.shape[-1])
            self._gt_map.fit(values[mask])
        return _apply(self._gt_map, values, mask)

    def policy_rewards(self, batch: TrajectoryBatch) -> np.ndarray:
        """The reward PPO learns from on ``batch``, ``[B, T, N]`` (what the connector writes
        into the episodes; ``explain`` shows the same): ``sign`` times the decomposer's
        redistributed reward, blended by ``map_weight`` into ``reward_map``'s. The monotone
        maps carry the sign too; ``transformed`` does not: Phi_trans's r_tilde is in Q's
        units, oriented by Q (Eq. 2), while the sign orients a learned latent (paper Sec. 2.4).
        Decision "reward-map"."""
        kind, weight = self.cfg.reward_map, self.map_weight
        if kind == "transformed" and weight == 1.0:  # past the hand-over: no latent needed
            return self.decomposer.transformed_rewards(batch)  # masked steps are 0
        raw = self.decomposer.redistribute(batch)
        own = self.cfg.sign * raw
        if kind == "none" or weight == 0.0:
            return own
        mapped = (self.decomposer.transformed_rewards(batch) if kind == "transformed"
                  else self.cfg.sign * self._monotone_mapped(raw, batch.mask))
        return mapped if weight == 1.0 else (1.0 - weight) * own + weight * mapped

    def _monotone_mapped(self, values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The redistributed reward ``values [B, T, N]`` through ``reward_map``'s per-agent
        monotone map, fitted (label-free) on the buffer's latest ``reward_map_episodes`` after
        each swap: onto N(0, 1) (``rank_gauss``) or onto the quantiles of each agent's own
        Phi_trans r_tilde (``r_tilde``: the latent's order, the return's magnitudes)."""
        if self._reward_map is None or self._map_fits != self.n_fits:
            sample = self.buffer.latest(self.cfg.reward_map_episodes)
            onto = (self.decomposer.transformed_rewards(sample)[sample.mask]
                    if self.cfg.reward_map == "r_tilde" else None)
            self._reward_map = RankGauss(values.shape[-1])
            self._reward_map.fit(self.decomposer.redistribute(sample)[sample.mask], onto)
            self._map_fits = self.n_fits
        return _apply(self._reward_map, values, mask)

    @property
    def map_weight(self) -> float:
        """The weight ``w`` of ``reward_map`` in the policy's reward at this iteration: 1
        without a ``reward_map_ramp``, else 0 before its start, 1 from its end, linear in
        between (decision "reward-map")."""
        if self.cfg.reward_map_ramp is None:
            return 1.0
        start, end = self.cfg.reward_map_ramp
        if self.iteration >= end:
            return 1.0
        return 0.0 if self.iteration <= start else (self.iteration - start) / (end - start)

    def _log(self, metrics, arrays: EpisodeArrays, new_rewards: np.ndarray | None,
             timing: dict[str, float]) -> None:
        seen = arrays.env_rewards if new_rewards is None else new_rewards
        mask = arrays.batch.mask
        values = {**timing, "buffer_episodes": float(len(self.buffer)),
                  "num_fits": float(self.n_fits)}
        for name, key in (("spearman_individual", "individual_reward"),
                          ("spearman_transformed", "transformed_reward")):
            truth = arrays.infos[key]
            if not np.isnan(truth[mask]).any():
                values[name] = float(spearman(seen, truth, mask))
        catches = arrays.infos["catches"]
        if not np.isnan(catches[mask]).any():
            values["catch_attribution"] = catch_attribution(seen, catches, mask)
            values["catch_credit_z"], values["catch_share"] = catch_credit(seen, catches, mask)
        if new_rewards is not None:  # label-free: the redistributed episode sum against Q
            totals = (new_rewards * mask[..., None]).sum(axis=(1, 2))
            values["redistributed_return"] = float(totals.mean() / arrays.batch.n_agents)
            values["return_corr"] = pearson(totals, arrays.batch.episode_return)
        values["ready"] = float(self.ready)
        if self.cfg.reward_map != "none":
            values["reward_map_weight"] = self.map_weight
        if self.last_fit:
            values["loss_trans"] = self.last_fit.get("loss_trans", float("nan"))
            values["loss_elbo"] = self.last_fit.get("loss_elbo", float("nan"))
            values["val_r2_trans"] = self.last_fit.get("val_r2_trans", float("nan"))
        if getattr(self.decomposer, "learns_causal_mask", False):
            values["causal_mask_density"] = float(self.decomposer.causal_mask(hard=True)
                                                   .astype(bool).mean())
        for name, value in values.items():
            metrics.log_value((ALL_MODULES, METRIC_PREFIX + name), value, window=1)

    # ------------------------------------------------------------------ state
    def _replayable(self) -> bool:
        """Whether the pending fit can be run again from a checkpoint (decision "fit-replay"):
        restored and not yet restarted, or running on the CPU (bit for bit again) with the
        buffer checkpointed and nothing ever evicted from it (its first episodes are there)."""
        if isinstance(self._pending, FitReplay):
            return True
        return (self._fit_start is not None and not isinstance(self._pending, tuple)
                and self.cfg.checkpoint_buffer and self.buffer.evicted == 0
                and self._worker.started_device == "cpu")

    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict[str, Any]:
        pending = None
        if self._pending is not None and self._replayable():  # no wait: the resume reruns it
            pending = {"replay": self._fit_start.to_dict(), "swap_at": self._swap_at}
        elif self._pending is not None:  # wait for it, keep it pending: the resume is exact
            model, info, seconds = self._pending_result()
            pending = {"decomposer": model.state_dict(), "info": dict(info),
                       "seconds": seconds, "swap_at": self._swap_at}
        return {
            "pending_fit": pending,
            "config": self.cfg.to_dict(),
            "iteration": self.iteration, "since_fit": self.since_fit, "n_fits": self.n_fits,
            "ready": self.ready,
            "agent_ids": self.agent_ids, "last_fit": dict(self.last_fit), "dims": self._dims,
            "decomposer": None if self.decomposer is None else self.decomposer.state_dict(),
            "buffer": self.buffer.state_dict() if self.cfg.checkpoint_buffer else None,
            "gt_map": None if self._gt_map is None else self._gt_map.state_dict(),
            "reward_map": (None if self._reward_map is None
                           else {**self._reward_map.state_dict(), "fits": self._map_fits}),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        saved = state["config"].get("method", "cast")  # not rebuilt: older keys stay readable
        if saved != self.cfg.method:
            raise ValueError(f"checkpoint was trained with method {saved!r}, "
                             f"this run uses {self.cfg.method!r}")
        self.iteration, self.since_fit = state["iteration"], state["since_fit"]
        self.n_fits, self.agent_ids = state["n_fits"], state["agent_ids"]
        self.ready = bool(state.get("ready", self.n_fits > 0 or self.cfg.ready_r2 is None))
        self.last_fit = dict(state["last_fit"])
        self._dims = None if state["dims"] is None else tuple(state["dims"])
        if state["decomposer"] is not None:
            self.decomposer = self._new_decomposer()
            self.decomposer.load_state_dict(state["decomposer"])
        if state["buffer"] is not None:
            self.buffer.load_state_dict(state["buffer"])
        self._gt_map = None
        if state.get("gt_map") is not None:
            self._gt_map = RankGauss(len(state["gt_map"]["knots"]))
            self._gt_map.load_state_dict(state["gt_map"])
        self._reward_map, self._map_fits = None, 0
        if state.get("reward_map") is not None:
            self._reward_map = RankGauss(len(state["reward_map"]["knots"]))
            self._reward_map.load_state_dict(state["reward_map"])
            self._map_fits = int(state["reward_map"]["fits"])
        self._worker.close()  # its replica is of another run: reloaded at the next fit
        self._pending, self._fit_start, self._swap_at = None, None, None
        pending = state.get("pending_fit")
        if pending is not None and "replay" in pending:
            self._pending = self._fit_start = FitReplay.from_dict(pending["replay"])
            self._swap_at = int(pending["swap_at"])
        elif pending is not None:
            model = self._new_decomposer()
            model.load_state_dict(pending["decomposer"])
            self._pending = (model, pending["info"], pending["seconds"])
            self._swap_at = int(pending["swap_at"])


def _apply(monotone: RankGauss, values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values [B, T, N]`` through a per-agent map; masked steps stay 0."""
    mapped = monotone(torch.as_tensor(values, dtype=torch.float64)).numpy()
    return np.where(mask[..., None], mapped, 0.0)


def _n_actions(rl_module, episodes, agent_id: str) -> int:
    module_id = episodes[0].module_for(agent_id)
    space = rl_module[module_id].action_space
    if not hasattr(space, "n"):
        raise ValueError(f"reward redistribution supports discrete actions only, got {space}")
    return int(space.n)
