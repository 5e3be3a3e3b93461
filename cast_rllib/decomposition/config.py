"""Configuration of the CAST generative model (paper Sec. 2.3, Appendix I, Tables A2/A3)."""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any

from cast_rllib.configuration import check_keys
from cast_rllib.decomposition.features import check_obs_vector_eps, check_obs_vectors
from cast_rllib.decomposition.rt_normalisation import NORMALISATIONS

ORIENT_REFERENCES = ("decoder", "r_tilde")  # CASTConfig.orient_reference
LATENT_NETWORKS = ("phi_enc", "phi_f")  # the iVAE networks that give a mean of the latent r_t^n
HIDDEN_FIELDS = ("trans_hidden", "prior_hidden", "encoder_hidden", "decoder_hidden")


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass
class CASTConfig:
    """Sizes, hyper-parameters and options of :class:`~cast_rllib.decomposition.CASTModel`.

    Values from the paper are marked (Table A2 = network sizes, Table A3 = hyper-parameters);
    every other number is ours and says so.
    """

    obs_dim: int
    n_actions: int
    n_agents: int
    seed: int = 0
    # Policy-side sign of the recovered reward (paper 2.4: identifiable up to a monotone
    # transform of unknown sign; the policy is trained with both signs and the better kept).
    sign: int = 1
    # Feed the post-step observation o_{t+1}^n too (ours; decision "next-obs-off").
    use_next_obs: bool = False

    # --- networks (Table A2; LeakyReLU after every hidden layer) ---
    trans_hidden: tuple[int, ...] = (256, 128)  # Phi_trans: FC256-FC128-FC1
    prior_hidden: tuple[int, ...] = (64, 64)  # phi_f: FC64-FC64-FC1 (+ a log-variance output)
    encoder_hidden: tuple[int, ...] = (128, 64, 64)  # phi_enc: FC128-FC64-FC64-FC1 (+ log-var)
    decoder_hidden: tuple[int, ...] = (64, 64)  # phi_g: FC64-FC64-FCN
    leaky_relu_slope: float = 0.01  # ours: torch's default slope
    # Ours: Phi_trans's output layer starts at 0 (Q's baseline); decision "zero-init-trans".
    trans_zero_init: bool = True

    # --- optimisation (Table A3 / Appendix I.4) ---
    # Ours (Table A3: 5e-4, the I.4 text 1e-4); decision "lr-trans".
    lr_trans: float = 1e-3
    # The I.4 text's value (Table A3: 1e-4); decision "lr-inv".
    lr_inv: float = 5e-4
    batch_size: int = 512  # trajectories per minibatch (I.4: "we sample 512 trajectories")
    trans_steps: int = 50  # Phi_trans updates per fit (Table A3 "train_batches")
    inv_steps: int = 60  # Phi_inv updates per fit (Table A3)
    # lambda of Eq. 5; Table A3 says 1e-3, ours 2e-2 with mask_lr (decision "mask-lr")
    sparsity_lambda: float = 2e-2
    mask_threshold: float = 0.1  # Eq. A42: sigmoid(phi_cau) < 0.1 -> 0 at inference
    mask_init_logit: float = 2.0  # ours: phi_cau starts at sigmoid(2) = 0.88 (all edges on)
    # Adam step size of phi_cau (None: lr_inv). Ours, see decision "mask-lr".
    mask_lr: float | None = 1e-2

    # --- numerics (ours) ---
    min_logvar: float = -7.0  # clamp of every Gaussian log-variance (stability)
    max_logvar: float = 5.0
    decoder_logvar_init: float = -2.0  # learned log-variance of p(r_tilde | r), per agent
    # Ours: per-agent increasing map of r_tilde for the iVAE; decision "rank-gauss".
    rt_normalisation: str = "rank_gauss"
    # "rank_gauss_then_standardise" only: iVAE updates before the switch; decision "rank-gauss".
    rt_warmup_inv_updates: int = 500
    rt_knots: int = 201  # quantile knots of the rank-Gauss map
    obs_norm_eps: float = 1e-4  # floor of the running std used to standardise observations
    # Ours: dim pairs (i, j) adding log|(o_i, o_j)| (features.py); decision "obs-vectors-off".
    obs_vectors: tuple[tuple[int, int], ...] = ()
    obs_vector_eps: float = 1e-3  # ours: keeps the log finite at |v| = 0
    # Ours: agent-episodes (episodes x N) of each fit's per-agent statistics of r_tilde and of
    # the latent (4096 episodes at N=3, 819 at N=15); decision "stats-sample".
    stats_agent_episodes: int = 12_288

    # --- label-free model selection (ours; the iVAE is non-monotone in training steps) ---
    val_fraction: float = 0.1  # episodes of each fit's batch held out for selection
    # At most this many held-out episodes are scored (None: all); selection's cost grows with
    # the buffer (N=6, 80k episodes: 8k held out), the unscored ones stay out of training.
    val_max_episodes: int | None = None
    select_every: int = 20  # evaluate held-out losses every this many updates
    # Ours: Phi_inv inits of the first fit, best held-out ELBO kept (needs val_fraction > 0);
    # decision "inv-restarts".
    inv_restarts: int = 3
    # Latent orientation: flip each agent's latent so that raising it raises the return, as
    # read by orient_reference (a label-free way to fix the per-agent sign).
    orient_latent: bool = True
    # Read from "decoder" (team-reward slope) or "r_tilde" (ours); decision "orient-r-tilde".
    orient_reference: str = "r_tilde"
    # Agent alignment (ours): r_tilde and r are identifiable only up to per-agent offsets
    # (offsets summing to 0 leave L_trans unchanged) and per-agent monotone maps. With
    # align_agents, every agent's r_tilde gets the same mean (shifts summing to 0, so the sum
    # over agents still explains Q) and every agent's latent is standardised on the fit data,
    # so one agent's rewards are comparable with another's (symmetric-agents convention).
    align_agents: bool = True
    # Network whose latent mean is redistributed, "phi_f" or "phi_enc"; decision "reward-network".
    reward_network: str = "phi_f"

    @property
    def stats_episodes(self) -> int:
        """Episodes in each fit's statistics sample (``stats_agent_episodes`` / N, >= 1)."""
        return max(1, self.stats_agent_episodes // self.n_agents)

    def __post_init__(self) -> None:
        for name in ("obs_dim", "n_actions", "n_agents", "batch_size", "stats_agent_episodes",
                     "inv_restarts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"CASTConfig.{name} must be a positive integer, got {value!r}")
        knots = self.rt_knots
        if isinstance(knots, bool) or not isinstance(knots, int) or knots < 2:
            raise ValueError(f"CASTConfig.rt_knots must be an integer >= 2, got {knots!r}")
        for name in ("trans_steps", "inv_steps", "select_every", "rt_warmup_inv_updates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"CASTConfig.{name} must be an integer >= 0, got {value!r}")
        if self.sign not in (1, -1):
            raise ValueError(f"CASTConfig.sign must be +1 or -1, got {self.sign!r}")
        if self.reward_network not in LATENT_NETWORKS:
            raise ValueError(f"CASTConfig.reward_network must be one of {LATENT_NETWORKS}, "
                             f"got {self.reward_network!r}")
        if self.orient_reference not in ORIENT_REFERENCES:
            raise ValueError(f"CASTConfig.orient_reference must be one of {ORIENT_REFERENCES}, "
                             f"got {self.orient_reference!r}")
        if self.rt_normalisation not in NORMALISATIONS:
            raise ValueError(f"CASTConfig.rt_normalisation must be one of {NORMALISATIONS}, "
                             f"got {self.rt_normalisation!r}")
        cap = self.val_max_episodes
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
            raise ValueError("CASTConfig.val_max_episodes must be None or a positive integer, "
                             f"got {cap!r}")
        if not 0.0 <= self.val_fraction < 0.5:
            raise ValueError("CASTConfig.val_fraction must lie in [0, 0.5), "
                             f"got {self.val_fraction}")
        if self.inv_restarts > 1 and self.val_fraction == 0.0:
            raise ValueError("CASTConfig.inv_restarts > 1 chooses by the held-out ELBO: it "
                             "needs val_fraction > 0")
        self.obs_vectors = check_obs_vectors(self.obs_vectors, self.obs_dim, "CASTConfig")
        check_obs_vector_eps(self.obs_vector_eps, "CASTConfig")
        for name in ("lr_trans", "lr_inv", "leaky_relu_slope", "obs_norm_eps"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"CASTConfig.{name} must be a finite number > 0, got {value!r}")
        for name in ("sparsity_lambda", "mask_init_logit", "min_logvar", "max_logvar",
                     "decoder_logvar_init"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value)):
                raise ValueError(f"CASTConfig.{name} must be a finite number, got {value!r}")
        if self.mask_lr is not None and not (_is_real(self.mask_lr) and math.isfinite(self.mask_lr)
                                             and self.mask_lr > 0):
            raise ValueError(f"CASTConfig.mask_lr must be None or a finite number > 0, got "
                             f"{self.mask_lr!r}")
        if self.sparsity_lambda < 0:
            raise ValueError(f"CASTConfig.sparsity_lambda must be >= 0, got "
                             f"{self.sparsity_lambda!r}")
        if not (_is_real(self.mask_threshold) and 0.0 <= self.mask_threshold < 1.0):
            raise ValueError("CASTConfig.mask_threshold must lie in [0, 1) (a sigmoid value), "
                             f"got {self.mask_threshold!r}")
        if not self.min_logvar < self.max_logvar:
            raise ValueError(f"CASTConfig.min_logvar ({self.min_logvar}) must be < max_logvar "
                             f"({self.max_logvar})")
        for name in ("use_next_obs", "trans_zero_init", "orient_latent", "align_agents"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"CASTConfig.{name} must be true or false, got "
                                 f"{getattr(self, name)!r}")
        for name in HIDDEN_FIELDS:  # YAML / JSON give lists; a string stays invalid
            value = getattr(self, name)
            if isinstance(value, list):
                value = tuple(value)
                setattr(self, name, value)
            if not (isinstance(value, tuple) and value and all(
                    isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)):
                raise ValueError(f"CASTConfig.{name} must be a non-empty list of positive "
                                 f"layer widths, got {value!r}")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "CASTConfig":
        """Build from a plain dict; unknown keys raise ``ValueError`` naming them."""
        check_keys(cls, values, "CASTConfig key")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
