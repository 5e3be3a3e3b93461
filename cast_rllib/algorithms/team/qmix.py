"""QMIX (Rashid et al., 2018) on RLlib's new API stack.

Per-agent utilities ``Q_i(o_i, a_i)`` from one shared network (the agent id is part of the
observation: ``agent_id_feature``), mixed into ``Q_tot = f(Q_1..Q_N; s)`` by a network whose
weights come from hypernetworks of the global state ``s`` and are made non-negative (absolute
value), so ``dQ_tot / dQ_i >= 0`` (QMIX Eq. 5) and the greedy joint action is the per-agent
argmax. TD(0) on the team reward with target networks and double-Q targets; an episode replay
buffer; epsilon-greedy exploration annealed linearly. The defaults follow the STAS code base's
QMIX (``STAS/configs/QMIX_MPE.py``, ``STAS/models/policy/QMIX/``): a GRU agent that also sees its
last action, one-layer hypernetworks, one train step per sampled episode and a hard target
copy every 200 train steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from cast_rllib.algorithms.team.base import (TeamAlgorithm, TeamAlgorithmConfig, TeamModule,
                                             TeamSettings, TeamTorchLearner, masked_mean, mlp,
                                             team_state)
from cast_rllib.algorithms.team.recurrent import RecurrentAgentMixin


@dataclass
class QMIXSettings(TeamSettings):
    """QMIX hyper-parameters (STAS code's QMIX config where it has them, else pymarl's)."""

    lr: float = 5e-4  # STAS/configs/QMIX_MPE.py:16
    replay_episodes: int = 15_000  # STAS/configs/QMIX_MPE.py:15 (buffer, episodes)
    # STAS/configs/QMIX_MPE.py:18-20 (epsilon 1 -> 0.05 over 30k env steps; :55)
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_anneal_steps: int = 30_000  # env steps
    mixing_embed: int = 32  # STAS/configs/QMIX_MPE.py:21
    # Hypernetworks of W1, w2: 1 = one linear layer (STAS/configs/QMIX_MPE.py:23,
    # STAS/models/policy/QMIX/mix_net.py:31-34); 2 = Linear-ReLU-Linear of hypernet_hidden units.
    hypernet_layers: int = 1
    hypernet_hidden: int = 64  # STAS/configs/QMIX_MPE.py:22 (used by 2 layers only)
    double_q: bool = True  # STAS/configs/QMIX_MPE.py:33
    rnn: bool = True  # GRU agent, hidden 64 (STAS/configs/QMIX_MPE.py:26,24)
    last_action_input: bool = True  # STAS/configs/QMIX_MPE.py:31 (agent id: :32, ours
    # via the env's agent_id_feature)
    orthogonal_init: bool = True  # STAS/configs/QMIX_MPE.py:27 (agent network only)
    # STAS code: one train step per sampled episode once 128 are buffered
    # (STAS/runners/MPE_runner.py:57-65); 2000-step iterations of 25-step episodes = 80.
    updates_per_iteration: int = 80
    # STAS code: hard copy every 200 train steps (STAS/configs/QMIX_MPE.py:35-36,
    # STAS/models/policy/QMIX/qmix.py:212-216); at 80 updates per 80 episodes the same as the
    # base's 200 episodes, but counted per update (the episode count moves per iteration).
    target_update_updates: int = 200
    grad_clip: float = 10.0  # STAS/models/policy/QMIX/qmix.py:208-209 (norm 10)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.hypernet_layers not in (1, 2):
            raise ValueError(f"hypernet_layers must be 1 or 2, got {self.hypernet_layers!r}")

    def epsilon(self, t: int) -> float:
        frac = min(max(t, 0) / max(self.epsilon_anneal_steps, 1), 1.0)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)


class QMixer(nn.Module):
    """Monotonic mixing network: ``Q_tot = elu(Q W1(s) + b1(s)) . w2(s) + V(s)``, ``W >= 0``.

    ``hyper_layers``: the hypernetworks of ``W1`` and ``w2`` are one linear map of ``s``
    (1, the STAS code's default) or Linear-ReLU-Linear with ``hyper_hidden`` units (2).
    """

    def __init__(self, n_agents: int, state_dim: int, embed: int, hyper_hidden: int,
                 hyper_layers: int = 1) -> None:
        super().__init__()
        if hyper_layers not in (1, 2):
            raise ValueError(f"hyper_layers must be 1 or 2, got {hyper_layers!r}")
        self.n_agents, self.embed = n_agents, embed
        middle = [hyper_hidden] if hyper_layers == 2 else []
        self.hyper_w1 = mlp([state_dim, *middle, n_agents * embed])
        self.hyper_b1 = nn.Linear(state_dim, embed)
        self.hyper_w2 = mlp([state_dim, *middle, embed])
        self.value = mlp([state_dim, embed, 1])

    def forward(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """``q [..., N]``, ``state [..., S]`` -> ``Q_tot [...]``."""
        lead = q.shape[:-1]
        q = q.reshape(-1, 1, self.n_agents)
        s = state.reshape(-1, state.shape[-1])
        w1 = torch.abs(self.hyper_w1(s)).view(-1, self.n_agents, self.embed)
        b1 = self.hyper_b1(s).view(-1, 1, self.embed)
        hidden = nn.functional.elu(torch.bmm(q, w1) + b1)
        w2 = torch.abs(self.hyper_w2(s)).view(-1, self.embed, 1)
        out = torch.bmm(hidden, w2).view(-1) + self.value(s).view(-1)
        return out.view(lead)


class QMIXModule(RecurrentAgentMixin, TeamModule):
    """Shared agent Q network, mixer, and their target copies."""

    settings_class = QMIXSettings

    def setup_networks(self) -> None:
        s = self.settings
        self.agent = self.make_agent_network(self.n_actions)
        self.mixer = QMixer(self.n_agents, self.n_agents * self.obs_dim, s.mixing_embed,
                            s.hypernet_hidden, s.hypernet_layers)

    def target_names(self) -> tuple[str, ...]:
        return ("agent", "mixer")

    def optimizer_groups(self):
        params = list(self.agent.parameters()) + list(self.mixer.parameters())
        return {"qmix": (params, self.settings.lr)}

    def act(self, obs: torch.Tensor, explore: bool, t: int, state=None):
        q, state = self.agent_step(self.agent, obs, state)
        actions = q.argmax(dim=-1)
        if explore:
            eps = self.settings.epsilon(t)
            random = torch.randint(0, self.n_actions, actions.shape)
            actions = torch.where(torch.rand(actions.shape) < eps, random, actions)
        return actions, self.with_last_action(state, actions)


def last_step_done(mask: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
    """``[B, T]`` 1.0 at the last real step of each terminated episode (no bootstrap there)."""
    lengths = mask.sum(dim=1).long()
    done = torch.zeros(mask.shape, dtype=torch.float32)
    rows = torch.arange(mask.shape[0])
    done[rows, lengths - 1] = terminated.float()
    return done


class QMIXLearner(TeamTorchLearner):
    """``L = E[(Q_tot(s_t, a_t) - y_t)^2]``, ``y_t = r_t + gamma (1 - d_t) Q_tot^-(s_{t+1},
    argmax_a Q_i(o_{t+1}, a))`` (double Q: online argmax, target values)."""

    def team_losses(self, module: QMIXModule, batch):
        s = self.config.team_settings
        obs, actions, mask = batch["obs"], batch["actions"].long(), batch["mask"].float()
        q_all = module.unroll(module.agent, obs, actions)  # [B, T+1, N, A]
        chosen = q_all[:, :-1].gather(-1, actions[..., None]).squeeze(-1)
        state = team_state(obs)
        q_tot = module.mixer(chosen, state[:, :-1])
        with torch.no_grad():
            q_next_target = module.unroll(module.targets["agent"], obs, actions)[:, 1:]
            greedy = (q_all[:, 1:] if s.double_q else q_next_target).argmax(dim=-1, keepdim=True)
            next_tot = module.targets["mixer"](q_next_target.gather(-1, greedy).squeeze(-1),
                                               state[:, 1:])
            done = last_step_done(batch["mask"], batch["terminated"])
            target = batch["reward"] + s.gamma * (1.0 - done) * next_tot
        td = (q_tot - target) * mask
        loss = (td ** 2).sum() / mask.sum()
        return {"qmix_td_loss": loss}, {"q_tot_mean": masked_mean(q_tot.detach(), mask)}


class QMIXConfig(TeamAlgorithmConfig):
    settings_class = QMIXSettings
    module_class = QMIXModule
    learner_class = QMIXLearner


class QMIX(TeamAlgorithm):
    config_class = QMIXConfig
