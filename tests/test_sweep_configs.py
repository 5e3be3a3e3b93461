"""The sweep YAMLs of tune_configs/ load and validate; the schema's extra grid points and
concurrency cap (fast: nothing starts Ray)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cast_rllib.tune import SweepConfigError, load_sweep, parse_sweep

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "tune_configs").glob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_every_sweep_yaml_loads_and_builds_its_trials(path) -> None:
    sweep = load_sweep(path)  # validates every section and builds each trial's config
    assert sweep.trials() and sweep.name == path.stem


def test_figure3_is_the_papers_comparison() -> None:
    sweep = load_sweep(ROOT / "tune_configs" / "figure3.yaml")
    trials = sweep.trials()
    methods = {"cast", "stas", "qmix", "coma", "sqddpg", "gt", "episodic"}
    assert {t["method"] for t in trials} == methods
    plus = [t for t in trials if t["sign"] == 1]
    assert len(plus) == len(methods) * 2 * 3  # 2 variants x 3 seeds
    minus = sorted((t["method"], t["variant"], t["seed"]) for t in trials if t["sign"] == -1)
    assert minus == [(m, v, 0) for m in ("cast", "stas") for v in ("linear", "nonlinear")]
    assert sweep.iterations == 500 and sweep.max_concurrent == 1
    assert sweep.ppo["evaluation_interval"] == 10 and sweep.ppo["evaluation_episodes"] == 30
    big = load_sweep(ROOT / "tune_configs" / "figure3_2m.yaml")
    assert big.iterations == 1000 and big.max_concurrent is None and big.trials() == trials
    n6 = load_sweep(ROOT / "tune_configs" / "figure3_n6.yaml").trials()
    assert {(t["method"], t["n_predators"], t["variant"]) for t in n6} == {
        (m, 6, "nonlinear") for m in ("cast", "stas", "qmix", "gt", "episodic")}
    assert len(n6) == 5 * 2


def test_extra_grid_points_take_the_grids_other_axes() -> None:
    sweep = parse_sweep({"name": "x", "grid": {"method": ["cast", "gt"], "seed": [0, 1]},
                         "also": [{"sign": [-1]}, {"method": ["cast"], "seed": [0]}]})
    assert [(t["method"], t["seed"], t["sign"]) for t in sweep.trials()] == [
        ("cast", 0, 1), ("cast", 1, 1), ("gt", 0, 1), ("gt", 1, 1),
        ("cast", 0, -1), ("cast", 1, -1)]  # gt has one sign; duplicates dropped
    for bad, match in (({"also": {"sign": [-1]}}, "'also' must be a list"),
                       ({"also": [{"seeds": [0]}]}, r"unknown also\[0\] axis"),
                       ({"also": [{"method": ["castt"]}]}, r"also\[0\].method value 'castt'"),
                       ({"also": [{"seed": []}]}, r"also\[0\].seed must be a non-empty list"),
                       ({"max_concurrent": 0}, "'max_concurrent' must be a positive integer")):
        with pytest.raises(SweepConfigError, match=match):
            parse_sweep({"name": "x", "grid": {"method": ["cast"]}, **bad})
