"""``RedistributionConfig``: the options of the reward-redistribution connector, and what a
run of them needs from Ray (``fit_worker_bundle``).

It owns the fit budget (decision "fit-budget"): ``trans_steps``, ``inv_steps`` and
``fit_batch_size`` go to every fit; the decomposer's own config holds none of it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from cast_rllib.configuration import check_field_types, check_keys
from cast_rllib.connectors.methods import (ENV_VECTOR_METHODS, LEARNED, check_decomposer_options,
                                        check_method)

# decomposer options that are this config's (the fit budget, the sign) -> its key
OWNED_KEYS = {"batch_size": "fit_batch_size", "trans_steps": "trans_steps",
              "inv_steps": "inv_steps", "steps": "trans_steps", "sign": "sign"}


FIT_DEVICES = ("cpu", "cuda", "auto")
REWARD_MAPS = ("none", "rank_gauss", "r_tilde", "transformed")
# The policy-side reward of a method whose reward_map is not set: (reward_map, ramp). CAST
# hands PPO over from its latent to Phi_trans's r_tilde over iterations 400-500 (0.8-1.0M env
# steps at 2000 per iteration); every other method keeps its own scale. Decision "reward-map".
DEFAULT_REWARD_MAPS: dict[str, tuple[str, tuple[int, int] | None]] = {
    "cast": ("transformed", (400, 500))}
# The fit budget of a method whose trans_steps / fit_batch_size are not set: (updates per fit,
# episodes per minibatch). CAST's (and CAST-L's, CA-T's) 80 of 64 (decision "fit-budget");
# STAS the STAS code's 50 of 256 (STAS/configs/STAS_MPE.py:27,33; decision "stas-network").
DEFAULT_FIT_BUDGET = (80, 64)
METHOD_FIT_BUDGETS: dict[str, tuple[int, int]] = {"stas": (50, 256)}
DEFAULT_FIT_EVERY = 10  # iterations between fits up to N = 10 agents (decision "fit-budget")


def default_fit_every(n_agents: int) -> int:
    """The default cadence: ``max(10, N)`` iterations. A fit's cost grows with the agents per
    episode a little faster than a PPO iteration's, so at N=15 a fit outlasts 10 iterations
    and the learner would wait for it at every swap (decision "fit-budget")."""
    return max(DEFAULT_FIT_EVERY, int(n_agents))


@dataclass
class RedistributionConfig:
    """Options of :class:`RewardRedistribution` (paper values marked; the rest is ours). It
    owns the fit budget: ``trans_steps``, ``inv_steps`` (the warm-up fit's own) and
    ``fit_batch_size`` go to every fit, the decomposer's config holds none (decision
    "fit-budget")."""

    method: str = "cast"
    sign: int = 1  # policy-side sign of learned rewards (paper 2.4: try both)
    # Paper: up to 2e6 trajectories. None: every episode of a 2M-step run at N=3 (80k), 240k
    # agent-episodes at larger N (40k at N=6, 16k at N=15; at least 10k); decision
    # "buffer-size".
    buffer_size: int | None = None
    warmup_episodes: int = 160  # paper I.4: 4e3 warm-up time steps = 160 episodes of 25
    # Iterations between fits (Algorithm 1's M; Table A3's value is lost). None: max(10, N),
    # so that a fit (its cost grows with N) fits in the window; decision "fit-budget".
    fit_every: int | None = None
    # Phi_trans / Phi_inv updates per fit (Table A3: 50 / 60); ours 80 / 30, the same cost,
    # more of it on the model of Q; decision "fit-budget". None: the method's
    # (METHOD_FIT_BUDGETS: STAS 50, the STAS code's; else 80).
    trans_steps: int | None = None
    inv_steps: int = 30
    # Warm-up fit (ours; the paper's code base waits for a full buffer before PPO's first
    # update): the first fit's Phi_trans / Phi_inv updates (None: trans_steps / inv_steps), on
    # the warmup_episodes collected under the initial policy. Until it is swapped in, PPO
    # learns from the env's episodic reward.
    warmup_trans_steps: int | None = None
    warmup_inv_steps: int | None = None
    seed: int = 0
    decomposer: dict[str, Any] = field(default_factory=dict)  # e.g. CASTConfig overrides
    # The policy-side shape of a learned reward: "none" (the decomposer's own scale; CAST: the
    # prior's standardised latent), a per-agent monotone map of the redistributed reward
    # refitted label-free on the buffer's latest reward_map_episodes at each swap of the model,
    # "rank_gauss" (onto N(0, 1)) or "r_tilde" (onto the quantiles of the agent's own Phi_trans
    # r_tilde, CAST's methods only: the latent's order, the return's magnitudes), or
    # "transformed" (Phi_trans's r_tilde itself, CAST-L's reward, CAST's methods only). None:
    # the method's default (DEFAULT_REWARD_MAPS, with its ramp unless reward_map_ramp is set:
    # CAST "transformed" over iterations 400-500; others "none"). Decision "reward-map".
    reward_map: str | None = None
    reward_map_episodes: int = 2000
    # A ramp onto reward_map: [start, end] iterations; before start PPO learns from the
    # decomposer's own scale, after end from reward_map's, in between from the linear blend
    # (1 - w) * own + w * mapped, w = (iteration - start) / (end - start). None: reward_map
    # from the first swap on (or the method's default ramp, when reward_map is None too).
    # Decision "reward-map".
    reward_map_ramp: tuple[int, ...] | None = None
    # CAST's inputs (cast, cast_l, ca_t): the log lengths of the 2-D vectors the env declares
    # in its observations (``observation_vectors()``; Predator-Prey: relative positions and
    # velocities) beside the observation, unless ``decomposer.obs_vectors`` is set; False: the
    # paper's inputs only. Decision "obs-vectors".
    env_obs_vectors: bool = True
    # Episodes per minibatch of each fit. Paper I.4: 512; ours 64, so that a fit's 110 updates
    # fit in the fit_every window on the core that sampling leaves idle (decision
    # "fit-budget"). None: the method's (METHOD_FIT_BUDGETS: STAS 256, the STAS code's).
    fit_batch_size: int | None = None
    checkpoint_buffer: bool = True  # put the buffer in checkpoints (exact resume)
    # Background fits (decision "background-fit"): the fit started at iteration k runs in a
    # FitWorker Ray actor on a copy of the buffer as of iteration k -- on the core that
    # sampling leaves idle -- and is swapped in at iteration k + fit_every (waiting for it if
    # it has not finished), when the next one starts. The swap points are fixed in
    # iterations, so runs stay reproducible and checkpoints resume exactly. False: every fit
    # runs in the learner, blocking it.
    async_fit: bool = True
    async_fit_threads: int = 1  # torch intra-op threads of the fit worker
    async_fit_cpus: float = 1.0  # CPUs Ray reserves for the fit worker
    # Where fits run: "cpu", "cuda" (a GPU; in the background, async_fit_gpus of it are
    # reserved in the trial's placement group, on this machine or a cluster's GPU node) or
    # "auto" (a GPU where the fit sees one, else the CPU). The model comes back to the CPU for
    # the redistribution, and a state saved on one device loads on the other.
    fit_device: str = "cpu"
    async_fit_gpus: float = 0.0  # GPUs Ray reserves for the fit worker
    # Readiness (decision "readiness"): PPO keeps the env's episodic reward until a fitted
    # model's held-out R^2 of Q (``val_r2_trans``, label-free) reaches this; from then on the
    # redistributed reward. None: redistribute from the first fit on. A fit without a
    # held-out split (< 20 episodes) scores NaN (not ready); a decomposer that reports no
    # score (STAS) is not gated.
    ready_r2: float | None = None

    def __post_init__(self) -> None:
        check_field_types(self, "reward-redistribution key")
        if not isinstance(self.decomposer, dict):
            raise ValueError(f"reward-redistribution key 'decomposer' must be a mapping of "
                             f"decomposer options, got {self.decomposer!r}")
        owned = sorted(set(self.decomposer) & set(OWNED_KEYS))
        if owned:
            raise ValueError("; ".join(
                f"reward-redistribution key 'decomposer' sets {key!r}, which this config owns: "
                f"set the reward-redistribution key {OWNED_KEYS[key]!r} instead" for key in owned))
        check_method(self.method)
        check_decomposer_options(self.method, self.decomposer)
        steps, episodes = METHOD_FIT_BUDGETS.get(self.method, DEFAULT_FIT_BUDGET)
        self.trans_steps = steps if self.trans_steps is None else self.trans_steps
        self.fit_batch_size = episodes if self.fit_batch_size is None else self.fit_batch_size
        if self.sign not in (1, -1):
            raise ValueError(f"sign must be +1 or -1, got {self.sign!r}")
        if int(self.fit_batch_size) < 1:
            raise ValueError(f"fit_batch_size must be >= 1, got {self.fit_batch_size!r}")
        if not self.async_fit_cpus > 0:
            raise ValueError(f"async_fit_cpus must be > 0, got {self.async_fit_cpus!r}")
        if self.reward_map is None:
            self.reward_map, ramp = DEFAULT_REWARD_MAPS.get(self.method, ("none", None))
            if self.reward_map_ramp is None:
                self.reward_map_ramp = ramp
        if self.reward_map not in REWARD_MAPS:
            raise ValueError(f"reward_map must be one of {REWARD_MAPS}, got {self.reward_map!r}")
        reads_trans = self.reward_map in ("r_tilde", "transformed")
        if reads_trans and self.method not in ENV_VECTOR_METHODS:
            raise ValueError(f"reward_map={self.reward_map!r} reads CAST's Phi_trans output; "
                             f"method {self.method!r} has none (use 'rank_gauss' or 'none')")
        if self.reward_map_ramp is not None:
            ramp = tuple(int(v) for v in self.reward_map_ramp)
            if len(ramp) != 2 or not 0 <= ramp[0] <= ramp[1]:
                raise ValueError(f"reward_map_ramp must be [start, end] iterations with 0 <= "
                                 f"start <= end, got {list(self.reward_map_ramp)!r}")
            if self.reward_map == "none":
                raise ValueError("reward_map_ramp ramps onto reward_map, which is 'none': set "
                                 "reward_map ('rank_gauss', 'r_tilde' or 'transformed') or drop "
                                 "the ramp")
            self.reward_map_ramp = ramp
        if self.fit_device not in FIT_DEVICES:
            raise ValueError(f"fit_device must be one of {FIT_DEVICES}, got {self.fit_device!r}")
        if not 0 <= float(self.async_fit_gpus):
            raise ValueError(f"async_fit_gpus must be >= 0, got {self.async_fit_gpus!r}")
        if self.async_fit and self.fit_device == "cuda" and not self.async_fit_gpus > 0:
            raise ValueError("fit_device='cuda' fits in a background worker that Ray gives a "
                             "GPU only if it reserves one: set async_fit_gpus (e.g. 1), or "
                             "async_fit=False to fit in the learner's process")
        if self.fit_device == "cpu" and self.async_fit_gpus > 0:
            raise ValueError(f"async_fit_gpus={self.async_fit_gpus:g} reserves a GPU that "
                             "fit_device='cpu' never uses: set fit_device 'cuda' or 'auto'")
        if self.ready_r2 is not None and not -1.0 < float(self.ready_r2) <= 1.0:
            raise ValueError(f"ready_r2 must be None or in (-1, 1], got {self.ready_r2!r}")
        for name in ("buffer_size", "fit_every", "async_fit_threads", "reward_map_episodes"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("warmup_trans_steps", "warmup_inv_steps"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be None or >= 0, got {getattr(self, name)!r}")
        for name in ("warmup_episodes", "trans_steps", "inv_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> "RedistributionConfig":
        values = dict(values or {})
        check_keys(cls, values, "reward-redistribution key")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def fit_worker_bundle(method: str, redistribution: dict[str, Any] | None
                      ) -> dict[str, float] | None:
    """The placement-group bundle that a run of ``method`` with these redistribution options
    needs for its background fit worker (``None``: it starts none)."""
    if method not in LEARNED:
        return None
    cfg = RedistributionConfig.from_dict({**(redistribution or {}), "method": method})
    if not cfg.async_fit:
        return None
    bundle = {"CPU": float(cfg.async_fit_cpus)}
    if cfg.async_fit_gpus > 0:
        bundle["GPU"] = float(cfg.async_fit_gpus)
    return bundle
