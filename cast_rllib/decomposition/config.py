"""Configuration of the CAST generative model (paper Sec. 2.3, Appendix I, Tables A2/A3).

:class:`CASTConfig` holds the sizes, the paper's hyper-parameters and the options a user sets.
The fit budget (updates, minibatch) is an argument of ``CASTModel.fit`` (decision
"fit-budget"); the numerics are constants of the modules that use them. ``from_saved``
migrates the config of a state saved by an earlier version (``REMOVED``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from cast_rllib.configuration import ANY, check_field_types, check_keys, without_removed
from cast_rllib.decomposition.base import OBS_NORM_EPS
from cast_rllib.decomposition.features import OBS_VECTOR_EPS, check_obs_vectors
from cast_rllib.decomposition.networks import (DECODER_LOGVAR_INIT, LEAKY_RELU_SLOPE,
                                               MASK_INIT_LOGIT, MAX_LOGVAR, MIN_LOGVAR)
from cast_rllib.decomposition.rt_normalisation import RT_KNOTS

HIDDEN_FIELDS = ("trans_hidden", "prior_hidden", "encoder_hidden", "decoder_hidden")


def budget_removed(model: str, fields: dict[str, str]) -> dict[str, tuple[Any, str]]:
    """``REMOVED`` entries of an earlier config's fit budget: field -> ``model.fit``'s argument
    (the reward_redistribution key of the same name, ``batch_size``: ``fit_batch_size``)."""
    return {name: (ANY, f"the fit budget is {model}.fit's {arg} (under RLlib: reward_"
                        f"redistribution.{'fit_batch_size' if arg == 'batch_size' else arg})")
            for name, arg in fields.items()}


# Fields of earlier versions: name -> (the value it is fixed at, or ANY: it never took effect;
# where the setting is now). A saved state holding that value loads (from_saved). COMMON: the
# ones STASConfig had too.
COMMON_REMOVED: dict[str, tuple[Any, str]] = {
    "sign": (ANY, "it was never read; the policy-side sign is reward_redistribution.sign"),
    "use_next_obs": (False, 'the model reads o_t only, decision "next-obs-off"'),
    "align_agents": (True, 'the agents are always aligned, decision "align-agents"'),
    "obs_norm_eps": (OBS_NORM_EPS, "base.OBS_NORM_EPS"),
    "obs_vector_eps": (OBS_VECTOR_EPS, "features.OBS_VECTOR_EPS"),
}
REMOVED: dict[str, tuple[Any, str]] = {
    **COMMON_REMOVED,
    **budget_removed("CASTModel", {name: name for name in ("batch_size", "trans_steps",
                                                             "inv_steps")}),
    "trans_zero_init": (True, 'Phi_trans starts at 0, decision "zero-init-trans"'),
    "rt_normalisation": ("rank_gauss", 'the rank-Gauss map, decision "rank-gauss"'),
    "rt_warmup_inv_updates": (ANY, 'read by the scheduled map only, decision "rank-gauss"'),
    "orient_latent": (True, 'the latent is always oriented, decision "orient-r-tilde"'),
    "orient_reference": ("r_tilde", 'decision "orient-r-tilde"'),
    "val_max_episodes": (None, "every held-out episode is scored"),
    "leaky_relu_slope": (LEAKY_RELU_SLOPE, "networks.LEAKY_RELU_SLOPE"),
    "mask_init_logit": (MASK_INIT_LOGIT, "networks.MASK_INIT_LOGIT"),
    "decoder_logvar_init": (DECODER_LOGVAR_INIT, "networks.DECODER_LOGVAR_INIT"),
    "min_logvar": (MIN_LOGVAR, "networks.MIN_LOGVAR"),
    "max_logvar": (MAX_LOGVAR, "networks.MAX_LOGVAR"),
    "rt_knots": (RT_KNOTS, "rt_normalisation.RT_KNOTS"),
}


@dataclass
class CASTConfig:
    """Sizes, hyper-parameters and options of :class:`~cast_rllib.decomposition.CASTModel`.

    Values from the paper are marked (Table A2 = network sizes, Table A3 = hyper-parameters);
    every other number is ours and cites the decision (docs/decisions.md) that set it.
    """

    obs_dim: int
    n_actions: int
    n_agents: int
    seed: int = 0

    # --- networks (Table A2; LeakyReLU after every hidden layer) ---
    trans_hidden: tuple[int, ...] = (256, 128)  # Phi_trans: FC256-FC128-FC1
    prior_hidden: tuple[int, ...] = (64, 64)  # phi_f: FC64-FC64-FC1 (+ a log-variance output)
    encoder_hidden: tuple[int, ...] = (128, 64, 64)  # phi_enc: FC128-FC64-FC64-FC1 (+ log-var)
    decoder_hidden: tuple[int, ...] = (64, 64)  # phi_g: FC64-FC64-FCN

    # --- optimisation (Table A3 / Appendix I.4) ---
    lr_trans: float = 1e-3  # Table A3: 5e-4, the I.4 text 1e-4; decision "lr-trans"
    lr_inv: float = 5e-4  # the I.4 text (Table A3: 1e-4); decision "lr-inv"
    sparsity_lambda: float = 2e-2  # lambda of Eq. 5 (Table A3: 1e-3); decision "mask-lr"
    mask_threshold: float = 0.1  # Eq. A42: sigmoid(phi_cau) < 0.1 -> 0 at inference
    mask_lr: float | None = 1e-2  # phi_cau's Adam step (None: lr_inv); decision "mask-lr"

    # --- inputs and statistics (ours) ---
    # Pairs (i, j) of observation dims adding log|(o_i, o_j)| (features.py); under RLlib the
    # env's own by default (RedistributionConfig.env_obs_vectors), decision "obs-vectors".
    obs_vectors: tuple[tuple[int, int], ...] = ()
    stats_agent_episodes: int = 12_288  # each fit's statistics sample; decision "stats-sample"
    # The latent's mean that redistribute() gives the policy: "phi_f", the prior (reads no
    # r_tilde), or "phi_enc", the encoder's posterior (reads r_tilde; paper Sec. 2.3);
    # decision "reward-network".
    reward_network: str = "phi_f"

    # --- label-free model selection (ours; decision "heldout-selection") ---
    val_fraction: float = 0.1  # episodes of each fit's batch held out for selection
    select_every: int = 20  # score the held-out episodes every this many updates
    inv_restarts: int = 3  # Phi_inv inits of the first iVAE fit; decision "inv-restarts"

    @property
    def stats_episodes(self) -> int:
        """Episodes in each fit's statistics sample (``stats_agent_episodes`` / N, >= 1)."""
        return max(1, self.stats_agent_episodes // self.n_agents)

    def __post_init__(self) -> None:
        for name in HIDDEN_FIELDS:  # YAML / JSON give lists
            if isinstance(getattr(self, name), list):
                setattr(self, name, tuple(getattr(self, name)))
        check_field_types(self, "CASTConfig field")
        rules = [(name, getattr(self, name) >= 1, "be a positive integer") for name in (
            "obs_dim", "n_actions", "n_agents", "stats_agent_episodes", "inv_restarts")]
        rules += [(name, len(getattr(self, name)) > 0 and min(getattr(self, name)) > 0,
                   "be a non-empty list of positive layer widths") for name in HIDDEN_FIELDS]
        rules += [(name, 0 < getattr(self, name) < math.inf, "be a finite number > 0")
                  for name in ("lr_trans", "lr_inv")]
        rules += [
            ("mask_lr", self.mask_lr is None or 0 < self.mask_lr < math.inf,
             "be None or a finite number > 0"),
            ("sparsity_lambda", 0 <= self.sparsity_lambda < math.inf, "be a finite number >= 0"),
            ("mask_threshold", 0 <= self.mask_threshold < 1, "lie in [0, 1) (a sigmoid value)"),
            ("val_fraction", 0 <= self.val_fraction < 0.5, "lie in [0, 0.5)"),
            ("select_every", self.select_every >= 0, "be an integer >= 0"),
            ("reward_network", self.reward_network in ("phi_f", "phi_enc"),
             "be 'phi_f' (the prior) or 'phi_enc' (the encoder)"),
            ("inv_restarts", self.inv_restarts == 1 or self.val_fraction > 0,
             "be 1 with val_fraction 0 (restarts choose by the held-out ELBO)")]
        for name, ok, want in rules:
            if not ok:
                raise ValueError(f"CASTConfig.{name} must {want}, got {getattr(self, name)!r}")
        self.obs_vectors = check_obs_vectors(self.obs_vectors, self.obs_dim, "CASTConfig")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "CASTConfig":
        """Build from a plain dict; unknown or removed keys raise ``ValueError`` naming them."""
        check_keys(cls, without_removed(values, REMOVED, "CASTConfig"), "CASTConfig key")
        return cls(**values)

    @classmethod
    def from_saved(cls, values: dict[str, Any]) -> "CASTConfig":
        """The config of a saved state, migrated: ``REMOVED`` fields holding the value they
        are fixed at are dropped; another value raises ``ValueError`` naming the setting."""
        return cls.from_dict(without_removed(values, REMOVED, "CASTConfig", saved=True))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
