"""One Phi_inv of CAST: the iVAE of Eq. 3-5 with its own ``r_tilde`` normalisation.

:class:`PhiInv` bundles the networks (:class:`~cast_rllib.decomposition.networks.InvNetworks`),
their optimiser, the per-agent map ``h`` of ``r_tilde`` onto the iVAE's target scale
(:mod:`~cast_rllib.decomposition.rt_normalisation`) and the label-free conventions of the latent
(orientation, per-agent standardisation). Every method takes Phi_trans's raw output
``rt [B, T, N]`` (:class:`~cast_rllib.decomposition.CASTModel` computes it, gradients stopped).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from cast_rllib.decomposition.base import INFERENCE_CHUNK, Inputs, cpu_state
from cast_rllib.decomposition.networks import (MAX_LOGVAR, MIN_LOGVAR, InvNetworks, gaussian_kl,
                                               gaussian_nll)
from cast_rllib.decomposition.rt_normalisation import RankGauss

if TYPE_CHECKING:
    from cast_rllib.decomposition.config import CASTConfig

LATENT_NETWORKS = ("phi_enc", "phi_f")  # the networks that give a mean of the latent r_t^n


class PhiInv:
    """The iVAE ``[phi_cau, phi_f, phi_enc, phi_g]`` on ``h(r_tilde)``, ``h`` = rank-Gauss.

    The networks are drawn from torch's global RNG at construction (the model seeds it)."""

    def __init__(self, config: CASTConfig, feat_dim: int,
                 feature_mask: Callable[[torch.Tensor], torch.Tensor] | None = None) -> None:
        c = config
        self.config = config
        self.nets = InvNetworks(
            feat_dim, c.obs_dim, c.n_actions, c.n_agents, prior_hidden=c.prior_hidden,
            encoder_hidden=c.encoder_hidden, decoder_hidden=c.decoder_hidden,
            feature_mask=feature_mask)
        self.opt = torch.optim.Adam(self._param_groups(), lr=c.lr_inv)
        self.normaliser = RankGauss(c.n_agents)
        self.orientation = np.ones(c.n_agents)
        # per network: (mean, std) of its latent means on the fit data (see calibrate)
        self.latent_stats = {net: (np.zeros(c.n_agents), np.ones(c.n_agents))
                             for net in LATENT_NETWORKS}

    def _param_groups(self) -> list[dict[str, Any]]:
        """Adam's parameter groups: phi_cau at ``mask_lr`` (when set), the rest at ``lr_inv``."""
        if self.config.mask_lr is None:
            return [{"params": list(self.nets.parameters())}]
        rest = [p for name, p in self.nets.named_parameters() if name != "phi_cau"]
        return [{"params": rest}, {"params": [self.nets.phi_cau], "lr": self.config.mask_lr}]

    # ---------------------------------------------------------------- Eq. 5
    def target(self, rt: torch.Tensor, inp: Inputs) -> torch.Tensor:
        """``h(r_tilde)``: the encoder's input and the decoder's reconstruction target."""
        return self.normaliser(rt) * inp.m[..., None]

    def step_nll(self, inp: Inputs, rt: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Per step ``[B, T]``: reconstruction NLL of ``h(r_tilde)`` + KL(encoder || prior),
        summed over agents, with the reparameterised latent ``mu + sigma * eps`` (``eps``
        standard normal ``[B, T, N]``; Eq. 5 without sparsity)."""
        nets = self.nets
        target = self.target(rt, inp)
        ctx = nets.masked_context(inp.x, inp.a, inp.e, torch.sigmoid(nets.phi_cau))
        mu_p, lv_p = nets.prior(ctx)
        mu_q, lv_q = nets.encoder(ctx, target)
        lv_p = lv_p.clamp(MIN_LOGVAR, MAX_LOGVAR)
        lv_q = lv_q.clamp(MIN_LOGVAR, MAX_LOGVAR)
        z = mu_q + torch.exp(0.5 * lv_q) * eps
        dec_lv = nets.decoder_logvar.clamp(MIN_LOGVAR, MAX_LOGVAR)
        nll = gaussian_nll(target, nets.decoder(z), dec_lv).sum(-1)
        return nll + gaussian_kl(mu_q, lv_q, mu_p, lv_p).sum(-1)

    def _sparsity(self) -> torch.Tensor:
        """The lambda * sum C term of Eq. 5."""
        return self.config.sparsity_lambda * torch.sigmoid(self.nets.phi_cau).sum()

    def loss(self, inp: Inputs, rt: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Eq. 5: negative ELBO per real step + lambda * sum C."""
        eps = torch.randn(rt.shape, generator=gen).to(rt.device)  # CPU noise on any device
        per_step = (self.step_nll(inp, rt, eps) * inp.m).sum() / inp.m.sum()
        return per_step + self._sparsity()

    def heldout_loss(self, inp: Inputs, rt: torch.Tensor, gen: torch.Generator,
                     chunk: int) -> float:
        """:meth:`loss` without gradients, ``chunk`` episodes per forward pass: the same value
        (same noise: it is drawn for all episodes at once) at a peak memory that does not grow
        with the held-out split."""
        with torch.no_grad():
            eps = torch.randn(rt.shape, generator=gen).to(rt.device)
            total = sum(float((self.step_nll(part, part_rt, part_eps) * part.m).sum())
                        for part, part_rt, part_eps in zip(inp.chunks(chunk), rt.split(chunk),
                                                           eps.split(chunk)))
            return total / float(inp.m.sum()) + float(self._sparsity())

    # ------------------------------------------------------------ inference
    def causal_mask(self, hard: bool) -> np.ndarray:
        """``C = sigmoid(phi_cau) [N, D]``; ``hard``: entries below the threshold are 0 (A42)."""
        with torch.no_grad():
            c = torch.sigmoid(self.nets.phi_cau).cpu().numpy().astype(np.float64)
        return np.where(c < self.config.mask_threshold, 0.0, c) if hard else c

    def _hard_context(self, inp: Inputs) -> torch.Tensor:
        """``C^n * o_t^n`` (+ action, agent index) under the hard mask (Eq. A42)."""
        hard = torch.as_tensor(self.causal_mask(hard=True), dtype=torch.float32,
                               device=inp.x.device)
        return self.nets.masked_context(inp.x, inp.a, inp.e, hard)

    def posterior(self, inp: Inputs, rt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """phi_enc's ``(mu, logvar)`` of the latent under the hard mask (Eq. A42)."""
        return self.nets.encoder(self._hard_context(inp), self.target(rt, inp))

    def latent_means(self, inp: Inputs, rt: torch.Tensor | None, network: str) -> torch.Tensor:
        """The raw mean of the latent ``r_t^n`` from ``network``: ``"phi_enc"`` (the encoder,
        which also reads ``r_tilde_t``) or ``"phi_f"`` (the prior, which reads only
        ``C^n * o_t^n`` and ``a_t^n``; ``rt`` may be None), both under the hard mask (Eq. 3,
        A42)."""
        if network == "phi_f":
            return self.nets.prior(self._hard_context(inp))[0]
        return self.posterior(inp, rt)[0]

    def individual_rewards(self, inp: Inputs, rt: torch.Tensor | None,
                           network: str = "phi_enc") -> torch.Tensor:
        """:meth:`latent_means` with the latent conventions applied (see :meth:`calibrate`)."""
        mean, std = self.latent_stats[network]
        mean, std, orient = (torch.as_tensor(v, dtype=torch.float32, device=inp.x.device)
                             for v in (mean, std, self.orientation))
        return (self.latent_means(inp, rt, network) - mean) / std * orient

    def calibrate(self, inp: Inputs, rt: torch.Tensor, chunk: int = INFERENCE_CHUNK) -> None:
        """Label-free conventions of the latent, on ``inp`` (a sample of the fit data,
        ``config.stats_episodes``), ``chunk`` episodes per forward pass: standardise each
        agent's encoder and prior means (decision "align-agents"), and flip agent n's latent
        where phi_enc's mean covaries negatively with the agent's own Phi_trans output
        ``r_tilde_n``, its share of Q (Eq. 4; decision "orient-r-tilde")."""
        real = inp.m.bool()
        parts = list(zip(inp.chunks(chunk), rt.split(chunk)))
        with torch.no_grad():
            means = {net: torch.cat([self.latent_means(part, part_rt, net)
                                     for part, part_rt in parts]) for net in LATENT_NETWORKS}
        self.latent_stats = {
            net: (mu[real].mean(dim=0).double().cpu().numpy(),
                  np.maximum(mu[real].std(dim=0).double().cpu().numpy(), 1e-6))
            for net, mu in means.items()}
        mu_r, rt_r = means["phi_enc"][real], rt[real]
        slope = ((mu_r - mu_r.mean(0)) * (rt_r - rt_r.mean(0))).sum(dim=0).double().cpu().numpy()
        self.orientation = np.where(slope < 0, -1.0, 1.0)

    # ------------------------------------------------------------------ state
    def params_state(self) -> dict[str, torch.Tensor]:
        """A copy of the network parameters (for held-out selection within a fit)."""
        return copy.deepcopy(self.nets.state_dict())

    def state_dict(self) -> dict[str, Any]:
        return {"nets": cpu_state(self.nets.state_dict()), "opt": cpu_state(self.opt.state_dict()),
                "normaliser": self.normaliser.state_dict(),
                "orientation": self.orientation.copy(),
                "latent_stats": copy.deepcopy(self.latent_stats)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "latent_stats" not in state:
            raise ValueError("this Phi_inv state has no 'latent_stats' (the per-network latent "
                             "standardisation): it was saved by an older version, whose "
                             "'latent_mean'/'latent_std' states are no longer loaded; refit it")
        groups = len(state["opt"]["param_groups"])
        if groups != len(self.opt.param_groups):
            raise ValueError(f"this Phi_inv state's optimiser has {groups} parameter group(s), "
                             f"this model's {len(self.opt.param_groups)}: a state saved before "
                             "CASTConfig.mask_lr loads with mask_lr=None")
        self.nets.load_state_dict(state["nets"])
        self.opt.load_state_dict(state["opt"])
        self.normaliser.load_state_dict(state["normaliser"])
        self.orientation = np.array(state["orientation"])
        self.latent_stats = copy.deepcopy(state["latent_stats"])
