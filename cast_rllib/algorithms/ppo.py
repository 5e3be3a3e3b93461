"""``cast_ppo_config``: shared-parameter PPO on episodic returns with reward redistribution.

Returns an ordinary RLlib ``PPOConfig`` (new API stack) that users may modify and point at any
registered multi-agent env with episodic returns before ``build_algo()``. All agents map to one
shared module (paper 2.4: "let all the agents share the same policy"); the learner is
:class:`~cast_rllib.connectors.CASTPPOTorchLearner`, whose connector rewrites the rewards
before GAE and the PPO loss (Eq. 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.tune.execution.placement_groups import PlacementGroupFactory

from cast_rllib.algorithms.harness import (SHARED_MODULE, HarnessSettings, apply_harness,
                                          apply_overrides, env_observation_vectors,
                                          resolve_env)
from cast_rllib.algorithms.set_state import ExactSetStateMixin
from cast_rllib.configuration import check_keys
from cast_rllib.connectors import CASTPPOTorchLearner, RedistributionConfig
from cast_rllib.connectors.config import fit_worker_bundle
from cast_rllib.connectors.learner import STATE_KEY
from cast_rllib.connectors.methods import ENV_VECTOR_METHODS, check_method
from cast_rllib.ray_session import ensure_ray


@dataclass
class PPOSettings(HarnessSettings):
    """PPO settings (paper Table A3 / App. I.4 where given; the rest ours), plus the
    harness's sampling and evaluation settings."""

    lr: float = 1e-4  # Table A3: Phi_pi learning rate
    gamma: float = 1.0  # I.4: discount factor 1.00
    lambda_: float = 0.95  # ours (paper silent)
    train_batch_size: int = 2000  # I.4: 2e3 env steps per iteration (80 episodes of 25)
    minibatch_size: int = 500  # ours: throughput on 2 CPUs; decision "ppo-minibatch"
    num_epochs: int = 3  # ours: as above
    entropy_coeff: float = 0.01  # ours
    # The only reward may be a large terminal Q: no value-loss clip; decision "no-value-clip".
    vf_clip_param: float = math.inf
    hidden: tuple[int, ...] = (64, 64)  # Table A2: policy/critic FC64-FC64


class CASTPPO(ExactSetStateMixin, PPO):
    """RLlib's PPO whose resource request also holds the CPU of the background reward-model
    fit (a Tune trial of it reserves that bundle; ``RedistributionConfig.async_fit``), and
    which starts a local Ray the project's way (token auth, decision "local-ray-auth")
    where RLlib would start its own."""

    def __init__(self, *args, **kwargs) -> None:
        ensure_ray()  # a no-op inside a Tune trial or a user's own ray.init
        super().__init__(*args, **kwargs)

    @classmethod
    def default_resource_request(cls, config):
        request = super().default_resource_request(config)
        if not isinstance(config, AlgorithmConfig):
            config = cls.get_default_config().update_from_dict(config)
        options = dict(config.learner_config_dict.get(STATE_KEY) or {})
        bundle = fit_worker_bundle(options.pop("method", "episodic"), options)
        if bundle is None:
            return request
        return PlacementGroupFactory(list(request.bundles) + [bundle],
                                     strategy=request.strategy)


def cast_ppo_config(n_predators: int = 3, variant: str = "nonlinear", method: str = "cast",
                    sign: int = 1, seed: int = 0, *, env: str | None = None,
                    env_config: dict[str, Any] | None = None,
                    ppo: PPOSettings | dict[str, Any] | None = None,
                    redistribution: dict[str, Any] | None = None, **overrides: Any) -> PPOConfig:
    """A ready-to-build ``PPOConfig`` for ``method`` on episodic Predator-Prey (or ``env``).

    Args:
        n_predators, variant: Predator-Prey settings (ignored when ``env`` is given).
        method: ``cast``, ``cast_l``, ``ca_t``, ``stas``, ``gt``, ``gt_trans``, ``gt_team``,
            ``gt_rank``, ``episodic`` (and any method registered with
            ``cast_rllib.connectors.register_method``).
        sign: +1 / -1, multiplies learned rewards (paper 2.4).
        seed: reaches the env (``env_config["seed"]``), torch/RLlib (``debugging(seed)``) and
            the decomposer.
        env, env_config: another registered multi-agent env and its config.
        ppo: :class:`PPOSettings` overrides.
        redistribution: :class:`~cast_rllib.connectors.RedistributionConfig` overrides
            (buffer size, warm-up, fit frequency, decomposer options, ...).
        **overrides: top-level ``AlgorithmConfig`` attributes, set with
            ``config.update_from_dict`` (unknown keys raise ``ValueError``).
    """
    check_method(method)
    settings = _settings(ppo)
    env, env_config = resolve_env(n_predators, variant, seed, env, env_config)
    red = redistribution_config(method, sign, seed, redistribution, env, env_config)
    config = (
        apply_harness(PPOConfig(algo_class=CASTPPO), env, env_config, seed, settings,
                      settings.train_batch_size)
        .rl_module(model_config={"fcnet_hiddens": list(settings.hidden),
                                 "vf_share_layers": False})
        .training(lr=settings.lr, gamma=settings.gamma, lambda_=settings.lambda_,
                  minibatch_size=settings.minibatch_size, num_epochs=settings.num_epochs,
                  entropy_coeff=settings.entropy_coeff, vf_clip_param=settings.vf_clip_param)
        .learners(learner_class=CASTPPOTorchLearner)
    )
    config.learner_config_dict[STATE_KEY] = red.to_dict()
    apply_overrides(config, overrides)
    validate_config(config)
    return config


def redistribution_config(method: str, sign: int, seed: int,
                          redistribution: dict[str, Any] | None, env: str,
                          env_config: dict[str, Any]) -> RedistributionConfig:
    """The learner connector's options: ``redistribution`` over the defaults and, for CAST's
    methods with ``env_obs_vectors``, the vectors the env declares (``observation_vectors()``)
    as the decomposer's ``obs_vectors`` where those are not set (decision "obs-vectors")."""
    red = RedistributionConfig.from_dict({**(redistribution or {}), "method": method,
                                          "sign": sign, "seed": seed})
    if red.env_obs_vectors and method in ENV_VECTOR_METHODS and \
            "obs_vectors" not in red.decomposer:
        vectors = env_observation_vectors(env, env_config)
        if vectors:
            red.decomposer = {**red.decomposer, "obs_vectors": vectors}
    return red


def validate_config(config: PPOConfig) -> None:
    """Refuse settings under which episodes could be fragmented or the decomposer split."""
    if config.batch_mode != "complete_episodes":
        raise ValueError(
            f"batch_mode={config.batch_mode!r} would hand episode fragments to the reward "
            "redistribution; use batch_mode='complete_episodes'")
    if (config.num_learners or 0) > 1:
        raise ValueError(f"num_learners={config.num_learners}: reward redistribution "
                         "supports 0 or 1 learners (one decomposer over all episodes)")


def _settings(ppo: PPOSettings | dict[str, Any] | None) -> PPOSettings:
    if ppo is None or isinstance(ppo, PPOSettings):
        return ppo or PPOSettings()
    check_keys(PPOSettings, ppo, "PPO setting")
    return PPOSettings(**ppo)
