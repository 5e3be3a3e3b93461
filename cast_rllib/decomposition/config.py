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
    # Feed the post-step observation o_{t+1}^n too (MPE computes rewards after the step).
    # Not in the paper; raised the calibration prototype's nonlinear Spearman 0.41 -> 0.51, and
    # here (N=3 random prey, benchmarks/README.md 3c) linear 0.76 -> 0.94, nonlinear 0.90 -> 0.89.
    use_next_obs: bool = False

    # --- networks (Table A2; LeakyReLU after every hidden layer) ---
    trans_hidden: tuple[int, ...] = (256, 128)  # Phi_trans: FC256-FC128-FC1
    prior_hidden: tuple[int, ...] = (64, 64)  # phi_f: FC64-FC64-FC1 (+ a log-variance output)
    encoder_hidden: tuple[int, ...] = (128, 64, 64)  # phi_enc: FC128-FC64-FC64-FC1 (+ log-var)
    decoder_hidden: tuple[int, ...] = (64, 64)  # phi_g: FC64-FC64-FCN
    leaky_relu_slope: float = 0.01  # ours: torch's default slope
    # Ours: start Phi_trans's output layer at 0, so its first prediction of Q is the baseline
    # (L_trans = 1 in units of std(Q)). With torch's default init, the sum over the episode's
    # agent-steps of a random network starts L_trans at ~30-100 (N=3, 6) and ~200 (N=15)
    # (benchmarks/README.md 3i). On by default since session 11 (3j): Phi_trans's held-out R^2
    # of Q rose at N=3 (nonlinear 0.76 -> 0.87) and at N=6 on all four model seeds (0.54-0.68
    # -> 0.84-0.86), and CAST's seed-3 failure at N=6 (0.33) went away.
    trans_zero_init: bool = True

    # --- optimisation (Table A3 / Appendix I.4) ---
    # Table A3 says 5e-4 (the I.4 text 1e-4); ours 1e-3: at batch 128 on N=3 random-policy
    # episodes Phi_trans's held-out R^2 of Q reached 0.80 after 8k updates at 1e-3 against
    # 0.44 at 5e-4, and the iVAE built on the better fit stopped collapsing
    # (benchmarks/README.md, decomposition section 3c). Set 5e-4 for the paper's value.
    lr_trans: float = 1e-3
    # Table A3 says 1e-4, the I.4 text 5e-4; calibration here favoured 5e-4
    # (../shared/notes/cast-calibration.md).
    lr_inv: float = 5e-4
    batch_size: int = 512  # trajectories per minibatch (I.4: "we sample 512 trajectories")
    trans_steps: int = 50  # Phi_trans updates per fit (Table A3 "train_batches")
    inv_steps: int = 60  # Phi_inv updates per fit (Table A3)
    sparsity_lambda: float = 1e-3  # lambda of Eq. 5 (Table A3)
    mask_threshold: float = 0.1  # Eq. A42: sigmoid(phi_cau) < 0.1 -> 0 at inference
    mask_init_logit: float = 2.0  # ours: phi_cau starts at sigmoid(2) = 0.88 (all edges on)

    # --- numerics (ours) ---
    min_logvar: float = -7.0  # clamp of every Gaussian log-variance (stability)
    max_logvar: float = 5.0
    decoder_logvar_init: float = -2.0  # learned log-variance of p(r_tilde | r), per agent
    # How r_tilde is mapped per agent (a strictly increasing map, so Prop. 2.1 still holds)
    # before the iVAE reconstructs it (ours): "standardise" (mean 0, std 1), "rank_gauss"
    # (the default: through its empirical quantiles onto N(0, 1), see rt_normalisation.py) or
    # "rank_gauss_then_standardise" (rank-Gauss for the first rt_warmup_inv_updates iVAE
    # updates, standardised after). No label-free score chooses between them (benchmarks/
    # README.md 3e, 3f). The scheduled map is the best at N=3 (nonlinear 0.92, linear 0.98,
    # 3g-3k) but its standardised phase collapsed N=6 model seed 2 (0.46 against CAST-L 0.86,
    # 3p) and N=15 on a finished Phi_trans (0.72 -> 0.50, 3n); rank-Gauss with inv_restarts
    # and the prior's readout (reward_network) stays above CAST-L on every nonlinear row
    # measured (N=3; N=6 and N=15 with obs_vectors; 3q), hence the default.
    rt_normalisation: str = "rank_gauss"
    # "rank_gauss_then_standardise" only: iVAE updates on the rank-Gauss map before the switch
    # (ours; in 3g the switch came after one 750-update fit at N=3 and after 500 updates at
    # N=6). It happens at the start of the first fit that begins with at least this many
    # updates made.
    rt_warmup_inv_updates: int = 500
    rt_knots: int = 201  # quantile knots of the rank-Gauss map
    obs_norm_eps: float = 1e-4  # floor of the running std used to standardise observations
    # Ours: pairs (i, j) of observation dimensions that form a 2-D vector (a relative position,
    # a velocity); each adds the input feature log(|(o_i, o_j)| + obs_vector_eps) to every
    # network, masked by C_i * C_j in the iVAE (features.py). Empty = the paper's inputs.
    # PredatorPreyEnv.observation_vectors() lists Predator-Prey's; benchmarks/README.md 3m: at
    # N=15 Phi_trans fits Q only with them (held-out R^2 0.04 -> 0.70).
    obs_vectors: tuple[tuple[int, int], ...] = ()
    obs_vector_eps: float = 1e-3  # ours: keeps the log finite at |v| = 0
    # Training episodes of each fit that set the per-agent statistics of r_tilde (align_agents'
    # means, rt_normalisation's map) and of the latent (calibrate), counted in agent-episodes
    # (episodes x n_agents; ours): 4096 episodes at N=3, 2048 at N=6, 819 at N=15, so that
    # every agent's statistics see the same number of samples whatever N (decision
    # "stats-sample").
    stats_agent_episodes: int = 12_288

    # --- label-free model selection (ours; the iVAE is non-monotone in training steps) ---
    val_fraction: float = 0.1  # episodes of each fit's batch held out for selection
    # At most this many held-out episodes are scored (None: all); selection's cost grows with
    # the buffer (N=6, 80k episodes: 8k held out), the unscored ones stay out of training.
    val_max_episodes: int | None = None
    select_every: int = 20  # evaluate held-out losses every this many updates
    # Ours: independent inits of Phi_inv trained one after another in the first iVAE fit;
    # the one with the lowest held-out negative ELBO is kept (label-free) and trained on.
    # At N=6 model seed 2 the model's own init collapsed (held-out -ELBO 4.53, CAST 0.62)
    # where five other inits reached 1.23-1.40 and CAST 0.940-0.944, in the ELBO's order
    # (CAST-L 0.935; benchmarks/README.md 3p, 3q). Costs the first fit's iVAE updates this many
    # times over. Needs val_fraction > 0 and a first fit of at least 20 episodes (a smaller one
    # has no held-out split: it warns and trains one init).
    inv_restarts: int = 3
    # Latent orientation: flip each agent's latent so that raising it raises the return, as
    # read by orient_reference (a label-free way to fix the per-agent sign).
    orient_latent: bool = True
    # What "raising the latent raises the return" is read from (ours): "decoder" (the slope of
    # the decoder's team reward) or "r_tilde" (the covariance of agent n's latent mean with its
    # own Phi_trans output r_tilde_n). Default "r_tilde": at N=15 nonlinear the decoder's slope
    # flipped 12 of 15 agents after the switch to the standardised map, the r_tilde rule none;
    # at N=3 and N=6 both rules gave identical rows (benchmarks/README.md 3m).
    orient_reference: str = "r_tilde"
    # Agent alignment (ours): r_tilde and r are identifiable only up to per-agent offsets
    # (offsets summing to 0 leave L_trans unchanged) and per-agent monotone maps. With
    # align_agents, every agent's r_tilde gets the same mean (shifts summing to 0, so the sum
    # over agents still explains Q) and every agent's latent is standardised on the fit data,
    # so one agent's rewards are comparable with another's (symmetric-agents convention).
    align_agents: bool = True
    # Which network's mean of the latent r_t^n is redistributed for policy learning: "phi_f"
    # (the default: the prior of Eq. 3, Fig. 2's "individual reward predictor", which reads
    # only C^n * o_t^n and a_t^n, so Phi_trans's error on r_tilde does not reach it) or
    # "phi_enc" (the encoder, which also reads r_tilde_t; the paper's choice for the policy,
    # Sec. 2.3). individual_rewards() reads phi_enc unless told otherwise. On random-policy
    # episodes the prior ranked the true rewards better than the encoder, or within 0.004 of
    # it, on every benchmark row with both (benchmarks/README.md 3k, 3l, 3o, 3q), and under
    # rank-Gauss r_tilde far better at N=3 (nonlinear 0.855 vs 0.598, linear 0.960 vs 0.819,
    # CAST-L 0.537 / 0.775; 3q).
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
