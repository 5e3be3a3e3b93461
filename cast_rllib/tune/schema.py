"""Sweep configs: YAML files validated against a schema on load (BenchMARL-style declarative).

A sweep YAML has these keys (only ``name`` and ``grid`` are required)::

    name: smoke                      # MLflow experiment name and Tune run directory
    grid:                            # axes; every combination is one trial
      method: [cast, episodic]       # cast cast_l ca_t gt gt_trans gt_team gt_rank episodic ...
      n_predators: [3]
      variant: [nonlinear]           # linear | nonlinear
      seed: [0, 1]
      sign: [1, -1]                  # only methods with a learned reward get both signs
    also:                            # more grid points: partial grids over the grid's axes
      - {method: [cast], seed: [0], sign: [-1]}
    iterations: 5                    # training budget per trial (2000 env steps each)
    checkpoint_every: 1
    max_failures: 2                  # Tune FailureConfig: retries per trial
    cpus_per_trial: 1
    max_concurrent: 1                # trials at a time (default: as many as the CPUs allow)
    ppo: {...}                       # PPOSettings overrides (cast_rllib.algorithms)
    redistribution: {...}            # RedistributionConfig overrides (cast_rllib.connectors)
    rllib: {...}                     # AlgorithmConfig attribute overrides, passed through
    env_config: {...}                # extra PredatorPreyEnv keys (e.g. prey_policy)

Unknown keys, wrong types and empty axes raise :class:`SweepConfigError` naming the key and file.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cast_rllib.algorithms.registry import experiment_methods
from cast_rllib.algorithms.team import BASELINES
from cast_rllib.connectors.methods import GROUND_TRUTH, PASSTHROUGH
from cast_rllib.tune.errors import SweepConfigError
from cast_rllib.tune.overrides import apply_sets, sets_label

AXES = ("method", "n_predators", "variant", "seed", "sign")
AXIS_TYPES = {"method": str, "n_predators": int, "variant": str, "seed": int, "sign": int}
DEFAULT_AXES = {"n_predators": [3], "variant": ["nonlinear"], "seed": [0], "sign": [1]}
SIGNLESS = tuple(GROUND_TRUTH) + PASSTHROUGH + tuple(BASELINES)  # no learned reward sign
# pass-through sections: what every trial of a sweep (and a ``cast-rllib train``) trains with
SECTIONS = ("ppo", "redistribution", "baselines", "rllib", "env_config")


@dataclass
class SweepConfig:
    name: str
    grid: dict[str, list[Any]]
    # more grid points: partial grids whose missing axes take the main grid's values, e.g.
    # [{method: [cast, stas], seed: [0], sign: [-1]}] (the paper's sign search on one seed)
    also: list[dict[str, list[Any]]] = field(default_factory=list)
    iterations: int = 5
    checkpoint_every: int = 1
    max_failures: int = 2
    cpus_per_trial: float = 1.0
    max_concurrent: int | None = None  # trials at a time (None: as many as resources allow)
    ppo: dict[str, Any] = field(default_factory=dict)
    redistribution: dict[str, Any] = field(default_factory=dict)
    baselines: dict[str, Any] = field(default_factory=dict)  # {qmix: {...}, coma: ..., sqddpg: ...}
    rllib: dict[str, Any] = field(default_factory=dict)
    env_config: dict[str, Any] = field(default_factory=dict)
    source: str = "<dict>"
    # not a YAML key: trials finished elsewhere (``without``), left out of ``trials()``
    skip: tuple[tuple[Any, ...], ...] = ()

    def trials(self) -> list[dict[str, Any]]:
        """The expanded grid: one dict of axis values per trial (sign collapsed to +1 for
        methods without a learned reward; duplicates removed, order preserved)."""
        axes = {**DEFAULT_AXES, **self.grid}
        seen, out = set(), []
        for grid in [axes] + [{**axes, **extra} for extra in self.also]:
            for values in itertools.product(*(grid[a] for a in AXES)):
                trial = dict(zip(AXES, values))
                if trial["method"] in SIGNLESS:
                    trial["sign"] = 1
                key = tuple(trial.values())
                if key not in seen and key not in self.skip:
                    seen.add(key)
                    out.append(trial)
        return out

    def without(self, done: Sequence[dict[str, Any]]) -> SweepConfig:
        """This sweep less the trials in ``done`` (dicts of the ``AXES``, e.g. the finished
        trials of committed results), so that a sweep spread over machines runs the rest."""
        keys = {tuple(trial[a] for a in AXES) for trial in done}
        return dataclasses.replace(self, skip=tuple(sorted(set(self.skip) | keys, key=str)))

    def trial_settings(self) -> dict[str, Any]:
        """The settings every trial shares (go into each trial's config)."""
        return {"iterations": self.iterations, **{k: getattr(self, k) for k in SECTIONS}}


def sweep_keys() -> list[str]:
    """The keys a sweep YAML may hold."""
    return [f.name for f in dataclasses.fields(SweepConfig) if f.name not in ("source", "skip")]


def load_sweep(path: str | Path, overrides: dict[str, Any] | None = None,
               sets: Sequence[str] = ()) -> SweepConfig:
    """Load and validate a sweep YAML; ``overrides`` (``--override`` JSON) are merged over
    the file's top level, then the ``--set`` items apply in order."""
    data = _merge(read_mapping(path, "sweep config"), overrides or {})
    data = apply_sets(data, sets, sweep_keys())
    return parse_sweep(data, source=" ".join([str(path)] + ([sets_label(sets)] if sets else [])))


def read_mapping(path: str | Path, what: str) -> dict[str, Any]:
    """The YAML file ``path`` as a mapping (:class:`SweepConfigError` naming the file else)."""
    path = Path(path)
    if not path.exists():
        raise SweepConfigError(f"{path}: no such {what}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SweepConfigError(f"{path}: not valid YAML ({err})") from None
    if not isinstance(data, dict):
        raise SweepConfigError(f"{path}: the top level must be a mapping of keys")
    return data


def parse_sweep(data: dict[str, Any], source: str = "<dict>") -> SweepConfig:
    fields = {f.name: f for f in dataclasses.fields(SweepConfig)} 
    allowed = sorted(set(fields) - {"source", "skip"})
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise SweepConfigError(f"{source}: unknown key(s) {unknown}; allowed: {allowed}")
    for key in ("name", "grid"):
        if key not in data:
            raise SweepConfigError(f"{source}: missing required key {key!r}")
    if not isinstance(data["name"], str) or not data["name"].strip():
        raise SweepConfigError(f"{source}: 'name' must be a non-empty string")
    _check_grid(data["grid"], source, "grid")
    if "method" not in data["grid"]:
        raise SweepConfigError(f"{source}: grid.method is required")
    also = data.get("also", [])
    if not isinstance(also, list):
        raise SweepConfigError(f"{source}: 'also' must be a list of partial grids, got {also!r}")
    for k, extra in enumerate(also):
        _check_grid(extra, source, f"also[{k}]")
    if data.get("max_concurrent") is not None and (
            isinstance(data["max_concurrent"], bool) or not isinstance(data["max_concurrent"], int)
            or data["max_concurrent"] < 1):
        raise SweepConfigError(f"{source}: 'max_concurrent' must be a positive integer or null, "
                               f"got {data['max_concurrent']!r}")
    for key in ("iterations", "checkpoint_every", "max_failures"):
        if key in data and (isinstance(data[key], bool) or not isinstance(data[key], int)
                            or data[key] < (0 if key == "max_failures" else 1)):
            raise SweepConfigError(f"{source}: {key!r} must be a positive integer, "
                                   f"got {data[key]!r}")
    if "cpus_per_trial" in data and not (isinstance(data["cpus_per_trial"], (int, float))
                                         and data["cpus_per_trial"] > 0):
        raise SweepConfigError(f"{source}: 'cpus_per_trial' must be > 0")
    for key in SECTIONS:
        if key in data and not isinstance(data[key], dict):
            raise SweepConfigError(f"{source}: {key!r} must be a mapping, got {data[key]!r}")
    config = SweepConfig(**data, source=source)
    _check_settings(config)
    return config


def _check_grid(grid: Any, source: str, where: str) -> None:
    """A mapping of known axes to non-empty lists of values of the axis's type."""
    if not isinstance(grid, dict) or not grid:
        raise SweepConfigError(f"{source}: {where!r} must be a non-empty mapping of axes")
    bad_axes = sorted(set(grid) - set(AXES))
    if bad_axes:
        raise SweepConfigError(f"{source}: unknown {where} axis/axes {bad_axes}; "
                               f"allowed: {list(AXES)}")
    for axis, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SweepConfigError(f"{source}: {where}.{axis} must be a non-empty list, "
                                   f"got {values!r}")
        want = AXIS_TYPES[axis]
        for v in values:
            if isinstance(v, bool) or not isinstance(v, want):
                raise SweepConfigError(f"{source}: {where}.{axis} values must be "
                                       f"{want.__name__}, got {v!r}")
    _check_values(grid, source, where)


def _check_values(grid: dict[str, list[Any]], source: str, where: str = "grid") -> None:
    for m in grid.get("method", []):
        if m not in experiment_methods():
            raise SweepConfigError(f"{source}: {where}.method value {m!r} is not one of "
                                   f"{experiment_methods()}")
    for v in grid.get("variant", []):
        if v not in ("linear", "nonlinear"):
            raise SweepConfigError(f"{source}: {where}.variant value {v!r} is not "
                                   "linear/nonlinear")
    for s in grid.get("sign", []):
        if s not in (1, -1):
            raise SweepConfigError(f"{source}: {where}.sign value {s!r} is not +1/-1")
    for n in grid.get("n_predators", []):
        if n < 1:
            raise SweepConfigError(f"{source}: {where}.n_predators value {n!r} must be >= 1")


# env_config keys that the grid axes own (or that the harness fixes: the episodic reward),
# refused so that a trial's labels (tags, report) are what it trains
AXIS_ENV_KEYS = ("n_predators", "variant", "seed", "reward_mode")


def _check_settings(config: SweepConfig) -> None:
    """Let the training code validate the pass-through sections now, not mid-sweep."""
    owned = sorted(set(config.env_config) & set(AXIS_ENV_KEYS))
    if owned:
        raise SweepConfigError(f"{config.source}: env_config sets {owned}, which the grid axes "
                               "(n_predators, variant, seed) or the harness (reward_mode: "
                               "episodic) decide; set them in grid instead (cast-rllib train: "
                               "the --n-predators, --variant, --seed flags)")
    from cast_rllib.algorithms.ppo import _settings
    from cast_rllib.algorithms.registry import check_baseline_settings
    from cast_rllib.connectors import RedistributionConfig
    from cast_rllib.envs import PredatorPreyConfig

    try:
        _settings(config.ppo)
        # the decomposer's options are checked per trial, against its method's decomposer
        RedistributionConfig.from_dict({**config.redistribution, "method": "cast",
                                        "decomposer": {}})
        check_baseline_settings(config.baselines)
        PredatorPreyConfig.from_mapping(config.env_config)
    except ValueError as err:
        raise SweepConfigError(f"{config.source}: {err}") from None
    _check_trials(config)


def _check_trials(config: SweepConfig) -> None:
    """Build every trial's algorithm config, and its reward model once per (method, N), as
    the trials will (no Ray needed), so that a nested typo (``redistribution.decomposer``, an
    ``rllib`` attribute, an env option) fails now, naming the trial."""
    from cast_rllib.tune.resolved import build_decomposer
    from cast_rllib.tune.trainable import build_trial_config

    settings, seen = config.trial_settings(), set()
    for trial in config.trials():
        key = (trial["method"], trial["n_predators"], trial["variant"])
        if key in seen:  # the seed and sign change no setting's validity
            continue
        seen.add(key)
        label = ", ".join(f"{k}={v}" for k, v in trial.items())
        try:
            build_trial_config({"trial": trial, "settings": settings})
            build_decomposer(trial, settings)
        except (ValueError, TypeError) as err:
            raise SweepConfigError(f"{config.source}: trial ({label}): {err}") from None


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def describe_differences(saved: Any, now: Any, where: str = "") -> list[str]:
    """Every difference of two nested settings, as ``"a.b: old -> new"`` (added / removed
    keys named; a changed trial list counted)."""
    if isinstance(saved, dict) and isinstance(now, dict):
        out = []
        for key in sorted(set(saved) | set(now), key=str):
            if key not in now:
                out.append(f"{where}{key} removed (was {saved[key]!r})")
            elif key not in saved:
                out.append(f"{where}{key} added ({now[key]!r})")
            else:
                out += describe_differences(saved[key], now[key], f"{where}{key}.")
        return out
    if saved != now:
        label = where[:-1] if where.endswith(".") else where
        if label == "trials":
            return [f"grid: {len(saved)} trials stored, {len(now)} now"
                    if len(saved) != len(now) else "grid: other trials"]
        return [f"{label}: {saved!r} -> {now!r}"]
    return []
