"""SQDDPG (Wang et al., 2020, "Shapley Q-value") on RLlib's new API stack.

A critic ``Phi_i(s, a_{C_i u {i}})`` estimates agent ``i``'s marginal contribution to a
coalition ``C_i`` (the agents before ``i`` in a random permutation; the actions of agents
outside the coalition are zeroed). The Shapley Q-value is its average over ``M`` sampled
permutations (SQDDPG Eq. 9-10; exact when all ``N!`` permutations are used):

    Q^Phi_i(s, a) = (1 / M) sum_k Phi_i(s, a_{C_i^k u {i}}),

and the team value is ``sum_i Q^Phi_i`` (efficiency), trained by TD(0) on the team reward with
target networks (Polyak). Deterministic actors output logits over the discrete actions; the
actor update maximises each agent's Shapley Q-value through a straight-through Gumbel-softmax
relaxation of the actions (critic weights frozen for that term). Off-policy (episode replay).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn
from torch.func import functional_call

from cast_rllib.algorithms.team.base import (ActorCriticMixin, TeamAlgorithm, TeamAlgorithmConfig,
                                             TeamModule, TeamSettings, TeamTorchLearner,
                                             masked_mean, mlp, one_hot_actions, team_state)
from cast_rllib.algorithms.team.qmix import last_step_done
from cast_rllib.algorithms.team.recurrent import RecurrentAgentMixin
from cast_rllib.decomposition.stas import coalition_masks


@dataclass
class SQDDPGSettings(TeamSettings):
    """SQDDPG hyper-parameters (the SQDDPG paper's MPE settings where given, else ours)."""

    actor_lr: float = 1e-4  # SQDDPG paper
    critic_lr: float = 1e-3  # SQDDPG paper
    critic_hidden: int = 128  # SQDDPG paper: 128-unit layers
    coalition_samples: int = 5  # SQDDPG paper: sample size M
    gumbel_temperature: float = 1.0  # ours
    replay_episodes: int = 5_000  # ours (SQDDPG paper: 1e5 transitions = 4000 episodes)
    batch_episodes: int = 32  # ours: N * M critic passes per step make large batches costly
    learning_starts_episodes: int = 32
    target_tau: float = 0.01  # SQDDPG paper: soft target updates
    rnn: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.coalition_samples < 1:
            raise ValueError(f"coalition_samples must be >= 1, got {self.coalition_samples!r}")


def sample_permutations(n_agents: int, samples: int, generator=None) -> torch.Tensor:
    """``[K, N]`` agent orderings: all ``N!`` when ``samples >= N!``, else ``samples`` random."""
    if samples >= math.factorial(n_agents):
        return torch.tensor(list(itertools.permutations(range(n_agents))))
    return torch.stack([torch.randperm(n_agents, generator=generator) for _ in range(samples)])


def shapley_values(marginal: Callable[[torch.Tensor], torch.Tensor],
                   masks: torch.Tensor) -> torch.Tensor:
    """Shapley values from marginal contributions, averaged over coalitions (SQDDPG Eq. 10).

    ``masks [K, N, N]`` (``masks[k, i, j]``: agent ``j`` is in ``C_i^k u {i}``, from
    :func:`~cast_rllib.decomposition.stas.coalition_masks`); ``marginal(masks) -> [..., K, N]``
    gives ``Phi_i`` for every coalition and agent. Returns ``[..., N]``.
    """
    return marginal(masks).mean(dim=-2)


class SQDDPGModule(ActorCriticMixin, RecurrentAgentMixin, TeamModule):
    settings_class = SQDDPGSettings

    def setup_networks(self) -> None:
        s, n, a = self.settings, self.n_agents, self.n_actions
        self.actor = self.make_agent_network(a)
        self.critic = mlp([n * self.obs_dim + n * a + n, s.critic_hidden, s.critic_hidden, 1])

    def target_names(self) -> tuple[str, ...]:
        return ("actor", "critic")

    def shapley_q(self, critic: Callable, obs: torch.Tensor, joint: torch.Tensor,
                  masks: torch.Tensor) -> torch.Tensor:
        """``obs [B, T, N, D]``, ``joint [B, T, N, A]`` (one-hot or relaxed actions),
        ``masks [K, N, N]`` -> Shapley Q-values ``[B, T, N]``."""
        b, t, n, _ = joint.shape
        k = masks.shape[0]
        state = team_state(obs)[:, :, None, None].expand(b, t, k, n, -1)
        ids = torch.eye(n).expand(b, t, k, n, n)

        def marginal(m: torch.Tensor) -> torch.Tensor:
            coalition = joint[:, :, None, None] * m[None, None, :, :, :, None].float()
            x = torch.cat([state, coalition.flatten(-2), ids], dim=-1)
            return critic(x).squeeze(-1)  # [B, T, K, N]

        return shapley_values(marginal, masks)


class SQDDPGLearner(TeamTorchLearner):
    def team_losses(self, module: SQDDPGModule, batch):
        s = self.config.team_settings
        obs, actions, mask = batch["obs"], batch["actions"].long(), batch["mask"]
        masks = coalition_masks(sample_permutations(module.n_agents, s.coalition_samples))
        joint = one_hot_actions(actions, module.n_actions)
        q_tot = module.shapley_q(module.critic, obs[:, :-1], joint, masks).sum(dim=-1)
        with torch.no_grad():
            next_logits = module.unroll(module.targets["actor"], obs)[:, 1:]
            next_joint = one_hot_actions(next_logits.argmax(dim=-1), module.n_actions)
            next_tot = module.shapley_q(module.targets["critic"], obs[:, 1:], next_joint,
                                        masks).sum(dim=-1)
            done = last_step_done(mask, batch["terminated"])
            target = batch["reward"] + s.gamma * (1.0 - done) * next_tot
        critic_loss = masked_mean((q_tot - target) ** 2, mask)
        # Actor: maximise each agent's Shapley Q-value w.r.t. its own relaxed action, with the
        # critic's weights frozen (functional call on detached parameters).
        logits = module.unroll(module.actor, obs[:, :-1])
        relaxed = nn.functional.gumbel_softmax(logits, tau=s.gumbel_temperature, hard=True)
        frozen = {k: v.detach() for k, v in module.critic.named_parameters()}
        critic = lambda x: functional_call(module.critic, frozen, (x,))  # noqa: E731
        shapley = module.shapley_q(critic, obs[:, :-1], relaxed, masks)
        actor_loss = -masked_mean(shapley, mask)
        return ({"sqddpg_critic_loss": critic_loss, "sqddpg_actor_loss": actor_loss},
                {"q_tot_mean": masked_mean(q_tot.detach(), mask)})


class SQDDPGConfig(TeamAlgorithmConfig):
    settings_class = SQDDPGSettings
    module_class = SQDDPGModule
    learner_class = SQDDPGLearner


class SQDDPG(TeamAlgorithm):
    config_class = SQDDPGConfig
