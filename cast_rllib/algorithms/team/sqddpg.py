"""SQDDPG (Wang et al., 2020, "Shapley Q-value") on RLlib's new API stack.

A critic ``Phi_i(s, a_{C_i u {i}})`` estimates agent ``i``'s marginal contribution to a
coalition ``C_i`` (the agents before ``i`` in a random permutation; the actions of agents
outside the coalition are zeroed). The Shapley Q-value is its average over ``M`` sampled
permutations (SQDDPG Eq. 9-10; exact when all ``N!`` permutations are used):

    Q^Phi_i(s, a) = (1 / M) sum_k Phi_i(s, a_{C_i^k u {i}}),

and the team value is ``sum_i Q^Phi_i`` (efficiency), trained by TD(0) on the team reward with
target networks (Polyak). Deterministic actors output logits over the discrete actions; the
actor update maximises each agent's Shapley Q-value through a relaxation of its action (critic
weights frozen for that term) plus an entropy bonus. Off-policy (episode replay).

Defaults follow the STAS code base (github zowiezhang/STAS at 6312725, ``STAS/...`` below; the
paper's "implementation of baselines is from STAS"): ``M = 2`` permutations drawn afresh for
every transition and every pass; the actor scores ``softmax(logits)`` (the target actor's too);
per 2000-step iteration 200 critic updates, one actor update per 10 of them and a soft target
update (tau 0.1) per 20 of them (the STAS code: every 100 env steps 10 critic updates and 1
actor update, every 200 env steps the targets); gradients clamped elementwise to [-1, 1].
Where it differs and why: docs/baselines.md.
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

RELAXATIONS = ("softmax", "gumbel")  # SQDDPGSettings.relaxation
GRAD_CLIP_BY = ("value", "norm")  # SQDDPGSettings.grad_clip_by


@dataclass
class SQDDPGSettings(TeamSettings):
    """SQDDPG hyper-parameters: the STAS code's (``STAS/configs/SQDDPG_MPE.py`` and the files
    named), else ours (marked). ``updates_per_iteration`` counts critic updates; the actor and
    the targets follow on a schedule counted in critic updates (``target_update_episodes`` is
    not used)."""

    actor_lr: float = 1e-4  # STAS/configs/SQDDPG_MPE.py:18 (policy_lrate), Adam
    critic_lr: float = 1e-4  # STAS/configs/SQDDPG_MPE.py:19 (value_lrate)
    hidden: int = 128  # actors: hid_size (STAS/configs/SQDDPG_MPE.py:12, sqddpg.py:47-49)
    critic_hidden: int = 128  # hid_size (STAS/configs/SQDDPG_MPE.py:12, sqddpg.py:70-72)
    init_std: float = 0.1  # Linear weights ~ N(0, 0.1) (:15, model.py:106-111); 0: PyTorch's
    # Permutations per transition (sample_size :13, drawn per sample: sqddpg.py:101-107).
    coalition_samples: int = 2
    entropy_coeff: float = 1e-3  # entr (:21), summed over the batch (util.py:42-44)
    # What the critic scores for the actor (and for the target actor's next action):
    # "softmax": softmax(logits) (STAS/models/policy/sqddpg/util.py:72-75, sqddpg.py:147-157);
    # "gumbel": a straight-through hard Gumbel-softmax (target: the greedy action; ours before).
    relaxation: str = "softmax"
    # util.py:10: the STAS code's behaviour samples (their argmax is our categorical sample);
    # here the temperature of relaxation "gumbel".
    gumbel_temperature: float = 0.1
    replay_episodes: int = 600  # 1.5e4 transitions (:25) / 25-step episodes
    batch_episodes: int = 10  # 256 transitions (:39) ~ 10 episodes of 25 steps
    learning_starts_episodes: int = 11  # a batch buffered (model.py:34-36): 256 transitions
    # Critic updates per 2000-step iteration: 10 every 100 env steps (:31-32, model.py:36-39).
    updates_per_iteration: int = 200
    actor_update_every: int = 10  # 1 actor update per 10 critic updates (model.py:38-40)
    target_tau: float = 0.1  # target_lr (:30, model.py:22-28)
    # Soft target update every 200 env steps (:33, model.py:51-54) = every 20 critic updates.
    target_update_updates: int = 20
    grad_clip: float = 1.0  # STAS/runners/MPE_runner.py:473-475 (grad_clip True, :27)
    grad_clip_by: str = "value"  # "value": elementwise clamp (as there); "norm": the base rule
    rnn: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("coalition_samples", "actor_update_every", "target_update_updates"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.relaxation not in RELAXATIONS:
            raise ValueError(f"relaxation must be one of {RELAXATIONS}, got {self.relaxation!r}")
        if self.grad_clip_by not in GRAD_CLIP_BY:
            raise ValueError(f"grad_clip_by must be one of {GRAD_CLIP_BY}, "
                             f"got {self.grad_clip_by!r}")
        if not 0.0 < self.target_tau <= 1.0:
            raise ValueError(f"target_tau must be in (0, 1], got {self.target_tau!r}")
        for name in ("gumbel_temperature", "grad_clip"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("entropy_coeff", "init_std"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")


def sample_permutations(n_agents: int, samples: int, generator=None) -> torch.Tensor:
    """``[K, N]`` agent orderings: all ``N!`` when ``samples >= N!``, else ``samples`` random."""
    if samples >= math.factorial(n_agents):
        return torch.tensor(list(itertools.permutations(range(n_agents))))
    return torch.stack([torch.randperm(n_agents, generator=generator) for _ in range(samples)])


def sample_coalition_masks(shape: tuple[int, ...], n_agents: int, samples: int,
                           generator: torch.Generator | None = None) -> torch.Tensor:
    """Coalition masks ``[*shape, K, N, N]`` of ``K = samples`` uniform random orderings drawn
    for every one of the ``shape`` transitions (as the STAS code draws ``sample_size`` per
    sample, ``STAS/models/policy/sqddpg/sqddpg.py:101-107``); all ``N!`` orderings, shared
    (``[N!, N, N]``), when ``samples >= N!``."""
    if samples >= math.factorial(n_agents):
        return coalition_masks(sample_permutations(n_agents, samples))
    perms = torch.rand(*shape, samples, n_agents, generator=generator).argsort(dim=-1)
    return coalition_masks(perms)


def shapley_values(marginal: Callable[[torch.Tensor], torch.Tensor],
                   masks: torch.Tensor) -> torch.Tensor:
    """Shapley values from marginal contributions, averaged over coalitions (SQDDPG Eq. 10).

    ``masks [..., K, N, N]`` (``masks[k, i, j]``: agent ``j`` is in ``C_i^k u {i}``, from
    :func:`~cast_rllib.decomposition.stas.coalition_masks`); ``marginal(masks) -> [..., K, N]``
    gives ``Phi_i`` for every coalition and agent. Returns ``[..., N]``.
    """
    return marginal(masks).mean(dim=-2)


def init_weights(net: nn.Module, std: float) -> None:
    """Every ``nn.Linear`` weight of ``net`` drawn from ``N(0, std)``, biases left as they are
    (``STAS/models/policy/sqddpg/model.py:106-111``); ``std == 0`` keeps PyTorch's init."""
    if std > 0:
        for layer in net.modules():
            if isinstance(layer, nn.Linear):
                nn.init.normal_(layer.weight, 0.0, std)


class SQDDPGModule(ActorCriticMixin, RecurrentAgentMixin, TeamModule):
    settings_class = SQDDPGSettings

    def setup_networks(self) -> None:
        s, n, a = self.settings, self.n_agents, self.n_actions
        self.actor = self.make_agent_network(a)
        self.critic = mlp([n * self.obs_dim + n * a + n, s.critic_hidden, s.critic_hidden, 1])
        for net in (self.actor, self.critic):
            init_weights(net, s.init_std)

    def target_names(self) -> tuple[str, ...]:
        return ("actor", "critic")

    def shapley_q(self, critic: Callable, obs: torch.Tensor, joint: torch.Tensor,
                  masks: torch.Tensor) -> torch.Tensor:
        """``obs [B, T, N, D]``, ``joint [B, T, N, A]`` (one-hot or relaxed actions),
        ``masks [K, N, N]`` (shared) or ``[B, T, K, N, N]`` (per transition) -> Shapley
        Q-values ``[B, T, N]``."""
        b, t, n, _ = joint.shape
        k = masks.shape[-3]
        state = team_state(obs)[:, :, None, None].expand(b, t, k, n, -1)
        ids = torch.eye(n).expand(b, t, k, n, n)

        def marginal(m: torch.Tensor) -> torch.Tensor:
            coalition = joint[:, :, None, None] * m[..., None].float()  # [B, T, K, N, N, A]
            x = torch.cat([state, coalition.flatten(-2), ids], dim=-1)
            return critic(x).squeeze(-1)  # [B, T, K, N]

        return shapley_values(marginal, masks)


def relaxed_actions(logits: torch.Tensor, s: SQDDPGSettings) -> torch.Tensor:
    """The actor's differentiable actions for the critic (``relaxation``)."""
    if s.relaxation == "softmax":
        return torch.softmax(logits, dim=-1)
    return nn.functional.gumbel_softmax(logits, tau=s.gumbel_temperature, hard=True)


def target_actions(logits: torch.Tensor, s: SQDDPGSettings) -> torch.Tensor:
    """The target actor's next actions for the TD target: ``softmax(logits)`` (relaxation
    "softmax", as ``STAS/models/policy/sqddpg/sqddpg.py:154-157``), else the greedy one-hot."""
    if s.relaxation == "softmax":
        return torch.softmax(logits, dim=-1)
    return one_hot_actions(logits.argmax(dim=-1), logits.shape[-1])


class SQDDPGLearner(TeamTorchLearner):
    """Critic TD(0) on every update; the actor loss joins every ``actor_update_every``-th
    update; the targets move by ``target_tau`` after every ``target_update_updates``-th (the
    base learner's update counter and target rule)."""

    def actor_update_due(self) -> bool:
        """Whether the update now being computed also trains the actor."""
        every = self.config.team_settings.actor_update_every
        return (self._updates + 1) % every == 0

    def team_losses(self, module: SQDDPGModule, batch):
        s = self.config.team_settings
        obs, actions, mask = batch["obs"], batch["actions"].long(), batch["mask"]
        shape, n = tuple(actions.shape[:2]), module.n_agents
        joint = one_hot_actions(actions, module.n_actions)
        masks = sample_coalition_masks(shape, n, s.coalition_samples)
        q_tot = module.shapley_q(module.critic, obs[:, :-1], joint, masks).sum(dim=-1)
        with torch.no_grad():
            next_logits = module.unroll(module.targets["actor"], obs)[:, 1:]
            next_masks = sample_coalition_masks(shape, n, s.coalition_samples)
            next_tot = module.shapley_q(module.targets["critic"], obs[:, 1:],
                                        target_actions(next_logits, s), next_masks).sum(dim=-1)
            done = last_step_done(mask, batch["terminated"])
            target = batch["reward"] + s.gamma * (1.0 - done) * next_tot
        losses = {"sqddpg_critic_loss": masked_mean((q_tot - target) ** 2, mask)}
        extra = {"q_tot_mean": masked_mean(q_tot.detach(), mask)}
        if self.actor_update_due():
            losses["sqddpg_actor_loss"], extra["sqddpg_entropy"] = self.actor_loss(module, obs,
                                                                                   mask)
        return losses, extra

    def actor_loss(self, module: SQDDPGModule, obs: torch.Tensor,
                   mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``-mean(Q^Phi_i) - entropy_coeff * sum_{b,t} mean_i H(pi_i)`` and the mean entropy.

        The Shapley Q-value of each agent's relaxed action under the critic with frozen
        weights (a functional call on detached parameters), on fresh coalitions. The STAS code
        gives each agent ``-mean_b Q_i - entr * sum_b H_i`` (``STAS/runners/MPE_runner.py:461-
        467``, ``util.py:42-44``: the entropy summed over its batch); the shared actor here
        takes the mean of those over the agents.
        """
        s = self.config.team_settings
        logits = module.unroll(module.actor, obs[:, :-1])
        frozen = {k: v.detach() for k, v in module.critic.named_parameters()}
        critic = lambda x: functional_call(module.critic, frozen, (x,))  # noqa: E731
        masks = sample_coalition_masks(tuple(logits.shape[:2]), module.n_agents,
                                       s.coalition_samples)
        shapley = module.shapley_q(critic, obs[:, :-1], relaxed_actions(logits, s), masks)
        entropy = torch.distributions.Categorical(logits=logits).entropy()  # [B, T, N]
        bonus = (entropy.mean(dim=-1) * mask.float()).sum()
        loss = -masked_mean(shapley, mask) - s.entropy_coeff * bonus
        return loss, masked_mean(entropy.detach(), mask)

    def postprocess_gradients_for_module(self, *, module_id, config=None, module_gradients_dict):
        """Clip (``grad_clip_by``): elementwise to ``[-grad_clip, grad_clip]`` (the STAS code,
        ``STAS/runners/MPE_runner.py:473-475``) or by norm (the base class's rule). Parameters
        without a gradient (the actor on a critic-only update) are left out, so that their
        optimiser does not step."""
        s = self.config.team_settings
        grads = {ref: g for ref, g in module_gradients_dict.items() if g is not None}
        if s.grad_clip_by == "norm":
            return super().postprocess_gradients_for_module(
                module_id=module_id, config=config, module_gradients_dict=grads)
        for g in grads.values():
            g.clamp_(-s.grad_clip, s.grad_clip)
        return grads


class SQDDPGConfig(TeamAlgorithmConfig):
    settings_class = SQDDPGSettings
    module_class = SQDDPGModule
    learner_class = SQDDPGLearner


class SQDDPG(TeamAlgorithm):
    config_class = SQDDPGConfig
