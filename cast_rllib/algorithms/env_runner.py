"""``CountingMultiAgentEnvRunner``: RLlib's MultiAgentEnvRunner with batched step counters.

RLlib 2.61 logs ``2 + 4 * n_agents`` metric values per env step (env/agent/module step counts,
``MultiAgentEnvRunner._increase_sampled_metrics``), about a quarter of the sampling time at
N=3 with 80 vectorised envs. This subclass counts them in plain integers and logs the same
sums once per ``sample()`` call, so every metric keeps its value and meaning. It also sets the
torch intra-op threads of its process from ``learner_config_dict["torch_threads"]`` (the
harness's ``torch_threads``; with ``num_env_runners=0`` and ``num_learners=0`` this is the
process that samples and learns).
"""

from __future__ import annotations

from collections import Counter

import torch

from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.utils.metrics import (NUM_AGENT_STEPS_SAMPLED, NUM_AGENT_STEPS_SAMPLED_LIFETIME,
                                     NUM_ENV_STEPS_SAMPLED, NUM_ENV_STEPS_SAMPLED_LIFETIME,
                                     NUM_EPISODES, NUM_EPISODES_LIFETIME, NUM_MODULE_STEPS_SAMPLED,
                                     NUM_MODULE_STEPS_SAMPLED_LIFETIME)


TORCH_THREADS_KEY = "torch_threads"  # learner_config_dict key; None: torch's default


class CountingMultiAgentEnvRunner(MultiAgentEnvRunner):
    """Same sampling, fewer ``MetricsLogger.log_value`` calls."""

    def __init__(self, *args, **kwargs) -> None:
        self._pending_steps = 0
        self._pending_episodes = 0
        self._pending_agents: Counter = Counter()
        self._pending_modules: Counter = Counter()
        super().__init__(*args, **kwargs)
        threads = (self.config.learner_config_dict or {}).get(TORCH_THREADS_KEY)
        if threads:
            torch.set_num_threads(int(threads))

    def _increase_sampled_metrics(self, num_steps, next_obs, episode):
        self._pending_steps += num_steps
        if episode.is_done:
            self._pending_episodes += 1
        for aid in next_obs:
            self._pending_agents[str(aid)] += 1
            self._pending_modules[episode.module_for(aid)] += 1
        return num_steps

    def sample(self, *args, **kwargs):
        try:
            return super().sample(*args, **kwargs)
        finally:
            self._flush_counters()

    def _flush_counters(self) -> None:
        log = self.metrics.log_value
        if self._pending_steps:
            log(NUM_ENV_STEPS_SAMPLED, self._pending_steps, reduce="sum")
            log(NUM_ENV_STEPS_SAMPLED_LIFETIME, self._pending_steps, reduce="lifetime_sum",
                with_throughput=True)
        if self._pending_episodes:
            log(NUM_EPISODES, self._pending_episodes, reduce="sum")
            log(NUM_EPISODES_LIFETIME, self._pending_episodes, reduce="lifetime_sum")
        for aid, n in self._pending_agents.items():
            log((NUM_AGENT_STEPS_SAMPLED, aid), n, reduce="sum")
            log((NUM_AGENT_STEPS_SAMPLED_LIFETIME, aid), n, reduce="lifetime_sum")
        for mid, n in self._pending_modules.items():
            log((NUM_MODULE_STEPS_SAMPLED, mid), n, reduce="sum")
            log((NUM_MODULE_STEPS_SAMPLED_LIFETIME, mid), n, reduce="lifetime_sum")
        self._pending_steps = self._pending_episodes = 0
        self._pending_agents.clear()
        self._pending_modules.clear()
