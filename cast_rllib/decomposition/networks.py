"""Torch modules of the CAST generative model (paper Eq. 3, Table A2)."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

LEAKY_RELU_SLOPE = 0.01  # ours: torch's default slope (Table A2 names LeakyReLU, no slope)
MASK_INIT_LOGIT = 2.0  # ours: phi_cau starts at sigmoid(2) = 0.88, every edge on
DECODER_LOGVAR_INIT = -2.0  # ours: the start of p(r_tilde | r)'s learned log-variance
MIN_LOGVAR, MAX_LOGVAR = -7.0, 5.0  # ours: clamp of every Gaussian log-variance (stability)


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """FC layers of sizes ``hidden`` with LeakyReLU after each, then a linear output layer."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.LeakyReLU(LEAKY_RELU_SLOPE)]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def gaussian_kl(mu_q: torch.Tensor, logvar_q: torch.Tensor, mu_p: torch.Tensor,
                logvar_p: torch.Tensor) -> torch.Tensor:
    """Elementwise KL(N(mu_q, var_q) || N(mu_p, var_p))."""
    return 0.5 * (logvar_p - logvar_q + (logvar_q.exp() + (mu_q - mu_p) ** 2) / logvar_p.exp() - 1)


def gaussian_nll(x: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """Elementwise -log N(x; mu, exp(logvar))."""
    return 0.5 * (logvar + (x - mu) ** 2 / logvar.exp() + math.log(2 * math.pi))


class TransNetwork(nn.Module):
    """``Phi_trans(x, a, e) -> r_tilde`` (Sec. 2.3, Table A2: FC256-FC128-FC1).

    Per agent-step inputs (built by the model): ``x`` = standardised observation features
    (the observation and its ``obs_vectors`` lengths), ``a`` = one-hot action, ``e`` = one-hot agent
    index. The output layer starts at 0, so the first prediction of Q is the baseline
    (decision "zero-init-trans").
    """

    def __init__(self, feat_dim: int, n_actions: int, n_agents: int, *,
                 hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = mlp(feat_dim + n_actions + n_agents, hidden, 1)
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, x: torch.Tensor, a: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        """``[..., N, F]`` inputs -> ``[..., N]``."""
        return self.net(torch.cat([x, a, e], dim=-1)).squeeze(-1)


class InvNetworks(nn.Module):
    """Phi_inv = [phi_cau, phi_f, phi_enc, phi_g] (Eq. 3, Table A2), inputs as in
    :class:`TransNetwork`.

    * ``phi_cau``: free parameters ``[N, D]``; ``C = sigmoid(phi_cau)`` (Eq. A42).
    * prior ``phi_f(C^n * x, a, e) -> (mu, logvar)`` of the latent individual reward r_t^n.
    * encoder ``phi_enc(C^n * x, a, e, r_tilde_t) -> (mu, logvar)`` (r_tilde_t: all N agents).
    * decoder ``phi_g(r_t) -> r_tilde_t`` (N -> N) with a learned per-agent log-variance.
    """

    def __init__(self, feat_dim: int, obs_dim: int, n_actions: int, n_agents: int, *,
                 prior_hidden: tuple[int, ...], encoder_hidden: tuple[int, ...],
                 decoder_hidden: tuple[int, ...],
                 feature_mask: Callable[[torch.Tensor], torch.Tensor] | None = None) -> None:
        super().__init__()
        self.feature_mask = feature_mask  # C [N, D] -> the mask of the features (features.py)
        ctx = feat_dim + n_actions + n_agents
        self.phi_cau = nn.Parameter(torch.full((n_agents, obs_dim), MASK_INIT_LOGIT))
        self.phi_f = mlp(ctx, prior_hidden, 2)
        self.phi_enc = mlp(ctx + n_agents, encoder_hidden, 2)
        self.phi_g = mlp(n_agents, decoder_hidden, n_agents)
        self.decoder_logvar = nn.Parameter(torch.full((n_agents,), DECODER_LOGVAR_INIT))

    def masked_context(self, x: torch.Tensor, a: torch.Tensor, e: torch.Tensor,
                       c: torch.Tensor) -> torch.Tensor:
        """``[C^n * x, a, e]``; the mask ``c [N, D]`` is extended to the observation
        features, if any."""
        if self.feature_mask is not None:
            c = self.feature_mask(c)
        return torch.cat([x * c, a, e], dim=-1)

    def prior(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.phi_f(ctx)
        return out[..., 0], out[..., 1]

    def encoder(self, ctx: torch.Tensor,
                r_tilde: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``r_tilde [..., N]`` (one step, all agents) is broadcast to every agent's row."""
        n = ctx.shape[-2]
        rt = r_tilde.unsqueeze(-2).expand(*r_tilde.shape[:-1], n, r_tilde.shape[-1])
        out = self.phi_enc(torch.cat([ctx, rt], dim=-1))
        return out[..., 0], out[..., 1]

    def decoder(self, r: torch.Tensor) -> torch.Tensor:
        """Mean of ``p(r_tilde_t | r_t)`` (its log-variance: ``decoder_logvar``, per agent)."""
        return self.phi_g(r)
