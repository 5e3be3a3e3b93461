"""The ``--set KEY.PATH=VALUE`` override language of ``train``, ``sweep`` and ``submit``.

Each item sets one key of the YAML it overrides, in order; a dotted path reaches into nested
mappings (created as needed) and the value is parsed as JSON, else as a YAML scalar
(``--set ppo.lr=3e-4``, ``--set ppo.hidden=[128,128]``, ``--set grid.seed=[0,1,2]``,
``--set redistribution.ready_r2=null``). ``train`` takes the sections of a sweep YAML only
(``SECTION.KEY=VALUE``); ``sweep`` and ``submit`` take any key of a sweep YAML. The result is
then validated by the sweep schema, whose errors name the ``--set`` items.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import yaml

from cast_rllib.tune.errors import SweepConfigError


def parse_set(item: str, allowed: Sequence[str], sections_only: bool = False
              ) -> tuple[list[str], Any]:
    """``"key.sub=value"`` -> ``(["key", "sub"], value)``; the first key must be one of
    ``allowed`` (``sections_only``: a key inside one of them); a clear error otherwise."""
    path, sep, text = item.partition("=")
    keys = path.strip().split(".")
    form = "SECTION.KEY=VALUE" if sections_only else "KEY[.KEY...]=VALUE"
    if not sep or not all(keys) or (sections_only and len(keys) < 2):
        raise SweepConfigError(f"--set {item!r}: expected {form} with {form.split('.')[0]} "
                               f"one of {list(allowed)}, e.g. redistribution.fit_every=5")
    if keys[0] not in allowed:
        what = "section" if sections_only else "key"
        raise SweepConfigError(f"--set {item!r}: unknown {what} {keys[0]!r}; allowed: "
                               f"{list(allowed)}")
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as err:
            raise SweepConfigError(f"--set {item!r}: value is neither JSON nor YAML "
                                   f"({err})") from None
    return keys, value


def apply_sets(data: dict[str, Any], items: Sequence[str], allowed: Sequence[str],
               sections_only: bool = False) -> dict[str, Any]:
    """``data`` with every ``--set`` item applied (nested mappings created as needed)."""
    out = json.loads(json.dumps(data))  # a deep copy of plain YAML data
    for item in items:
        keys, value = parse_set(item, allowed, sections_only)
        node = out
        for depth, key in enumerate(keys[:-1]):
            child = node.setdefault(key, {})
            if not isinstance(child, dict):
                raise SweepConfigError(f"--set {item!r}: {'.'.join(keys[:depth + 1])} is "
                                       f"{child!r}, not a mapping")
            node = child
        node[keys[-1]] = value
    return out


def sets_label(items: Sequence[str]) -> str:
    """How errors name the ``--set`` items."""
    return " ".join(f"--set {item}" for item in items)
