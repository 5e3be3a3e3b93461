"""``CountingMultiAgentEnvRunner``: RLlib's MultiAgentEnvRunner with batched step counters.

RLlib 2.61 logs ``2 + 4 * n_agents`` metric values per env step (env/agent/module step counts,
``MultiAgentEnvRunner._increase_sampled_metrics``), about a quarter of the sampling time at
N=3 with 80 vectorised envs. This subclass counts them in plain integers and logs the same
sums once per ``sample()`` call, so every metric keeps its value and meaning. It also sets the
torch intra-op threads of its process from ``learner_config_dict["torch_threads"]`` (the
harness's ``torch_threads``; with ``num_env_runners=0`` and ``num_learners=0`` this is the
process that samples and learns; ``cast_rllib.process_threads``).

It seeds its envs once: RLlib 2.61 passes the runner's seed to every reset that it counts as
an initial one, and complete-episode sampling counts the first reset of every ``sample()``
call as one, so each iteration (and each evaluation) would start its sub-envs from the same
initial states. Here the first reset of an env seeds it (sub-env ``i`` with ``seed + i``) and
later ones continue its generator, unless ``learner_config_dict["reseed_every_sample"]`` (the
harness's ``reseed_every_sample``) asks for RLlib's behaviour; decision "env-seeding".

Its state (``get_state``, so RLlib's checkpoints) adds what RLlib's leaves out and a resumed
run needs to continue bit for bit: the sub-envs' generators (envs with ``rng_state`` /
``set_rng_state``, such as Predator-Prey) and, for the training runner of the trainer's own
process (where the learner of ``num_learners=0`` shuffles its minibatches, and samples with
``num_env_runners=0``) and for every remote runner (its own actor process), the process's
torch, numpy and Python generators; the algorithm's state carries the remote runners' part
(``ExactSetStateMixin``); decision "exact-resume".
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.utils.metrics import (NUM_AGENT_STEPS_SAMPLED, NUM_AGENT_STEPS_SAMPLED_LIFETIME,
                                     NUM_ENV_STEPS_SAMPLED, NUM_ENV_STEPS_SAMPLED_LIFETIME,
                                     NUM_EPISODES, NUM_EPISODES_LIFETIME, NUM_MODULE_STEPS_SAMPLED,
                                     NUM_MODULE_STEPS_SAMPLED_LIFETIME)

from cast_rllib.process_rng import process_rng_state, set_process_rng_state
from cast_rllib.process_threads import apply_torch_threads


RESEED_KEY = "reseed_every_sample"  # learner_config_dict key; True: RLlib 2.61's seeding
RNG_STATE_KEY = "cast_rng"  # this runner's key in its get_state()


class CountingMultiAgentEnvRunner(MultiAgentEnvRunner):
    """Same sampling, fewer ``MetricsLogger.log_value`` calls."""

    def __init__(self, *args, **kwargs) -> None:
        self._pending_steps = 0
        self._pending_episodes = 0
        self._pending_agents: Counter = Counter()
        self._pending_modules: Counter = Counter()
        self.env_seeded = False  # has the current env had its seeded first reset?
        super().__init__(*args, **kwargs)
        apply_torch_threads(self.config.learner_config_dict)

    def make_env(self) -> None:
        self.env_seeded = False  # a new env is seeded at its first reset
        super().make_env()

    def reset_seed(self, seed: int | None) -> int | None:
        """The seed for a reset that RLlib would seed with ``seed``: ``seed`` at the env's
        first reset (or at every one with ``reseed_every_sample``), else None, so that the
        sub-envs' generators continue (decision "env-seeding")."""
        if seed is None:
            return None
        if self.env_seeded and not (self.config.learner_config_dict or {}).get(RESEED_KEY):
            return None
        self.env_seeded = True
        return seed

    def _try_env_reset(self, *, seed=None, options=None):
        return super()._try_env_reset(seed=self.reset_seed(seed), options=options)

    # ------------------------------------------------------------------ state
    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict[str, Any]:
        state = super().get_state(components, not_components=not_components, **kwargs)
        if self._check_component(RNG_STATE_KEY, components, not_components):
            state[RNG_STATE_KEY] = self.rng_state()  # not in the connector-only syncs
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        if state.get(RNG_STATE_KEY) is not None:
            self.set_rng_state(state[RNG_STATE_KEY])

    def _sub_envs(self) -> list[Any] | None:
        """The sub-envs (their ``par_env`` where they wrap one) if every one keeps its
        random state (``rng_state``), else None."""
        subs = [getattr(e.unwrapped, "par_env", e.unwrapped)
                for e in getattr(self.env, "envs", None) or []]
        return subs if subs and all(hasattr(e, "rng_state") for e in subs) else None

    def _owns_process(self) -> bool:
        """A remote runner (``worker_index`` >= 1) is its own actor process; of the trainer
        process's runners, the training one owns the process's generators."""
        return bool(self.worker_index) or not self.config.in_evaluation

    def rng_state(self) -> dict[str, Any]:
        """The random state a resumed run needs (see the module docstring)."""
        subs = self._sub_envs()
        process = None
        if self._owns_process():
            process = process_rng_state()
        return {"in_evaluation": bool(self.config.in_evaluation), "env_seeded": self.env_seeded,
                "envs": None if subs is None else [e.rng_state() for e in subs],
                "process": process}

    def set_rng_state(self, state: dict[str, Any]) -> None:
        if bool(state["in_evaluation"]) != bool(self.config.in_evaluation):
            return  # another runner's (RLlib's set_state gives an evaluation runner these)
        subs = self._sub_envs()
        if state["envs"] is not None and subs is not None and len(subs) == len(state["envs"]):
            for env, saved in zip(subs, state["envs"]):
                env.set_rng_state(saved)
            self.env_seeded = bool(state["env_seeded"])
        if state["process"] is not None and self._owns_process():
            set_process_rng_state(state["process"])

    # ------------------------------------------------------------------ counters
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
