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

The reward used for policy learning is the encoder's posterior mean (Sec. 2.3: "the prediction
of r_t^n from phi_enc is more informative"), identifiable up to a monotone transform (Prop. 2.1).

Numerics (ours, see :class:`CASTConfig`): observations are standardised with running
statistics; ``L_trans`` regresses ``(Q - b * #agent-steps) / std(Q)`` with ``b`` the running
mean of Q per agent-step (so ``r_tilde = std(Q) * Phi_trans + b``); ``r_tilde`` is standardised
per agent (or mapped onto N(0, 1) through its quantiles, ``rt_normalisation``) for the iVAE; a
validation split of each fit's batch selects, label-free, the best Phi_trans (held-out
``L_trans``) and Phi_inv (held-out negative ELBO) seen during that fit.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

from cast_rllib.decomposition.base import DecomposerBase, Inputs
from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.decomposition.config import CASTConfig
from cast_rllib.decomposition.networks import CASTNetworks, gaussian_kl, gaussian_nll
from cast_rllib.decomposition.rank_gauss import RankGauss


class CASTModel(DecomposerBase):
    """The CAST reward decomposer (``method = "cast"``); see the module docstring."""

    method = "cast"
    trains_inv = True  # CAST-L / CA-T only need Phi_trans

    def __init__(self, config: CASTConfig) -> None:
        super().__init__(config)
        c = config
        self._feat_dim = c.obs_dim * (2 if c.use_next_obs else 1)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(c.seed)
            self.nets = CASTNetworks(
                self._feat_dim, c.obs_dim, c.n_actions, c.n_agents,
                trans_hidden=c.trans_hidden, prior_hidden=c.prior_hidden,
                encoder_hidden=c.encoder_hidden, decoder_hidden=c.decoder_hidden,
                slope=c.leaky_relu_slope, mask_init_logit=c.mask_init_logit,
                decoder_logvar_init=c.decoder_logvar_init,
            )
        self.opt_trans = torch.optim.Adam(self.nets.phi_trans.parameters(), lr=c.lr_trans)
        self.opt_inv = torch.optim.Adam(self.nets.inv_parameters(), lr=c.lr_inv)
        self.rt_mean = np.zeros(c.n_agents)
        self.rt_std = np.ones(c.n_agents)
        self.rt_rank_gauss = RankGauss(c.n_agents, c.rt_knots)
        self.orientation = np.ones(c.n_agents)
        self.latent_mean = np.zeros(c.n_agents)
        self.latent_std = np.ones(c.n_agents)
        self.n_fits = 0
        self.trans_updates = 0
        self.inv_updates = 0

    # ================================================================ public API
    def fit(self, batch: TrajectoryBatch, trans_steps: int | None = None,
            inv_steps: int | None = None) -> dict[str, float]:
        """Continue training on minibatches of ``config.batch_size`` episodes from ``batch``.

        Algorithm 1: ``trans_steps`` Phi_trans updates, then ``inv_steps`` Phi_inv updates
        (defaults: Table A3's 50 / 60). Returns the final losses (train and held-out).
        """
        self._check(batch)
        c = self.config
        trans_steps = c.trans_steps if trans_steps is None else int(trans_steps)
        inv_steps = c.inv_steps if inv_steps is None else int(inv_steps)
        if trans_steps < 0 or inv_steps < 0:
            raise ValueError("trans_steps and inv_steps must be >= 0")
        self._update_statistics(batch)
        train_idx, val_idx = self._split(batch)
        val = self._inputs(batch, val_idx) if val_idx.size else None
        info: dict[str, float] = {}

        self.nets.train()
        info.update(self._fit_trans(batch, train_idx, val, trans_steps))
        self._update_rt_statistics(batch, train_idx)
        if self.trains_inv and inv_steps > 0 and self.trans_updates == 0:
            raise ValueError("fit: Phi_trans has never been trained; the iVAE needs its output")
        if self.trains_inv and inv_steps > 0:
            info.update(self._fit_inv(batch, train_idx, val, inv_steps))
            self._calibrate_latent(batch, train_idx)
        self.nets.eval()
        self.n_fits += 1
        info["mask_density"] = float(self.causal_mask(hard=True).astype(bool).mean())
        return info

    def transformed_rewards(self, batch: TrajectoryBatch) -> np.ndarray:
        """Phi_trans's transformed individual rewards ``r_tilde [B, T, N]`` in units of Q."""
        self._check(batch)
        scale, base = self._q_scale(), self._step_baseline()
        shift = torch.as_tensor(self._agent_shift(), dtype=torch.float32)
        return self._map(batch, lambda inp: (self.nets.transformed(inp.x, inp.a, inp.e) + shift)
                         * scale + base)

    def individual_rewards(self, batch: TrajectoryBatch) -> np.ndarray:
        """phi_enc's posterior mean of the individual reward ``r [B, T, N]`` (hard mask A42)."""
        self._check(batch)
        hard = torch.as_tensor(self.causal_mask(hard=True), dtype=torch.float32)
        mean, std, orient = (torch.as_tensor(v, dtype=torch.float32) for v in
                             (self.latent_mean, self.latent_std, self.orientation))

        def run(inp: Inputs) -> torch.Tensor:
            mu, _ = self._posterior(inp, hard)
            return (mu - mean) / std * orient
        return self._map(batch, run)

    def causal_mask(self, hard: bool = True) -> np.ndarray:
        """``C = sigmoid(phi_cau) [N, D]``; ``hard``: entries below the threshold are 0 (Eq. A42)."""
        with torch.no_grad():
            c = torch.sigmoid(self.nets.phi_cau).numpy().astype(np.float64)
        if hard:
            c = np.where(c < self.config.mask_threshold, 0.0, c)
        return c

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        """The per-step, per-agent reward used for policy learning (CAST: ``r``)."""
        return self.individual_rewards(batch)

    def state_dict(self) -> dict[str, Any]:
        return {
            **self._base_state(),
            "nets": copy.deepcopy(self.nets.state_dict()),
            "opt_trans": copy.deepcopy(self.opt_trans.state_dict()),
            "opt_inv": copy.deepcopy(self.opt_inv.state_dict()),
            "rt_mean": self.rt_mean.copy(), "rt_std": self.rt_std.copy(),
            "rt_rank_gauss": self.rt_rank_gauss.state_dict(),
            "orientation": self.orientation.copy(),
            "latent_mean": self.latent_mean.copy(), "latent_std": self.latent_std.copy(),
            "counters": (self.n_fits, self.trans_updates, self.inv_updates),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._load_base_state(state, ("obs_dim", "n_actions", "n_agents", "use_next_obs",
                                      "trans_hidden", "prior_hidden", "encoder_hidden",
                                      "decoder_hidden"))
        self.nets.load_state_dict(state["nets"])
        self.opt_trans.load_state_dict(state["opt_trans"])
        self.opt_inv.load_state_dict(state["opt_inv"])
        self.rt_mean = np.array(state["rt_mean"])
        self.rt_std = np.array(state["rt_std"])
        self.rt_rank_gauss.load_state_dict(state["rt_rank_gauss"])
        self.orientation = np.array(state["orientation"])
        self.latent_mean = np.array(state["latent_mean"])
        self.latent_std = np.array(state["latent_std"])
        self.n_fits, self.trans_updates, self.inv_updates = state["counters"]

    # ============================================================ training steps
    def _fit_trans(self, batch: TrajectoryBatch, train_idx: np.ndarray, val: Inputs | None,
                   steps: int) -> dict[str, float]:
        """Phi_trans updates on L_trans (Sec. 2.3), keeping the best held-out state."""
        trans = self.nets.phi_trans

        def loss_fn(inp: Inputs) -> torch.Tensor:
            pred = (self.nets.transformed(inp.x, inp.a, inp.e) * inp.m[..., None]).sum(dim=(1, 2))
            return ((inp.q - pred) ** 2).mean()

        loss, best = self._train_selected(
            batch, train_idx, val, steps, loss_fn, self.opt_trans, self._val_trans,
            lambda: copy.deepcopy(trans.state_dict()), trans.load_state_dict)
        self.trans_updates += steps
        return {"loss_trans": loss, "val_loss_trans": best}

    def _fit_inv(self, batch: TrajectoryBatch, train_idx: np.ndarray, val: Inputs | None,
                 steps: int) -> dict[str, float]:
        """Phi_inv updates on L_ELBO (Eq. 5), keeping the best held-out state."""
        def inv_state() -> dict[str, torch.Tensor]:
            return copy.deepcopy({k: v for k, v in self.nets.state_dict().items()
                                  if not k.startswith("phi_trans.")})

        loss, best = self._train_selected(
            batch, train_idx, val, steps, lambda inp: self._elbo_loss(inp, self.torch_gen),
            self.opt_inv, self._val_elbo, inv_state,
            lambda state: self.nets.load_state_dict(state, strict=False))
        self.inv_updates += steps
        return {"loss_elbo": loss, "val_loss_elbo": best}

    def _train_selected(self, batch, train_idx, val, steps, loss_fn, optimizer, val_fn,
                        get_state, set_state) -> tuple[float, float]:
        """``steps`` optimiser updates on ``loss_fn``; every ``select_every`` updates (and at the
        end) score the held-out split with ``val_fn`` and finally restore the best state seen
        (the starting state included). Returns (last train loss, best held-out loss)."""
        select = self.config.select_every
        best = val_fn(val), get_state()
        loss = float("nan")
        for step, inp in enumerate(self._minibatches(batch, train_idx, steps), start=1):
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

    def _elbo_loss(self, inp: Inputs, gen: torch.Generator) -> torch.Tensor:
        """Eq. 5 with a sampled latent (the reparameterisation trick), per real step."""
        c = self.config
        nets = self.nets
        with torch.no_grad():
            r_tilde = self._normalised_rt(inp)
        mask_soft = torch.sigmoid(nets.phi_cau)
        ctx = nets.masked_context(inp.x, inp.a, inp.e, mask_soft)
        mu_p, lv_p = nets.prior(ctx)
        mu_q, lv_q = nets.encoder(ctx, r_tilde)
        lv_p = lv_p.clamp(c.min_logvar, c.max_logvar)
        lv_q = lv_q.clamp(c.min_logvar, c.max_logvar)
        eps = torch.randn(mu_q.shape, generator=gen)
        z = mu_q + torch.exp(0.5 * lv_q) * eps
        dec_lv = nets.decoder_logvar.clamp(c.min_logvar, c.max_logvar)
        nll = gaussian_nll(r_tilde, nets.decoder(z), dec_lv).sum(-1)
        kl = gaussian_kl(mu_q, lv_q, mu_p, lv_p).sum(-1)
        per_step = ((nll + kl) * inp.m).sum() / inp.m.sum()
        return per_step + c.sparsity_lambda * mask_soft.sum()

    # ============================================================ selection / orientation
    def _val_trans(self, val: Inputs | None) -> float:
        if val is None:
            return float("inf")
        with torch.no_grad():
            pred = (self.nets.transformed(val.x, val.a, val.e) * val.m[..., None]).sum(dim=(1, 2))
            return float(((val.q - pred) ** 2).mean())

    def _val_elbo(self, val: Inputs | None) -> float:
        if val is None or self.trans_updates == 0:
            return float("inf")
        with torch.no_grad():  # the same noise for every candidate of this fit
            gen = torch.Generator().manual_seed(self.config.seed + 7919 * self.n_fits)
            return float(self._elbo_loss(val, gen))

    def _calibrate_latent(self, batch: TrajectoryBatch, train_idx: np.ndarray) -> None:
        """Label-free conventions for the latent (see ``orient_latent``, ``align_agents``):
        flip agent n's latent if the decoder's team reward ``sum_m phi_g(r)_m`` decreases in
        it, and standardise each agent's latent over (a sample of) the fit data."""
        c = self.config
        inp = self._inputs(batch, train_idx[: 4 * c.batch_size])
        hard = torch.as_tensor(self.causal_mask(hard=True), dtype=torch.float32)
        with torch.no_grad():
            mu, _ = self._posterior(inp, hard)
        real = inp.m.bool()
        if c.align_agents:
            self.latent_mean = mu[real].mean(dim=0).double().numpy()
            self.latent_std = np.maximum(mu[real].std(dim=0).double().numpy(), 1e-6)
        if c.orient_latent:
            z = mu.clone().requires_grad_(True)
            self.nets.decoder(z).sum().backward()
            slope = (z.grad * inp.m[..., None]).sum(dim=(0, 1)).numpy()
            self.nets.zero_grad(set_to_none=True)
            self.orientation = np.where(slope < 0, -1.0, 1.0)

    def _agent_shift(self) -> np.ndarray:
        """Per-agent offsets (summing to 0) giving every agent's r_tilde the same mean."""
        if not self.config.align_agents:
            return np.zeros(self.config.n_agents)
        return self.rt_mean.mean() - self.rt_mean

    # ================================================================== helpers
    def _posterior(self, inp: Inputs, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ctx = self.nets.masked_context(inp.x, inp.a, inp.e, mask)
        return self.nets.encoder(ctx, self._normalised_rt(inp))

    def _normalised_rt(self, inp: Inputs) -> torch.Tensor:
        """Phi_trans's r_tilde, normalised per agent (``config.rt_normalisation``): the
        iVAE's input and reconstruction target."""
        rt = self.nets.transformed(inp.x, inp.a, inp.e)
        if self.config.rt_normalisation == "rank_gauss":
            return self.rt_rank_gauss(rt) * inp.m[..., None]
        mean = torch.as_tensor(self.rt_mean, dtype=torch.float32)
        std = torch.as_tensor(self.rt_std, dtype=torch.float32)
        return (rt - mean) / std * inp.m[..., None]

    def _eval_mode(self) -> None:
        self.nets.eval()

    def _update_rt_statistics(self, batch: TrajectoryBatch, idx: np.ndarray) -> None:
        if self.trans_updates == 0:
            return
        idx = idx[: 4 * self.config.batch_size]
        with torch.no_grad():
            inp = self._inputs(batch, idx)
            rt = self.nets.transformed(inp.x, inp.a, inp.e)
        real = rt[inp.m.bool()].numpy()  # [M, N]
        self.rt_mean = real.mean(axis=0).astype(np.float64)
        self.rt_std = np.maximum(real.std(axis=0), 1e-6).astype(np.float64)
        if self.config.rt_normalisation == "rank_gauss":
            self.rt_rank_gauss.fit(real)



class CASTLinear(CASTModel):
    """CAST-L (Sec. 3.2): redistributes Phi_trans's transformed rewards (linear assignment)."""

    method = "cast_l"
    trains_inv = False

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        return self.transformed_rewards(batch)


class CATeam(CASTModel):
    """CA-T (Sec. 3.2): the per-step team reward ``sum_n r_tilde_t^n`` to every agent
    (temporal credit assignment only)."""

    method = "ca_t"
    trains_inv = False

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        rt = self.transformed_rewards(batch)
        return np.repeat(rt.sum(axis=-1, keepdims=True), rt.shape[-1], axis=-1)
