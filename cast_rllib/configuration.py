"""Building config dataclasses from plain dicts (YAML, RLlib env_config) with clear errors."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any


def check_keys(cls: type, values: Mapping[str, Any], label: str) -> None:
    """Raise ``ValueError`` naming the keys of ``values`` that ``cls`` has no field for."""
    allowed = sorted(f.name for f in dataclasses.fields(cls))
    unknown = sorted(set(values) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {label}(s) {unknown}; allowed: {allowed}")
