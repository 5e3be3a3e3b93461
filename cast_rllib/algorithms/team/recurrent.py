"""The per-agent network of the team baselines: an MLP, or a GRU (``settings.rnn``) unrolled
over whole episodes from a zero state -- the same start state the EnvRunner uses, so acting and
learning see the same hidden states. With ``settings.last_action_input`` the network also sees
the agent's own previous action, one-hot (zeros at an episode's first step), as pymarl's and the
STAS code's QMIX agents do; acting carries it in the module state next to the GRU's."""

from __future__ import annotations

import torch
from torch import nn

from cast_rllib.algorithms.team.base import mlp, one_hot_actions

HIDDEN_KEY = "h"
LAST_ACTION_KEY = "a"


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


def orthogonal_init_(net: nn.Module) -> None:
    """Orthogonal weight matrices, zero biases (the STAS code's QMIX agent,
    ``STAS/models/policy/QMIX/qmix.py:10-15``)."""
    for name, param in net.named_parameters():
        if "bias" in name:
            nn.init.zeros_(param)
        elif "weight" in name:
            nn.init.orthogonal_(param)


def previous_actions(actions: torch.Tensor, steps: int, n_actions: int) -> torch.Tensor:
    """``[B, steps, N, A]``: one-hot ``a_{t-1}`` for ``t < steps`` (zeros at ``t = 0``) from
    ``actions [B, T, N]``; ``steps <= T + 1`` (``T + 1`` includes the step after the last)."""
    one_hot = one_hot_actions(actions, n_actions)
    return torch.cat([torch.zeros_like(one_hot[:, :1]), one_hot], dim=1)[:, :steps]


class RecurrentAgentMixin:
    """Builds and runs the shared per-agent network; mixed into a ``TeamModule``."""

    def agent_input_dim(self) -> int:
        return self.obs_dim + (self.n_actions if self.settings.last_action_input else 0)

    def make_agent_network(self, out_dim: int) -> nn.Module:
        h, d = self.settings.hidden, self.agent_input_dim()
        net = GRUAgent(d, h, out_dim) if self.settings.rnn else mlp([d, h, h, out_dim])
        if self.settings.orthogonal_init:
            orthogonal_init_(net)
        return net

    def get_initial_state(self) -> dict:
        s = getattr(self, "settings", None)
        state = {}
        if s is not None and s.rnn:
            state[HIDDEN_KEY] = torch.zeros(s.hidden)
        if s is not None and s.last_action_input:
            state[LAST_ACTION_KEY] = torch.zeros(self.n_actions)
        return state

    def agent_step(self, net: nn.Module, obs: torch.Tensor, state: dict | None):
        """One step for ``obs [B, D]`` from the batched module ``state`` (None = initial):
        ``(output [B, out], state with the new GRU state)`` -- the caller records the action
        taken with :meth:`with_last_action`."""
        state = dict(state or {})
        x = obs
        if self.settings.last_action_input:
            last = state.get(LAST_ACTION_KEY)
            if last is None:
                last = torch.zeros(obs.shape[0], self.n_actions)
            x = torch.cat([obs, last], dim=-1)
        if isinstance(net, GRUAgent):
            hidden = state.get(HIDDEN_KEY)
            if hidden is None:
                hidden = torch.zeros(obs.shape[0], net.hidden)
            out, state[HIDDEN_KEY] = net(x, hidden)
            return out, state
        return net(x), state

    def with_last_action(self, state: dict, actions: torch.Tensor) -> dict | None:
        """``state`` with ``actions [B]`` as the next step's last action (None if stateless)."""
        if self.settings.last_action_input:
            state[LAST_ACTION_KEY] = one_hot_actions(actions, self.n_actions)
        return state or None

    def unroll(self, net: nn.Module, obs: torch.Tensor,
               actions: torch.Tensor | None = None) -> torch.Tensor:
        """``obs [B, T', N, D] -> [B, T', N, out]``; the GRU starts every episode at zero.

        ``actions [B, T, N]`` (``T' <= T + 1``) give the last-action inputs and are required
        with ``settings.last_action_input``."""
        if self.settings.last_action_input:
            if actions is None:
                raise ValueError("last_action_input: unroll needs the episodes' actions")
            obs = torch.cat([obs, previous_actions(actions, obs.shape[1], self.n_actions)], -1)
        if not isinstance(net, GRUAgent):
            return net(obs)
        b, t, n, d = obs.shape
        h = torch.zeros(b * n, net.hidden)
        outs = []
        for step in range(t):
            out, h = net(obs[:, step].reshape(b * n, d), h)
            outs.append(out.view(b, n, -1))
        return torch.stack(outs, dim=1)
