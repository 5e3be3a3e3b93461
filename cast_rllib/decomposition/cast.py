"""CAST: causality-inspired spatial-temporal return decomposition (paper Sec. 2.3, App. I).

Generative model ``Phi_m = [Phi_trans, Phi_inv]`` fitted on complete episodes from the episodic
return Q alone (Algorithm 1, lines 7-18):

1. ``Phi_trans`` predicts each agent's *transformed* reward ``r_tilde_t^n``, trained with
   ``L_trans = E_tau (Q - sum_t sum_n Phi_trans(o_t^n, a_t^n))^2`` (Sec. 2.3, Eq. 4).
2. ``Phi_inv`` is an iVAE whose latent is the individual reward ``r_t^n`` (Eq. 3): prior
   ``phi_f(C^n * o_t^n, a_t^n)``, encoder ``phi_enc(C^n * o_t^n, a_t^n, r_tilde_t)``, decoder
   ``phi_g(r_t) -> r_tilde_t``, causal mask ``C = sigmoid(phi_cau)``; loss Eq. 5 = reconstruction
   of ``r_tilde`` (Phi_trans output, gradients stopped) + KL(encoder || prior) + lambda sum C,
   with a reparameterised (sampled) latent.

The reward used for policy learning is the prior's mean ``phi_f(C^n * o_t^n, a_t^n)`` (decision
"reward-network"; ``reward_network="phi_enc"`` reads the encoder instead);
``individual_rewards(batch, "phi_enc")`` gives the encoder's posterior mean, the paper's choice
(Sec. 2.3: "the prediction of r_t^n from phi_enc is more informative").
Either is identifiable up to a monotone transform (Prop. 2.1).

Numerics (ours): observations are standardised with running statistics; ``L_trans`` regresses
``(Q - b * #agent-steps) / std(Q)`` with ``b`` the running mean of Q per agent-step (so
``r_tilde = std(Q) * Phi_trans + b``); ``r_tilde`` is mapped per agent onto N(0, 1) through its
quantiles for the iVAE (decision "rank-gauss"); a validation split of each fit's batch selects,
label-free, the best Phi_trans (held-out ``L_trans``) and Phi_inv (held-out negative ELBO) seen
during that fit.
"""

from __future__ import annotations

import copy
import warnings
from typing import Any

import numpy as np
import torch

from cast_rllib.decomposition.base import (INFERENCE_CHUNK, MIN_SPLIT_EPISODES, DecomposerBase,
                                           Inputs, cpu_state, heldout_r2)
from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.decomposition.config import HIDDEN_FIELDS, CASTConfig
from cast_rllib.decomposition.ivae import LATENT_NETWORKS, PhiInv
from cast_rllib.decomposition.networks import TransNetwork


RESTART_SEED_STRIDE = 1_000_003  # seeds of inv_restarts' extra Phi_inv inits
# The default fit budget, for offline use; under RLlib the connector passes its own
# (RedistributionConfig: trans_steps, inv_steps, fit_batch_size; decision "fit-budget").
TRANS_STEPS = 50  # Phi_trans updates per fit (Table A3 "train_batches")
INV_STEPS = 60  # Phi_inv updates per fit (Table A3)
BATCH_SIZE = 512  # episodes per minibatch (I.4: "we sample 512 trajectories")


class CASTModel(DecomposerBase):
    """The CAST reward decomposer (``method = "cast"``); see the module docstring."""

    method = "cast"
    trains_inv = True  # CAST-L / CA-T build no Phi_inv

    def __init__(self, config: CASTConfig) -> None:
        super().__init__(config)
        c = config
        self.feat_dim = self.features.n_features
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(c.seed)
            self.phi_trans = TransNetwork(self.feat_dim, c.n_actions, c.n_agents,
                                          hidden=c.trans_hidden)
            self.phi_inv = self._new_phi_inv() if self.trains_inv else None
        self.opt_trans = torch.optim.Adam(self.phi_trans.parameters(), lr=c.lr_trans)
        self.rt_mean = np.zeros(c.n_agents)
        self.n_fits = 0
        self.trans_updates = 0
        self.inv_updates = 0

    # ================================================================ public API
    def fit(self, batch: TrajectoryBatch, *, trans_steps: int = TRANS_STEPS,
            inv_steps: int | None = None, batch_size: int = BATCH_SIZE) -> dict[str, float]:
        """Continue training on minibatches of ``batch_size`` episodes from ``batch``.

        Algorithm 1: ``trans_steps`` Phi_trans updates, then ``inv_steps`` Phi_inv updates
        (None: Table A3's 60, or 0 for CAST-L / CA-T, which have no Phi_inv). The budget is
        the caller's: under RLlib the connector passes all three at every fit (decision
        "fit-budget"), the defaults are the paper's. Returns the final losses (train and
        held-out).
        """
        self._check(batch)
        if inv_steps is None:
            inv_steps = INV_STEPS if self.trains_inv else 0
        trans_steps, inv_steps, batch_size = self._fit_budget(trans_steps, inv_steps, batch_size)
        if inv_steps > 0 and self.trans_updates + trans_steps == 0:
            raise ValueError("fit: Phi_trans has never been trained; the iVAE needs its output")
        self._update_statistics(batch)
        train_idx, val_idx = self._split(batch)
        val = self._inputs(batch, val_idx) if val_idx.size else None
        info: dict[str, float] = {}

        info.update(self._fit_trans(batch, train_idx, val, trans_steps, batch_size))
        frozen_rt = FrozenRt(self._frozen_rt, batch.n_episodes, batch.horizon,
                             self.config.n_agents)
        self._update_rt_statistics(batch, train_idx, frozen_rt)
        if inv_steps > 0:
            info.update(self._fit_inv(batch, train_idx, val, inv_steps, batch_size, frozen_rt))
        self.n_fits += 1
        if self.learns_causal_mask:
            info["mask_density"] = float(self.causal_mask(hard=True).astype(bool).mean())
        return info

    def transformed_rewards(self, batch: TrajectoryBatch) -> np.ndarray:
        """Phi_trans's transformed individual rewards ``r_tilde [B, T, N]`` in units of Q."""
        self._check(batch)
        scale, base = self._q_scale(), self._step_baseline()
        shift = torch.as_tensor(self._agent_shift(), dtype=torch.float32, device=self.device)
        return self._map(batch, lambda inp: (self._rt(inp) + shift) * scale + base)

    def individual_rewards(self, batch: TrajectoryBatch, network: str = "phi_enc"
                           ) -> np.ndarray:
        """The individual reward ``r [B, T, N]`` as the mean of the latent under the hard mask
        (Eq. A42): phi_enc's posterior mean (paper Sec. 2.3, the default) or, ``network=
        "phi_f"``, the prior's mean (which reads no ``r_tilde``; the redistributed one)."""
        self._check(batch)
        self._need_phi_inv()
        if network not in LATENT_NETWORKS:
            raise ValueError(f"network must be one of {LATENT_NETWORKS}, got {network!r}")
        needs_rt = network == "phi_enc"  # the prior reads no r_tilde: skip Phi_trans
        return self._map(batch, lambda inp: self.phi_inv.individual_rewards(
            inp, self._rt(inp) if needs_rt else None, network))

    @property
    def learns_causal_mask(self) -> bool:
        """Whether the model has a causal mask (CAST; CAST-L and CA-T have no Phi_inv)."""
        return self.trains_inv

    def _need_phi_inv(self) -> None:
        if self.phi_inv is None:
            raise ValueError(f"{self.method} has no Phi_inv (no latent r, no causal mask)")

    def causal_mask(self, hard: bool = True) -> np.ndarray:
        """``C = sigmoid(phi_cau) [N, D]``; ``hard``: entries below the threshold are 0
        (Eq. A42)."""
        self._need_phi_inv()
        return self.phi_inv.causal_mask(hard)

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        """The per-step, per-agent reward used for policy learning: the latent ``r``'s mean
        from ``config.reward_network`` (the prior phi_f by default, decision
        "reward-network"; phi_enc reads Phi_trans's r_tilde, Eq. 3)."""
        return self.individual_rewards(batch, self.config.reward_network)

    def state_dict(self) -> dict[str, Any]:
        """The model's state; CAST-L / CA-T hold no ``phi_inv`` (those saved by earlier
        versions, with an untrained one, load: it is ignored)."""
        inv = {} if self.phi_inv is None else {"phi_inv": self.phi_inv.state_dict()}
        return {
            **self._base_state(),
            "phi_trans": cpu_state(self.phi_trans.state_dict()),
            "opt_trans": cpu_state(self.opt_trans.state_dict()),
            **inv, "rt_mean": self.rt_mean.copy(),
            "counters": (self.n_fits, self.trans_updates, self.inv_updates),
        }

    def _networks(self) -> list[torch.nn.Module]:
        return [self.phi_trans] + ([] if self.phi_inv is None else [self.phi_inv.nets])

    def _optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.opt_trans] + ([] if self.phi_inv is None else [self.phi_inv.opt])

    def _load_state(self, state: dict[str, Any]) -> None:
        self._load_base_state(state, ("obs_dim", "n_actions", "n_agents", "obs_vectors",
                                      *HIDDEN_FIELDS))
        self.phi_trans.load_state_dict(state["phi_trans"])
        self.opt_trans.load_state_dict(state["opt_trans"])
        if self.phi_inv is not None:
            self.phi_inv.load_state_dict(state["phi_inv"])
        self.rt_mean = np.array(state["rt_mean"])
        self.n_fits, self.trans_updates, self.inv_updates = state["counters"]

    # ============================================================ training steps
    def _fit_trans(self, batch: TrajectoryBatch, train_idx: np.ndarray, val: Inputs | None,
                   steps: int, batch_size: int) -> dict[str, float]:
        """Phi_trans updates on L_trans (Sec. 2.3), keeping the best held-out state."""
        trans = self.phi_trans
        loss, best = self._train_selected(
            batch, train_idx, val, steps, batch_size,
            lambda inp: self._return_errors(inp).mean(),
            self.opt_trans, self._val_trans,
            lambda: copy.deepcopy(trans.state_dict()), trans.load_state_dict)
        self.trans_updates += steps
        return {"loss_trans": loss, "val_loss_trans": best, "val_r2_trans": heldout_r2(val, best)}

    def _fit_inv(self, batch: TrajectoryBatch, train_idx: np.ndarray, val: Inputs | None,
                 steps: int, batch_size: int, frozen_rt: "FrozenRt") -> dict[str, float]:
        """Phi_inv updates on L_ELBO (Eq. 5), keeping the best held-out state, then the
        latent conventions (:meth:`PhiInv.calibrate`) on a sample of the training episodes.
        In the first iVAE fit, ``inv_restarts`` inits are trained alike (the model's own first)
        and the lowest held-out negative ELBO wins (ties: the earlier); the RNGs then continue
        from where the model's own init left them, so the restarts change only which Phi_inv
        is kept (the same training as without restarts when the own init wins)."""
        restarts = self.config.inv_restarts if self.inv_updates == 0 else 1
        if restarts > 1 and val is None:
            warnings.warn(f"CASTConfig.inv_restarts={restarts}: the first iVAE fit has no "
                          f"held-out split ({batch.n_episodes} episodes; one needs at least "
                          f"{MIN_SPLIT_EPISODES}), so it trains the model's own Phi_inv init "
                          "only", stacklevel=3)
            restarts = 1
        score = self._val_elbo_fn(val)  # reads self.phi_inv, the candidate being trained
        runs, rng_after_own = [], None
        for k in range(restarts):
            if k:
                self.phi_inv = self._new_phi_inv(k)
            head = self.phi_inv
            runs.append((*self._train_selected(
                batch, train_idx, val, steps, batch_size,
                lambda inp: head.loss(inp, frozen_rt(inp), self.torch_gen), head.opt,
                score, head.params_state, head.nets.load_state_dict), k, head))
            if k == 0:
                rng_after_own = self._rng_state()
        self._set_rng_state(rng_after_own)
        loss, best, chosen, self.phi_inv = min(runs, key=lambda run: run[1])
        sample = self._inputs(batch, train_idx[: self.config.stats_episodes])
        self.phi_inv.calibrate(sample, frozen_rt(sample))
        self.inv_updates += steps
        info = {"loss_elbo": loss, "val_loss_elbo": best}
        if restarts > 1:
            info["inv_restart"] = float(chosen)
        return info

    def _new_phi_inv(self, restart: int = 0) -> PhiInv:
        """A Phi_inv; ``restart`` k > 0 (``inv_restarts``): drawn from seed ``seed + k *
        RESTART_SEED_STRIDE`` with the current r_tilde map (the model's own is drawn in
        ``__init__`` from the seeded RNG, after Phi_trans)."""
        c = self.config
        if not restart:
            return PhiInv(c, self.feat_dim, self.features.mask)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(c.seed + restart * RESTART_SEED_STRIDE)
            head = PhiInv(c, self.feat_dim, self.features.mask)
        head.normaliser.load_state_dict(self.phi_inv.normaliser.state_dict())
        head.nets.to(self.device)  # drawn on the CPU, as the model's own
        return head

    def _train_selected(self, batch, train_idx, val, steps, batch_size, loss_fn, optimizer,
                        val_fn, get_state, set_state) -> tuple[float, float]:
        """``steps`` optimiser updates on ``loss_fn`` (minibatches of ``batch_size``); every
        ``select_every`` updates (and at the end) score the held-out split with ``val_fn`` and
        finally restore the best state seen (the starting state included). Returns (last
        train loss, best held-out loss)."""
        select = self.config.select_every
        best = val_fn(val), get_state()
        loss = float("nan")
        for step, inp in enumerate(self._minibatches(batch, train_idx, steps, batch_size),
                                   start=1):
            loss_t = loss_fn(inp)
            optimizer.zero_grad(set_to_none=True)
            loss_t.backward()
            optimizer.step()
            loss = float(loss_t.detach())
            if val is not None and (step % select == 0 or step == steps):
                score = val_fn(val)
                if score < best[0]:
                    best = score, get_state()
        if val is None:
            return loss, loss
        set_state(best[1])
        return loss, best[0]

    # ============================================================ selection
    def _val_trans(self, val: Inputs | None, chunk: int = INFERENCE_CHUNK) -> float:
        """Held-out L_trans, ``chunk`` episodes per forward pass."""
        if val is None:
            return float("inf")
        with torch.no_grad():
            total = sum(float(self._return_errors(part).sum()) for part in val.chunks(chunk))
            return total / val.n_episodes

    def _val_elbo_fn(self, val: Inputs | None, chunk: int = INFERENCE_CHUNK):
        """Held-out negative ELBO of the current Phi_inv (:meth:`PhiInv.heldout_loss`);
        Phi_trans is frozen during the iVAE updates, so its output on the held-out split is
        computed once per fit."""
        if val is None or self.trans_updates == 0:
            return lambda _: float("inf")
        val_rt = self._frozen_rt(val)

        def score(_: Inputs | None) -> float:
            # the same noise for every candidate of this fit
            gen = torch.Generator().manual_seed(self.config.seed + 7919 * self.n_fits)
            return self.phi_inv.heldout_loss(val, val_rt, gen, chunk)
        return score

    def _agent_shift(self) -> np.ndarray:
        """Per-agent offsets (summing to 0) giving every agent's r_tilde the same mean
        (decision "align-agents")."""
        return self.rt_mean.mean() - self.rt_mean

    # ================================================================== helpers
    def _rt(self, inp: Inputs) -> torch.Tensor:
        """Phi_trans's raw output ``[B, T, N]`` (units of std(Q), before shift and baseline)."""
        return self.phi_trans(inp.x, inp.a, inp.e)

    def _return_errors(self, inp: Inputs) -> torch.Tensor:
        """Per episode ``(Q - sum_t sum_n Phi_trans)^2`` (the terms of L_trans, Sec. 2.3)."""
        return (inp.q - (self._rt(inp) * inp.m[..., None]).sum(dim=(1, 2))) ** 2

    def _frozen_rt(self, inp: Inputs) -> torch.Tensor:
        """``_rt`` with gradients stopped (the iVAE's input and target, Eq. 5), computed
        ``INFERENCE_CHUNK`` episodes at a time."""
        with torch.no_grad():
            return torch.cat([self._rt(part) for part in inp.chunks(INFERENCE_CHUNK)])

    def _update_rt_statistics(self, batch: TrajectoryBatch, idx: np.ndarray,
                              frozen_rt: "FrozenRt") -> None:
        """Per-agent mean of r_tilde (:meth:`_agent_shift`) and Phi_inv's normaliser, on a
        sample of the fit's training episodes."""
        if self.trans_updates == 0:
            return
        inp = self._inputs(batch, idx[: self.config.stats_episodes])
        real = frozen_rt(inp)[inp.m.bool()].cpu().numpy()  # [M, N]
        self.rt_mean = real.mean(axis=0).astype(np.float64)
        if self.phi_inv is not None:
            self.phi_inv.normaliser.fit(real)


class FrozenRt:
    """Phi_trans's output ``[B, T, N]`` on the episodes of one fit's batch, computed once per
    episode and kept: Phi_trans is frozen from the end of its updates to the end of the fit
    (statistics, iVAE updates and restarts, calibration), so an episode drawn again reads the
    same values. ``rt_fn`` maps :class:`Inputs` carrying their episode indices to them."""

    def __init__(self, rt_fn, n_episodes: int, horizon: int, n_agents: int) -> None:
        self.rt_fn = rt_fn
        self.values: torch.Tensor | None = None  # on the inputs' device, from the first call
        self.shape = (n_episodes, horizon, n_agents)
        self.known = np.zeros(n_episodes, dtype=bool)

    def __call__(self, inp: Inputs) -> torch.Tensor:
        if self.values is None:
            self.values = torch.zeros(self.shape, device=inp.x.device)
        new = np.flatnonzero(~self.known[inp.idx])
        if new.size:
            rows = torch.as_tensor(inp.idx[new], device=self.values.device)
            self.values[rows] = self.rt_fn(inp.select(new))
            self.known[inp.idx[new]] = True
        return self.values[torch.as_tensor(inp.idx, device=self.values.device)]


class CASTLinear(CASTModel):
    """CAST-L (Sec. 3.2): redistributes Phi_trans's transformed rewards (linear assignment);
    it builds, trains and saves Phi_trans only."""

    method = "cast_l"
    trains_inv = False

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        return self.transformed_rewards(batch)


class CATeam(CASTModel):
    """CA-T (Sec. 3.2): the per-step team reward ``sum_n r_tilde_t^n`` to every agent
    (temporal credit assignment only; Phi_trans only, as CAST-L)."""

    method = "ca_t"
    trains_inv = False

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        rt = self.transformed_rewards(batch)
        return np.repeat(rt.sum(axis=-1, keepdims=True), rt.shape[-1], axis=-1)
