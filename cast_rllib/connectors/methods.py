"""The ``method`` switch of the reward redistribution (paper Sec. 3.2 / Fig. A2 ablations).

* learned decomposers (fitted on episodes from Q alone): ``cast`` (iVAE latent r),
  ``cast_l`` (Phi_trans's r_tilde), ``ca_t`` (per-step team sum of r_tilde to every agent),
  ``stas`` (the STAS baseline: Shapley attention, linear return decomposition);
* ground truth from the env's infos (ablations, never a reward model): ``gt`` (individual r),
  ``gt_trans`` (transformed r_tilde), ``gt_team`` (team reward R_t to every agent),
  ``gt_rank`` (a fixed per-agent monotone map of the individual r: rank-Gauss through the
  quantiles of r in the first training batch, i.e. under the initial policy, then frozen --
  the ceiling of a decomposition identifiable up to a monotone transform, Prop. 2.1);
* ``episodic``: no rewrite, PPO sees the env's Q at the last step (no decomposition).
"""

from __future__ import annotations

from collections.abc import Callable

from cast_rllib.decomposition import (CASTConfig, CASTLinear, CASTModel, CATeam,
                                      RewardDecomposer, STASConfig, STASModel)

DecomposerFactory = Callable[[int, int, int, int, dict], RewardDecomposer]


def _cast_factory(cls: type[CASTModel]) -> DecomposerFactory:
    def make(obs_dim: int, n_actions: int, n_agents: int, seed: int, options: dict):
        return cls(CASTConfig.from_dict({**options, "obs_dim": obs_dim, "n_actions": n_actions,
                                         "n_agents": n_agents, "seed": seed}))
    return make


def _stas(obs_dim: int, n_actions: int, n_agents: int, seed: int, options: dict):
    return STASModel(STASConfig.from_dict({**options, "obs_dim": obs_dim,
                                           "n_actions": n_actions, "n_agents": n_agents,
                                           "seed": seed}))


LEARNED: dict[str, DecomposerFactory] = {
    "cast": _cast_factory(CASTModel),
    "cast_l": _cast_factory(CASTLinear),
    "ca_t": _cast_factory(CATeam),
    "stas": _stas,  # Shapley-attention baseline; its updates per fit are trans_steps
}
# the built-in learned decomposers' factories and their options' config class
# (RedistributionConfig.decomposer)
BUILT_IN = dict(LEARNED)
OPTION_CONFIGS: dict[str, type] = {"cast": CASTConfig, "cast_l": CASTConfig, "ca_t": CASTConfig,
                                   "stas": STASConfig}
GROUND_TRUTH: dict[str, str] = {  # method -> info key
    "gt": "individual_reward",
    "gt_trans": "transformed_reward",
    "gt_team": "team_reward",
    "gt_rank": "individual_reward",  # through a frozen per-agent rank-Gauss map
}
# learned decomposers whose inputs add the env's observation vectors by default
# (RedistributionConfig.env_obs_vectors; STAS keeps its paper's inputs)
ENV_VECTOR_METHODS = ("cast", "cast_l", "ca_t")
MONOTONE_MAPPED = ("gt_rank",)  # ground-truth methods passed through a fixed monotone map
PASSTHROUGH = ("episodic",)
METHODS = tuple(LEARNED) + tuple(GROUND_TRUTH) + PASSTHROUGH


def register_method(name: str, factory: DecomposerFactory) -> None:
    """Add a learned decomposer (e.g. STAS) under ``name``."""
    if name in GROUND_TRUTH or name in PASSTHROUGH:
        raise ValueError(f"method name {name!r} is reserved")
    LEARNED[name] = factory


def all_methods() -> tuple[str, ...]:
    return tuple(LEARNED) + tuple(GROUND_TRUTH) + PASSTHROUGH


def check_decomposer_options(method: str, options: dict) -> None:
    """Raise ``ValueError`` naming an unknown key or a bad value of a built-in decomposer's
    ``options`` now, before any Ray process starts: its config is built with placeholder
    dimensions (the env's are known only in the learner, which checks ``obs_vectors``
    against them). Registered decomposers (also one registered under a built-in's name) and
    methods without one are not checked."""
    if method not in OPTION_CONFIGS or LEARNED.get(method) is not BUILT_IN[method]:
        return
    config_class = OPTION_CONFIGS[method]
    rest = {k: v for k, v in options.items() if k != "obs_vectors"}
    config_class.from_dict({**rest, "obs_dim": 1, "n_actions": 1, "n_agents": 1, "seed": 0})


def check_method(method: str) -> None:
    if method not in all_methods():
        raise ValueError(f"method must be one of {all_methods()}, got {method!r}")
