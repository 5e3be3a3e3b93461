"""Shared RLlib scaffolding of the team baselines (QMIX, COMA, SQDDPG): one readable path each.

* :class:`TeamSettings` -- a dataclass of hyper-parameters (each algorithm subclasses it);
  lives on the config as ``config.team_settings``, set with ``config.team(**values)``.
* :class:`TeamModule` -- a ``TorchRLModule`` holding *all* of an algorithm's networks (shared
  per-agent network, mixer or centralised critic, target copies), so that RLlib's module
  checkpointing covers them. EnvRunners only call :meth:`TeamModule.act` on one agent's
  observation at a time (decentralised execution).
* :class:`TeamTorchLearner` -- a ``TorchLearner`` whose loss reads whole-episode team arrays
  (:class:`~cast_rllib.algorithms.team.batch.TeamBatch` columns), clips each optimiser's
  gradient norm to ``grad_clip`` and updates the target networks after each gradient step (hard
  copies every ``target_update_updates`` gradient updates or ``target_update_episodes``
  episodes, or Polyak averaging with ``target_tau``).
* :class:`TeamAlgorithm` -- an ``Algorithm`` whose ``training_step`` samples complete episodes,
  turns them into a team batch and updates the learner on replayed (off-policy) or fresh
  (on-policy) episodes; the replay buffer is part of the algorithm checkpoint.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.core.rl_module.torch import TorchRLModule
from ray.rllib.execution.rollout_ops import synchronous_parallel_sample
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.metrics import (ENV_RUNNER_RESULTS, LEARNER_RESULTS, NUM_EPISODES_LIFETIME,
                                     NUM_ENV_STEPS_SAMPLED_LIFETIME)

from cast_rllib.algorithms.team.batch import TEAM_COLUMNS, EpisodeReplay, TeamBatch, \
    team_batch_from_episodes
from cast_rllib.algorithms.set_state import ExactSetStateMixin
from cast_rllib.configuration import check_keys
from cast_rllib.process_rng import add_learner_rng, load_learner_rng
from cast_rllib.process_threads import apply_torch_threads

REPLAY_STATE_KEY = "team_replay"


@dataclass
class TeamSettings:
    """Settings every team baseline has (subclasses add their own and change defaults)."""

    n_agents: int = 0  # set from the env by ``team_config``; 0 = not yet known
    hidden: int = 64  # width of the per-agent network (STAS code: RNN 64)
    # Per-agent network input: the agent's own previous action, one-hot (zeros at t = 0),
    # beside its observation (pymarl's obs_last_action); carried in the module state.
    last_action_input: bool = False
    orthogonal_init: bool = False  # orthogonal weights, zero biases in the per-agent network
    gamma: float = 0.99  # STAS code configs
    # Replay of whole episodes; 0 = on-policy (train on this iteration's episodes only).
    replay_episodes: int = 0
    batch_episodes: int = 128  # episodes per gradient update (STAS code: batch 128)
    learning_starts_episodes: int = 128  # no update before the replay holds this many
    updates_per_iteration: int = 10  # gradient updates per 2000-step iteration (ours)
    target_update_episodes: int = 200  # hard target copy interval in episodes (pymarl)
    # > 0: a target update every this many gradient updates instead (the STAS code counts
    # train steps): a hard copy, or Polyak with ``target_tau`` > 0. The episode count is read
    # once per iteration (at most one copy per iteration); this counts every update.
    target_update_updates: int = 0
    target_tau: float = 0.0  # > 0: Polyak target averaging after every update instead
    grad_clip: float = 10.0  # gradient-norm clip (pymarl)

    def __post_init__(self) -> None:
        for name in ("batch_episodes", "updates_per_iteration", "hidden"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if not 0.0 <= self.target_tau <= 1.0:
            raise ValueError(f"target_tau must be in [0, 1], got {self.target_tau!r}")
        if int(self.target_update_updates) < 0:
            raise ValueError("target_update_updates must be >= 0 (0: count episodes), got "
                             f"{self.target_update_updates!r}")
        if not self.grad_clip > 0:
            raise ValueError(f"grad_clip must be > 0, got {self.grad_clip!r}")


def mlp(sizes: list[int], activation: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers of ``sizes`` with ``activation`` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


def one_hot_actions(actions: torch.Tensor, n_actions: int) -> torch.Tensor:
    return nn.functional.one_hot(actions.long(), n_actions).float()


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` over the real steps (``mask`` broadcast over trailing agent dims)."""
    while mask.dim() < x.dim():
        mask = mask.unsqueeze(-1)
    mask = mask.expand_as(x).float()
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def team_state(obs: torch.Tensor) -> torch.Tensor:
    """Global state ``s_t`` for mixers and critics: the agents' observations concatenated,
    ``[..., N, D] -> [..., N * D]``."""
    return obs.flatten(-2)


class TeamModule(TorchRLModule):
    """All networks of a team algorithm; subclasses build them in :meth:`setup_networks`.

    ``model_config`` is the algorithm's settings dataclass as a dict (``settings_class``).
    """

    settings_class: ClassVar[type[TeamSettings]] = TeamSettings

    def setup(self) -> None:
        self.settings = self.settings_class(**self.model_config)
        self.n_agents = int(self.settings.n_agents)
        if self.n_agents < 1:
            raise ValueError("team module needs model_config['n_agents'] >= 1 (team_config "
                             "infers it from the env)")
        self.obs_dim = int(np.prod(self.observation_space.shape))
        self.n_actions = int(self.action_space.n)
        self.setup_networks()
        # Target copies (never trained by an optimiser; see TeamTorchLearner).
        self.targets = nn.ModuleDict({name: copy.deepcopy(getattr(self, name))
                                      for name in self.target_names()})
        for p in self.targets.parameters():
            p.requires_grad_(False)

    # --- to implement -------------------------------------------------------------------
    def setup_networks(self) -> None:
        raise NotImplementedError

    def target_names(self) -> tuple[str, ...]:
        """Attributes that get a target copy in ``self.targets``."""
        return ()

    def optimizer_groups(self) -> dict[str, tuple[list[nn.Parameter], float]]:
        """Optimiser name -> (parameters, learning rate)."""
        raise NotImplementedError

    def act(self, obs: torch.Tensor, explore: bool, t: int, state: dict | None):
        """``(actions [B], new state dict or None)`` for single-agent observations ``[B, D]``
        (``state``: the module state of :meth:`get_initial_state`, batched; None = initial)."""
        raise NotImplementedError

    # --- RLModule API ---------------------------------------------------------------------
    def _act_batch(self, batch: dict[str, Any], explore: bool, t: int) -> dict[str, Any]:
        obs = batch[Columns.OBS].float()
        with torch.no_grad():
            if not self.is_stateful():
                return {Columns.ACTIONS: self.act(obs, explore, t, None)[0]}
            # Stateful modules get a time rank of 1 and their state (GRU hidden state, last
            # action) from the EnvRunner.
            actions, state = self.act(obs[:, 0], explore, t, batch[Columns.STATE_IN])
            return {Columns.ACTIONS: actions[:, None], Columns.STATE_OUT: state}

    def _forward_inference(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._act_batch(batch, explore=False, t=0)

    def _forward_exploration(self, batch: dict[str, Any], t: int = 0, **kwargs) -> dict:
        return self._act_batch(batch, explore=True, t=t)

    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return {}  # the team losses run the networks themselves (TeamTorchLearner)

    def update_targets(self, tau: float) -> None:
        """Hard copy (``tau == 1``) or Polyak averaging of every target network."""
        with torch.no_grad():
            for name in self.target_names():
                online = getattr(self, name).parameters()
                for p_t, p in zip(self.targets[name].parameters(), online):
                    p_t.mul_(1.0 - tau).add_(p, alpha=tau)


class ActorCriticMixin:
    """``actor`` + ``critic`` networks with their own learning rates; the actor's logits
    give a sampled action when exploring and the argmax otherwise. Mixed into a module."""

    def optimizer_groups(self):
        s = self.settings
        return {"actor": (list(self.actor.parameters()), s.actor_lr),
                "critic": (list(self.critic.parameters()), s.critic_lr)}

    def act(self, obs: torch.Tensor, explore: bool, t: int, state=None):
        logits, state = self.agent_step(self.actor, obs, state)
        if explore:
            actions = torch.distributions.Categorical(logits=logits).sample()
        else:
            actions = logits.argmax(dim=-1)
        return actions, self.with_last_action(state, actions)


class TeamTorchLearner(TorchLearner):
    """Loss from whole-episode team arrays; target updates after each gradient step."""

    def build(self) -> None:
        super().build()
        apply_torch_threads(self.config.learner_config_dict)  # decision "torch-threads"
        self._episodes_at_target_update = 0
        self._updates = 0  # gradient updates so far (``target_update_updates`` counts them)

    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        for name, (params, lr) in self.module[module_id].optimizer_groups().items():
            self.register_optimizer(module_id=module_id, optimizer_name=name,
                                    optimizer=torch.optim.Adam(params), params=params,
                                    lr_or_lr_schedule=lr)

    def team_losses(self, module: TeamModule, batch: dict[str, torch.Tensor]) -> dict:
        """Named scalar losses (summed for the update) and extra named metrics."""
        raise NotImplementedError

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        team = {k[len("team_"):]: batch[k] for k in TEAM_COLUMNS}
        losses, extra = self.team_losses(self.module[module_id], team)
        for name, value in {**losses, **extra}.items():
            self.metrics.log_value((module_id, name), float(value.detach()), window=1)
        return sum(losses.values())

    def after_gradient_based_update(self, *, timesteps: dict[str, Any]) -> None:
        super().after_gradient_based_update(timesteps=timesteps)
        settings = self.config.team_settings
        self._updates += 1
        episodes = int(timesteps.get(NUM_EPISODES_LIFETIME, 0) or 0)
        if settings.target_update_updates > 0:  # every n-th update: soft with tau, else hard
            if self._updates % settings.target_update_updates:
                return
            tau = settings.target_tau if settings.target_tau > 0 else 1.0
        elif settings.target_tau > 0:
            tau = settings.target_tau
        elif episodes - self._episodes_at_target_update >= settings.target_update_episodes:
            tau, self._episodes_at_target_update = 1.0, episodes
        else:
            return
        for module_id in self.module.keys():
            self.module[module_id].update_targets(tau)

    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict[str, Any]:
        state = super().get_state(components, not_components=not_components, **kwargs)
        state["episodes_at_target_update"] = self._episodes_at_target_update
        state["updates"] = self._updates
        add_learner_rng(self, state, components, not_components)
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        self._episodes_at_target_update = int(state.get("episodes_at_target_update", 0))
        self._updates = int(state.get("updates", 0))
        load_learner_rng(self, state)

    def postprocess_gradients_for_module(self, *, module_id, config=None, module_gradients_dict):
        """Scale each optimiser's gradients to a global norm of at most ``grad_clip`` (the
        STAS code and pymarl clip the actor's and the critic's separately). The dict holds
        the gradient tensors themselves, so ``clip_grad_norm_`` (which reads ``.grad``)
        cannot be used on it."""
        clip = self.config.team_settings.grad_clip
        for _, optimizer in self.get_optimizers_for_module(module_id):
            grads = [g for g in self.filter_param_dict_for_optimizer(
                module_gradients_dict, optimizer).values() if g is not None]
            if not grads:
                continue
            norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g)
                                                         for g in grads]))
            scale = clip / (norm + 1e-6)
            if scale < 1.0:
                for g in grads:
                    g.mul_(scale)
        return module_gradients_dict


class TeamAlgorithmConfig(AlgorithmConfig):
    """``AlgorithmConfig`` of a team baseline: RLlib's settings plus ``team_settings``."""

    settings_class: ClassVar[type[TeamSettings]] = TeamSettings
    module_class: ClassVar[type[TeamModule]] = TeamModule
    learner_class: ClassVar[type[TeamTorchLearner]] = TeamTorchLearner
    algorithm_class: ClassVar[type | None] = None  # set by the TeamAlgorithm subclass

    def __init__(self, algo_class=None) -> None:
        super().__init__(algo_class=algo_class or type(self).algorithm_class)
        self.team_settings = self.settings_class()
        self.grad_clip = None  # TeamTorchLearner clips with team_settings.grad_clip

    def team(self, **values: Any) -> "TeamAlgorithmConfig":
        """Override :attr:`team_settings` fields (unknown names raise ``ValueError``)."""
        check_keys(self.settings_class, values, f"{self.settings_class.__name__} field")
        self.team_settings = dataclasses.replace(self.team_settings, **values)
        return self

    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=self.module_class,
                            model_config=dataclasses.asdict(self.team_settings))

    def get_default_learner_class(self):
        return self.learner_class


class TeamAlgorithm(ExactSetStateMixin, Algorithm):
    """Sample complete episodes -> team batch -> learner updates -> sync weights.

    A subclass names its ``config_class``; that config then builds this algorithm.
    """

    config_class: ClassVar[type[TeamAlgorithmConfig]] = TeamAlgorithmConfig

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "config_class" in cls.__dict__:
            cls.config_class.algorithm_class = cls

    @classmethod
    def get_default_config(cls) -> TeamAlgorithmConfig:
        return cls.config_class()

    def setup(self, config) -> None:
        super().setup(config)
        settings = self.config.team_settings
        self.replay = (EpisodeReplay(settings.replay_episodes, seed=self.config.seed or 0)
                       if settings.replay_episodes else None)
        modules = list(self.config.policies)
        if len(modules) != 1:
            raise ValueError(f"team baselines train one shared module, got policies {modules}")
        self.module_id = modules[0]

    def training_batches(self, fresh: TeamBatch) -> Iterator[TeamBatch]:
        """Off-policy: replay minibatches once the buffer is warm; on-policy: ``fresh`` split
        into ``updates_per_iteration`` chunks."""
        s = self.config.team_settings
        if self.replay is None:
            for chunk in np.array_split(np.arange(len(fresh)), min(s.updates_per_iteration,
                                                                    len(fresh))):
                yield fresh.select(chunk)
            return
        self.replay.add(fresh)
        if len(self.replay) < max(s.learning_starts_episodes, 1):
            return
        for _ in range(s.updates_per_iteration):
            yield self.replay.sample(s.batch_episodes)

    def training_step(self) -> None:
        episodes, runner_results = synchronous_parallel_sample(
            worker_set=self.env_runner_group,
            max_env_steps=self.config.train_batch_size_per_learner,
            concat=True, _uses_new_env_runners=True, _return_metrics=True)
        self.metrics.aggregate(runner_results, key=ENV_RUNNER_RESULTS)
        fresh = team_batch_from_episodes(episodes)
        timesteps = {key: self.metrics.peek((ENV_RUNNER_RESULTS, key), default=0)
                     for key in (NUM_ENV_STEPS_SAMPLED_LIFETIME, NUM_EPISODES_LIFETIME)}
        updated = False
        for batch in self.training_batches(fresh):
            ma_batch = MultiAgentBatch({self.module_id: SampleBatch(batch.as_columns())},
                                       env_steps=int(batch.mask.sum()))
            results = self.learner_group.update(batch=ma_batch, timesteps=timesteps)
            self.metrics.aggregate(results, key=LEARNER_RESULTS)
            updated = True
        if updated:
            self.env_runner_group.sync_weights(from_worker_or_learner_group=self.learner_group,
                                               policies=[self.module_id], inference_only=True)

    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict[str, Any]:
        state = super().get_state(components, not_components=not_components, **kwargs)
        if self.replay is not None and self._check_component(REPLAY_STATE_KEY, components,
                                                             not_components):
            state[REPLAY_STATE_KEY] = self.replay.state_dict()
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        if self.replay is not None and REPLAY_STATE_KEY in state:
            self.replay.load_state_dict(state[REPLAY_STATE_KEY])
