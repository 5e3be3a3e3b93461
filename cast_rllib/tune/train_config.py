"""``cast-rllib train --config FILE.yaml --set section.key=value``: the sections of a sweep YAML
(``ppo``, ``redistribution``, ``baselines``, ``rllib``, ``env_config``) for one run, validated
by the sweep schema itself (the run is checked as a one-trial sweep).

A train config holds those sections only: the run's axes and budget are ``train``'s flags
(``--method``, ``--n-predators``, ``--variant``, ``--seed``, ``--sign``, ``--iterations``).
``--set`` overrides apply over the file, in order; the value is parsed as JSON, else as a
YAML scalar (``--set ppo.lr=3e-4``, ``--set ppo.hidden=[128,128]``,
``--set redistribution.decomposer.batch_size=16``, ``--set env_config.prey_policy=random``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from cast_rllib.tune.schema import SECTIONS, SweepConfigError, parse_sweep, read_mapping


def parse_set(item: str) -> tuple[list[str], Any]:
    """``"section.key=value"`` -> ``(["section", "key"], value)``; a clear error otherwise."""
    path, sep, text = item.partition("=")
    keys = path.strip().split(".")
    if not sep or len(keys) < 2 or not all(keys):
        raise SweepConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE with SECTION one "
                               f"of {list(SECTIONS)}, e.g. redistribution.fit_every=5")
    if keys[0] not in SECTIONS:
        raise SweepConfigError(f"--set {item!r}: unknown section {keys[0]!r}; allowed: "
                               f"{list(SECTIONS)}")
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as err:
            raise SweepConfigError(f"--set {item!r}: value is neither JSON nor YAML "
                                   f"({err})") from None
    return keys, value


def apply_sets(data: dict[str, Any], items: Sequence[str]) -> dict[str, Any]:
    """``data`` with every ``--set`` item applied (nested mappings created as needed)."""
    out = json.loads(json.dumps(data))  # a deep copy of plain YAML data
    for item in items:
        keys, value = parse_set(item)
        node = out
        for depth, key in enumerate(keys[:-1]):
            child = node.setdefault(key, {})
            if not isinstance(child, dict):
                raise SweepConfigError(f"--set {item!r}: {'.'.join(keys[:depth + 1])} is "
                                       f"{child!r}, not a mapping")
            node = child
        node[keys[-1]] = value
    return out


def load_train_sections(path: str | Path | None,
                        sets: Sequence[str] = ()) -> tuple[dict[str, dict[str, Any]], str]:
    """``(sections, source)``: the file's sections with the ``--set`` items applied, and the
    label that errors name (the file, and the overrides)."""
    data = read_mapping(path, "train config") if path is not None else {}
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise SweepConfigError(
            f"{path}: unknown key(s) {unknown}; a train config holds the sections "
            f"{list(SECTIONS)} (the axes and iterations are train's flags, e.g. --method, "
            "--n-predators, --iterations)")
    data = apply_sets(data, sets)
    source = " ".join([str(path)] if path is not None else []
                      + [f"--set {item}" for item in sets]) or "<flags>"
    return data, source


def check_train_run(axes: dict[str, Any], iterations: int, sections: dict[str, Any],
                    source: str) -> None:
    """Validate one run's sections exactly as a sweep's (same schema code): a one-trial
    sweep with ``axes``. Raises :class:`SweepConfigError` naming the key and ``source``."""
    parse_sweep({"name": "train", "grid": {k: [v] for k, v in axes.items()},
                 "iterations": iterations, **sections}, source=source)
