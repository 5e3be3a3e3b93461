"""Ray Tune sweeps over methods, agent counts, variants, seeds and signs."""

from cast_rllib.tune.schema import SweepConfig, SweepConfigError, load_sweep, parse_sweep

__all__ = ["SweepConfig", "SweepConfigError", "load_sweep", "parse_sweep", "run_sweep"]


def run_sweep(*args, **kwargs):
    from cast_rllib.tune.runner import run_sweep as _run

    return _run(*args, **kwargs)
