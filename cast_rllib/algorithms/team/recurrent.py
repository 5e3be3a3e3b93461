"""The per-agent network of the team baselines: an MLP, or a GRU (``settings.rnn``) unrolled
over whole episodes from a zero state -- the same start state the EnvRunner uses, so acting and
learning see the same hidden states."""

from __future__ import annotations

import torch
from torch import nn

from cast_rllib.algorithms.team.base import mlp

HIDDEN_KEY = "h"


class GRUAgent(nn.Module):
    """``obs -> FC -> GRUCell -> FC`` (pymarl's RNN agent)."""

    def __init__(self, obs_dim: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.fc_in = nn.Linear(obs_dim, hidden)
        self.cell = nn.GRUCell(hidden, hidden)
        self.fc_out = nn.Linear(hidden, out_dim)

    def forward(self, obs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.cell(torch.relu(self.fc_in(obs)), h)
        return self.fc_out(h), h


class RecurrentAgentMixin:
    """Builds and runs the shared per-agent network; mixed into a ``TeamModule``."""

    def make_agent_network(self, out_dim: int) -> nn.Module:
        h = self.settings.hidden
        if self.settings.rnn:
            return GRUAgent(self.obs_dim, h, out_dim)
        return mlp([self.obs_dim, h, h, out_dim])

    def get_initial_state(self) -> dict:
        if getattr(self, "settings", None) is not None and self.settings.rnn:
            return {HIDDEN_KEY: torch.zeros(self.settings.hidden)}
        return {}

    def agent_step(self, net: nn.Module, obs: torch.Tensor, hidden: torch.Tensor | None):
        """One step for ``obs [B, D]`` (and ``hidden [B, H]`` for the GRU)."""
        if isinstance(net, GRUAgent):
            if hidden is None:
                hidden = torch.zeros(obs.shape[0], net.hidden)
            return net(obs, hidden)
        return net(obs), None

    def unroll(self, net: nn.Module, obs: torch.Tensor) -> torch.Tensor:
        """``obs [B, T, N, D] -> [B, T, N, out]``; the GRU starts every episode at zero."""
        if not isinstance(net, GRUAgent):
            return net(obs)
        b, t, n, d = obs.shape
        h = torch.zeros(b * n, net.hidden)
        outs = []
        for step in range(t):
            out, h = net(obs[:, step].reshape(b * n, d), h)
            outs.append(out.view(b, n, -1))
        return torch.stack(outs, dim=1)
