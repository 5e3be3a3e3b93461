"""RLlib algorithm configs: PPO with reward redistribution (the team baselines: ``.team``)."""

from cast_rllib.algorithms.batched_env_runner import BatchedMultiAgentEnvRunner
from cast_rllib.algorithms.metrics import CASTMetricsCallback, flat_metrics
from cast_rllib.algorithms.ppo import PPOSettings, cast_ppo_config

__all__ = ["BatchedMultiAgentEnvRunner", "CASTMetricsCallback", "PPOSettings", "cast_ppo_config",
           "flat_metrics"]
