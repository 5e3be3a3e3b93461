"""What every algorithm of the harness shares: env, sampling, one shared module, evaluation,
metrics and seeding (so PPO+CAST and the baselines are compared like for like)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.tune.registry import ENV_CREATOR, _global_registry

from cast_rllib.algorithms.batched_env_runner import BatchedMultiAgentEnvRunner
from cast_rllib.algorithms.env_runner import RESEED_KEY, CountingMultiAgentEnvRunner
from cast_rllib.algorithms.metrics import CASTMetricsCallback
from cast_rllib.configuration import check_field_types
from cast_rllib.envs import ENV_NAME, register
from cast_rllib.process_threads import TORCH_THREADS_KEY

SHARED_MODULE = "shared"


@dataclass
class HarnessSettings:
    """Sampling and evaluation settings (paper App. I.4 / Table A3 where given)."""

    num_env_runners: int = 0  # 0: sample in the trainer process; decision "env-runners-0"
    # 80 x 25-step episodes = one 2000-step iteration per sample(); decision "envs-per-runner".
    num_envs_per_env_runner: int = 80
    evaluation_interval: int = 1  # I.4: "validation is performed per training epoch"
    evaluation_episodes: int = 30  # Table A3: evaluation episodes
    evaluation_explore: bool = False  # greedy evaluation policy
    # Step all envs and agents of a runner as arrays (BatchedMultiAgentEnvRunner; same
    # episodes as RLlib's runner, which runs instead where the env or setup is not batchable).
    # False: RLlib's MultiAgentEnvRunner path throughout (decision "batched-sampling").
    batched_sampling: bool = True
    # torch intra-op threads of each process that samples or learns (set by its EnvRunner and
    # its Learner): one thread is faster for these small networks and leaves the other core
    # to the background reward-model fit (decision "torch-threads"). None: the process's
    # default (torch's, or Ray's for an actor: its assigned CPUs).
    torch_threads: int | None = 1
    # True: RLlib 2.61's seeding, which reseeds every env at each sample() call, so that every
    # iteration and every evaluation starts from the same initial states. False: each env is
    # seeded at its first reset and then continues its generator (decision "env-seeding").
    reseed_every_sample: bool = False

    def __post_init__(self) -> None:
        check_field_types(self, "setting")


def resolve_env(n_predators: int, variant: str, seed: int, env: str | None,
                env_config: dict[str, Any] | None,
                defaults: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
    """``(env name, env_config)``: Predator-Prey with ``n_predators``/``variant`` (episodic
    reward, plus ``defaults``) unless another registered ``env`` is given; the seed always."""
    if env is None:
        register()
        env = ENV_NAME
        env_config = {"n_predators": n_predators, "variant": variant, "reward_mode": "episodic",
                      **(defaults or {}), **(env_config or {})}
    return env, {**(env_config or {}), "seed": seed}


def _env_property(env: str, env_config: dict[str, Any], read: Callable[[Any], Any]) -> Any:
    """``read(instance)`` of one instance of a registered multi-agent env."""
    if not _global_registry.contains(ENV_CREATOR, env):
        raise ValueError(f"env {env!r} is not registered (ray.tune.registry.register_env)")
    instance = _global_registry.get(ENV_CREATOR, env)(env_config)
    try:
        return read(instance)
    finally:
        if hasattr(instance, "close"):
            instance.close()


def env_agent_count(env: str, env_config: dict[str, Any]) -> int:
    """Number of agents of a registered multi-agent env (builds one instance)."""
    return _env_property(env, env_config, lambda instance: len(instance.possible_agents))


def env_observation_vectors(env: str, env_config: dict[str, Any]) -> list[list[int]] | None:
    """The 2-D vectors a registered env declares in its agents' observations
    (``observation_vectors() -> [(i, j), ...]`` on the env or its ``par_env``), or None."""
    def read(instance):
        for target in (instance, getattr(instance, "par_env", None)):
            if hasattr(target, "observation_vectors"):
                return [[int(i), int(j)] for i, j in target.observation_vectors()]
        return None
    return _env_property(env, env_config, read)


def apply_harness(config: AlgorithmConfig, env: str, env_config: dict[str, Any], seed: int,
                  settings: HarnessSettings, train_batch_size: int) -> AlgorithmConfig:
    """Env, complete-episode sampling, one shared module, greedy evaluation, metrics, seed."""
    return (
        config.environment(env, env_config=env_config, disable_env_checking=True)
        .env_runners(env_runner_cls=(BatchedMultiAgentEnvRunner if settings.batched_sampling
                                     else CountingMultiAgentEnvRunner),
                     num_env_runners=settings.num_env_runners,
                     num_envs_per_env_runner=settings.num_envs_per_env_runner,
                     batch_mode="complete_episodes")
        .multi_agent(policies={SHARED_MODULE},
                     policy_mapping_fn=lambda agent_id, episode, **kw: SHARED_MODULE)
        .training(train_batch_size_per_learner=train_batch_size)
        .learners(num_learners=0,
                  learner_config_dict={**config.learner_config_dict,
                                       TORCH_THREADS_KEY: settings.torch_threads,
                                       RESEED_KEY: settings.reseed_every_sample})
        .evaluation(evaluation_interval=settings.evaluation_interval or None,
                    evaluation_duration=settings.evaluation_episodes,
                    evaluation_duration_unit="episodes",
                    evaluation_config={"explore": settings.evaluation_explore})
        .callbacks(CASTMetricsCallback)
        .debugging(seed=seed)
    )


def apply_overrides(config: AlgorithmConfig, overrides: dict[str, Any]) -> AlgorithmConfig:
    """Top-level ``AlgorithmConfig`` attributes (unknown keys raise ``ValueError``)."""
    if overrides:
        unknown = sorted(k for k in overrides if not hasattr(config, k))
        if unknown:
            raise ValueError(f"unknown AlgorithmConfig override(s) {unknown}")
        config.update_from_dict(overrides)
    return config
