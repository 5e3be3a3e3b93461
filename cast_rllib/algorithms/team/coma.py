"""COMA (Foerster et al., 2018) on RLlib's new API stack.

A shared stochastic actor ``pi(a_i | o_i)`` and a centralised critic that, for agent ``i``,
takes the global state, the other agents' actions and ``i``'s index and outputs
``Q(s, (a_{-i}, a'))`` for every own action ``a'`` at once (COMA Sec. 4.2). The policy gradient
uses the counterfactual advantage (COMA Eq. 4)

    A_i(s, a) = Q(s, a) - sum_{a'} pi(a' | o_i) Q(s, (a_{-i}, a')),

which marginalises only agent ``i``'s own action. The critic regresses on TD(lambda) targets
computed with a target critic (TD(0) by default, as the STAS code base's COMA). On-policy:
each iteration's fresh episodes, split into ``updates_per_iteration`` chunks (5 of 16 episodes,
near the STAS code's one train call per 15 episodes). No entropy term (as the STAS code).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from cast_rllib.algorithms.team.base import (ActorCriticMixin, TeamAlgorithm, TeamAlgorithmConfig,
                                             TeamModule, TeamSettings, TeamTorchLearner,
                                             masked_mean, mlp, one_hot_actions, team_state)
from cast_rllib.algorithms.team.recurrent import RecurrentAgentMixin


@dataclass
class COMASettings(TeamSettings):
    """COMA hyper-parameters (the STAS code's COMA, ``STAS/configs/COMA_MPE.py`` and
    ``STAS/models/policy/COMA.py``; pymarl's COMA where it has none)."""

    actor_lr: float = 1e-4  # STAS/configs/COMA_MPE.py:14
    critic_lr: float = 1e-3  # STAS/configs/COMA_MPE.py:15
    critic_hidden: int = 64  # STAS/models/policy/COMA.py:60-62 (64-64 critic)
    # STAS code: TD(0) against the target critic (STAS/models/policy/COMA.py:152-158); pymarl 0.8.
    td_lambda: float = 0.0
    replay_episodes: int = 0  # on-policy
    # STAS code: one train call every 15 episodes on those episodes (STAS/configs/COMA_MPE.py:41,
    # STAS/runners/MPE_runner.py:356-357); 80 fresh episodes per iteration -> 5 updates of 16.
    updates_per_iteration: int = 5
    # STAS code: target critic copied every 200 train calls (STAS/configs/COMA_MPE.py:25,
    # STAS/models/policy/COMA.py:169-173).
    target_update_updates: int = 200
    grad_clip: float = 5.0  # STAS/models/policy/COMA.py:141,164 (actor, critic each)
    rnn: bool = False  # GRU actor (as QMIX's agent network); STAS code: 64-64 MLP actors

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.replay_episodes:
            raise ValueError("COMA is on-policy: replay_episodes must be 0")
        if not 0.0 <= self.td_lambda <= 1.0:
            raise ValueError(f"td_lambda must be in [0, 1], got {self.td_lambda!r}")


def counterfactual_advantage(q: torch.Tensor, pi: torch.Tensor,
                             actions: torch.Tensor) -> torch.Tensor:
    """COMA Eq. 4: ``Q(s, a)[a_i] - sum_a' pi(a'|o_i) Q(s, (a_{-i}, a'))``.

    ``q [..., A]`` holds the critic's values for every own action with the others' actions
    fixed, ``pi [..., A]`` the agent's policy, ``actions [...]`` the action taken.
    """
    taken = q.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    return taken - (pi * q).sum(dim=-1)


def td_lambda_targets(reward: torch.Tensor, next_values: torch.Tensor, mask: torch.Tensor,
                      gamma: float, lam: float) -> torch.Tensor:
    """``G_t = r_t + gamma ((1 - lambda) V_{t+1} + lambda G_{t+1})``, ``G = r`` at each
    episode's last real step (episodes end by termination: no bootstrap).

    ``reward [B, T]``, ``next_values [B, T, ...]`` (value of step ``t + 1``), ``mask [B, T]``.
    """
    extra = next_values.dim() - reward.dim()
    r = reward.reshape(reward.shape + (1,) * extra)
    m = mask.float().reshape(mask.shape + (1,) * extra)
    # continuing[t] = 1 if step t + 1 is a real step.
    continuing = torch.cat([m[:, 1:], torch.zeros_like(m[:, :1])], dim=1)
    out = torch.zeros_like(next_values)
    g = torch.zeros_like(next_values[:, 0])
    for t in range(reward.shape[1] - 1, -1, -1):
        boot = (1 - lam) * next_values[:, t] + lam * g
        g = r[:, t] + gamma * continuing[:, t] * boot
        out[:, t] = g * m[:, t]
    return out


class COMAModule(ActorCriticMixin, RecurrentAgentMixin, TeamModule):
    settings_class = COMASettings

    def setup_networks(self) -> None:
        s, n, a = self.settings, self.n_agents, self.n_actions
        self.actor = self.make_agent_network(a)
        critic_in = n * self.obs_dim + n * a + n
        self.critic = mlp([critic_in, s.critic_hidden, s.critic_hidden, a])

    def target_names(self) -> tuple[str, ...]:
        return ("critic",)

    def critic_inputs(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``[B, T, N, S + N*A + N]``: state, the *others'* one-hot actions (own zeroed), id."""
        b, t, n = actions.shape
        state = team_state(obs)[:, :, None].expand(b, t, n, -1)
        joint = one_hot_actions(actions, self.n_actions)[:, :, None].expand(b, t, n, n, -1)
        others = joint * (1.0 - torch.eye(n))[None, None, :, :, None]
        ids = torch.eye(n).expand(b, t, n, n)
        return torch.cat([state, others.flatten(-2), ids], dim=-1)


class COMALearner(TeamTorchLearner):
    def team_losses(self, module: COMAModule, batch):
        s = self.config.team_settings
        obs, actions, mask = batch["obs"], batch["actions"].long(), batch["mask"]
        inputs = module.critic_inputs(obs[:, :-1], actions)
        q = module.critic(inputs)  # [B, T, N, A]
        q_taken = q.gather(-1, actions[..., None]).squeeze(-1)
        with torch.no_grad():
            q_target = module.targets["critic"](inputs).gather(-1, actions[..., None]).squeeze(-1)
            next_q = torch.cat([q_target[:, 1:], torch.zeros_like(q_target[:, :1])], dim=1)
            targets = td_lambda_targets(batch["reward"], next_q, mask, s.gamma, s.td_lambda)
        critic_loss = masked_mean((q_taken - targets) ** 2, mask)
        logits = module.unroll(module.actor, obs[:, :-1], actions)
        log_pi = torch.log_softmax(logits, dim=-1)
        advantage = counterfactual_advantage(q.detach(), log_pi.exp().detach(), actions)
        log_pi_taken = log_pi.gather(-1, actions[..., None]).squeeze(-1)
        actor_loss = -masked_mean(advantage * log_pi_taken, mask)
        return ({"coma_critic_loss": critic_loss, "coma_actor_loss": actor_loss},
                {"coma_advantage_mean": masked_mean(advantage, mask)})


class COMAConfig(TeamAlgorithmConfig):
    settings_class = COMASettings
    module_class = COMAModule
    learner_class = COMALearner


class COMA(TeamAlgorithm):
    config_class = COMAConfig
