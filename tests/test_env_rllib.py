"""The env as an RLlib multi-agent env and as a PettingZoo ParallelEnv."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from cast_rllib.envs import ENV_NAME, PredatorPreyEnv, PredatorPreyMultiAgentEnv, register


def test_pettingzoo_parallel_api() -> None:
    parallel_api_test(PredatorPreyEnv(n_predators=6, seed=0), num_cycles=60)


def test_rllib_env_check_and_agents() -> None:
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    env = PredatorPreyMultiAgentEnv({"n_predators": 3, "variant": "nonlinear", "seed": 0})
    check_multiagent_environments(env)
    assert env.possible_agents == ["predator_0", "predator_1", "predator_2"]
    obs, _ = env.reset(seed=1)
    done = False
    while not done:
        obs, rew, terms, truncs, _ = env.step({a: 1 for a in env.agents})
        done = terms["__all__"]
        assert truncs["__all__"] is False
    assert env.agents == []


def test_rllib_env_rejects_unknown_key() -> None:
    with pytest.raises(ValueError, match="unknown Predator-Prey config key"):
        PredatorPreyMultiAgentEnv({"n_predator": 3})


@pytest.mark.parametrize("algo_seed, check_env", [(7, True), (None, False)])
def test_vectorised_env_runner_samples_complete_episodes(algo_seed, check_env) -> None:
    """Two sub-envs per runner give complete, distinct episodes (RLlib's checker resets every
    sub-env with seed=42: an algorithm seed, or no checker, keeps them apart)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    register()
    config = (
        PPOConfig()
        .environment(ENV_NAME, env_config={"n_predators": 3, "seed": 7},
                     disable_env_checking=not check_env)
        .env_runners(num_env_runners=0, num_envs_per_env_runner=2,
                     batch_mode="complete_episodes")
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda aid, *a, **k: "shared")
        .debugging(seed=algo_seed)
    )
    runner = MultiAgentEnvRunner(config=config)
    episodes = runner.sample(num_episodes=4, random_actions=True)
    assert len(episodes) >= 4
    for ep in episodes:
        assert ep.is_terminated and len(ep) == 25 and ep.env_t_started == 0
        assert sorted(ep.agent_ids) == ["predator_0", "predator_1", "predator_2"]
    first_obs = [ep.get_observations(0)["predator_0"] for ep in episodes[:2]]
    assert not np.array_equal(*first_obs)  # the two sub-envs do not replay one episode
    runner.stop()
