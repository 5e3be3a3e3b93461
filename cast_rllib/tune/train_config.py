"""``cast-rllib train --config FILE.yaml --set section.key=value``: the sections of a sweep YAML
(``ppo``, ``redistribution``, ``baselines``, ``rllib``, ``env_config``) for one run, validated
by the sweep schema itself (the run is checked as a one-trial sweep).

A train config holds those sections only: the run's axes and budget are ``train``'s flags
(``--method``, ``--n-predators``, ``--variant``, ``--seed``, ``--sign``, ``--iterations``).
``--set`` overrides (:mod:`~cast_rllib.tune.overrides`, the language ``sweep`` and ``submit``
take too) apply over the file, in order (``--set ppo.lr=3e-4``,
``--set env_config.prey_policy=random``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cast_rllib.tune.overrides import apply_sets, sets_label
from cast_rllib.tune.schema import SECTIONS, SweepConfigError, parse_sweep, read_mapping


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
    data = apply_sets(data, sets, SECTIONS, sections_only=True)
    source = " ".join(([str(path)] if path is not None else []) + ([sets_label(sets)] if sets
                                                                   else [])) or "<flags>"
    return data, source


def check_train_run(axes: dict[str, Any], iterations: int, sections: dict[str, Any],
                    source: str) -> None:
    """Validate one run's sections exactly as a sweep's (same schema code): a one-trial
    sweep with ``axes``. Raises :class:`SweepConfigError` naming the key and ``source``."""
    parse_sweep({"name": "train", "grid": {k: [v] for k, v in axes.items()},
                 "iterations": iterations, **sections}, source=source)
