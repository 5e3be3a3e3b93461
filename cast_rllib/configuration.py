"""Building config dataclasses from plain dicts (YAML, RLlib env_config) with clear errors."""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any

import numpy as np


def check_keys(cls: type, values: Mapping[str, Any], label: str) -> None:
    """Raise ``ValueError`` naming the keys of ``values`` that ``cls`` has no field for."""
    allowed = sorted(f.name for f in dataclasses.fields(cls))
    unknown = sorted(set(values) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {label}(s) {unknown}; allowed: {allowed}")


ANY = object()  # in a ``removed`` table: the field never took effect (any saved value loads)


def without_removed(values: Mapping[str, Any], removed: Mapping[str, tuple[Any, str]],
                    label: str, saved: bool = False) -> dict[str, Any]:
    """``values`` without the fields ``removed`` from ``label`` (name -> (the value it is now
    fixed at, or ``ANY``; where the setting is now)). A new config sets none of them; a saved
    one (``saved``: the migration of an earlier version's state) loads where each holds its
    fixed value. Anything else raises ``ValueError`` naming the setting."""
    out = dict(values)
    for name in sorted(set(out) & set(removed)):
        value, (fixed, where) = out.pop(name), removed[name]
        if saved and (fixed is ANY or value == fixed):
            continue
        raise ValueError(f"this state was saved with {label}.{name}={value!r}, a setting this "
                         f"version no longer has ({where})" if saved else
                         f"{label} has no {name!r} any more: {where}")
    return out


def check_field_types(instance: Any, label: str) -> None:
    """Raise ``ValueError`` naming the first field of the dataclass ``instance`` whose value
    does not have its annotated type. Checked: ``int`` (not ``bool``), ``float`` (an ``int``
    passes), ``bool``, ``str``, ``tuple[int, ...]`` and ``X | None`` of those; other
    annotations (``Any``, ``dict``, callables) are left to the field's own checks."""
    hints = typing.get_type_hints(type(instance))
    for f in dataclasses.fields(instance):
        value, hint = getattr(instance, f.name), hints.get(f.name)
        if not _has_type(value, hint):
            raise ValueError(f"{label} {f.name!r} must be {_type_name(hint)}, got {value!r}")


def _has_type(value: Any, hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_has_type(value, arg) for arg in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, (bool, np.bool_))
    if hint is int:
        return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if hint is float:
        return isinstance(value, (int, float, np.integer, np.floating)) \
            and not isinstance(value, (bool, np.bool_))
    if hint is str:
        return isinstance(value, str)
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis and args[0] is int:
            return isinstance(value, (tuple, list)) and all(_has_type(v, int) for v in value)
    return True  # not checked here


def _type_name(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(arg) for arg in typing.get_args(hint))
    if hint is type(None):
        return "null"
    if origin is tuple:
        return "a list of integers"
    return {int: "an integer", float: "a number", bool: "true or false",
            str: "a string"}.get(hint, str(hint))
