"""``CASTMetricsCallback``: the flat metric names every trial reports (Tune, MLflow, CLI).

* ``train/episode_return_mean``, ``eval/episode_return_mean`` / ``_std``: the episode's team
  return ``Q = sum_t R_t`` of the env's true team reward (infos ``team_reward``, **summed, not
  averaged, over agents**: R_t already sums the agents); envs without that info fall back to
  the agents' mean env return. Computed here because RLlib's per-module return undercounts
  when several agents share one module (ray issue 59860).
* ``eval/catches_per_episode``: collisions of predators with prey per episode (infos).
* ``decomposition/*``: logged by the reward-redistribution connector in the Learner.
* ``perf/env_steps_per_second``: env steps sampled this iteration / iteration wall time.
"""

from __future__ import annotations

import math
from typing import Any

from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core import ALL_MODULES

from cast_rllib.connectors.reward_redistribution import METRIC_PREFIX

DECOMPOSITION_KEYS = ("loss_trans", "loss_elbo", "val_r2_trans", "spearman_individual",
                      "spearman_transformed", "catch_attribution", "catch_credit_z",
                      "catch_share", "redistributed_return", "return_corr",
                      "causal_mask_density", "fit_seconds", "fit_wait_seconds", "num_fits",
                      "ready")
# Per-iteration sums (RLlib's reduce="sum" restarts every iteration): exact means and stds.
_COUNT, _RETURN, _RETURN_SQ, _CATCHES = ("cast/episodes", "cast/team_return_sum",
                                         "cast/team_return_sq_sum", "cast/catches_sum")


def episode_team_return(episode) -> tuple[float, float]:
    """(Q, catches) of a finished multi-agent episode, from its infos (or env rewards)."""
    agents = sorted(episode.agent_ids)
    sa = episode.agent_episodes[agents[0]]
    infos = sa.get_infos(slice(1, len(sa) + 1))
    if infos and all("team_reward" in i for i in infos):
        q = float(sum(i["team_reward"] for i in infos))
    else:
        q = float(sum(float(sum(episode.agent_episodes[a].get_rewards())) for a in agents)
                  / len(agents))
    catches = 0.0
    for a in agents:
        catches += sum(float(i.get("catches", 0.0))
                       for i in episode.agent_episodes[a].get_infos(slice(1, len(sa) + 1)))
    return q, catches


class CASTMetricsCallback(RLlibCallback):
    """Logs the team return per episode and flattens the metrics into the result dict."""

    def on_episode_end(self, *, episode, metrics_logger=None, **kwargs) -> None:
        if metrics_logger is None:
            return
        q, catches = episode_team_return(episode)
        for key, value in ((_COUNT, 1.0), (_RETURN, q), (_RETURN_SQ, q * q), (_CATCHES, catches)):
            metrics_logger.log_value(key, value, reduce="sum")

    def on_train_result(self, *, algorithm, metrics_logger=None, result: dict, **kwargs) -> None:
        interval = algorithm.config.evaluation_interval
        # RLlib carries the last evaluation's results into the next iteration's result: they
        # count only in the iteration that evaluated (every evaluation_interval-th)
        evaluated = bool(interval) and result.get("training_iteration", 0) % interval == 0
        flat = flat_metrics(result, evaluated=evaluated)
        result.update(flat)


def _mean_std(stats: dict) -> tuple[float, float, float]:
    """(mean Q, std Q, mean catches) of this iteration's episodes (NaN if there were none)."""
    n = float(stats.get(_COUNT, 0.0))
    if not n:
        return math.nan, math.nan, math.nan
    mean = float(stats[_RETURN]) / n
    var = float(stats[_RETURN_SQ]) / n - mean * mean
    return mean, math.sqrt(max(var, 0.0)), float(stats[_CATCHES]) / n


def flat_metrics(result: dict, evaluated: bool = True) -> dict[str, float]:
    """The flat metric keys of a ``train()`` result (missing ones are NaN); the ``eval/``
    keys only where ``evaluated`` (this iteration ran the evaluation)."""
    out: dict[str, float] = {}
    train_mean, _, _ = _mean_std(result.get("env_runners", {}))
    out["train/episode_return_mean"] = train_mean
    eval_stats = result.get("evaluation", {}).get("env_runners", {}) if evaluated else {}
    mean, std, catches = _mean_std(eval_stats)
    out["eval/episode_return_mean"] = mean
    out["eval/episode_return_std"] = std
    out["eval/catches_per_episode"] = catches
    learner = result.get("learners", {}).get(ALL_MODULES, {})
    for key in DECOMPOSITION_KEYS:
        out["decomposition/" + key] = float(learner.get(METRIC_PREFIX + key, math.nan))
    steps = result.get("env_runners", {}).get("num_env_steps_sampled", math.nan)
    seconds = result.get("time_this_iter_s", math.nan)
    out["perf/env_steps_per_second"] = float(steps) / seconds if seconds else math.nan
    return out


def flat_result(result: dict[str, Any]) -> dict[str, Any]:
    """The flat metric keys plus iteration counters (JSON-safe: NaN -> null)."""
    out: dict[str, Any] = {"iteration": result.get("training_iteration"),
                           "env_steps": result.get("num_env_steps_sampled_lifetime")}
    for key, value in result.items():
        if isinstance(key, str) and key.split("/", 1)[0] in ("eval", "train", "decomposition",
                                                             "perf"):
            out[key] = None if isinstance(value, float) and math.isnan(value) else value
    return out


def causal_mask(algo, iteration: int) -> dict[str, Any] | None:
    """The learned decomposer's causal mask (soft and hard) at ``iteration``, or None."""
    connector = getattr(algo.learner_group._learner, "reward_redistribution", None)
    decomposer = getattr(connector, "decomposer", None)
    if not getattr(decomposer, "learns_causal_mask", False):
        return None
    return {"soft": decomposer.causal_mask(hard=False).tolist(),
            "hard": decomposer.causal_mask(hard=True).tolist(), "iteration": iteration}
