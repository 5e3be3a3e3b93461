"""The error a sweep YAML, a train config or a ``--set`` item raises when it does not fit."""

from __future__ import annotations


class SweepConfigError(ValueError):
    """A sweep YAML (or one of its overrides) that does not match the schema."""
