"""What an MLflow run of this platform is called and tagged with, and how a nested config
becomes MLflow params (the MLflow conventions where they exist: ``mlflow.runName``,
``mlflow.parentRunId``, ``mlflow.source.git.commit``)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_PARENT_RUN_ID, MLFLOW_SOURCE_NAME
from mlflow.utils.validation import (MAX_ENTITY_KEY_LENGTH, MAX_PARAM_VAL_LENGTH,
                                     MAX_PARAMS_TAGS_PER_BATCH)

TAG_AXES = ("method", "n_predators", "variant", "seed", "sign")
TRUNCATED = "...[truncated]"

__all__ = ["MLFLOW_GIT_COMMIT", "MLFLOW_PARENT_RUN_ID", "MLFLOW_SOURCE_NAME",
           "MAX_PARAMS_TAGS_PER_BATCH", "TAG_AXES", "axis_tags", "flat_params", "plain",
           "run_name", "version_tags"]


def run_name(axes: Mapping[str, Any]) -> str:
    """``cast N=3 nonlinear seed 0 sign +1``: the run's method and axes, in ``TAG_AXES``
    order (those present)."""
    parts = [str(axes["method"])] if "method" in axes else []
    if "n_predators" in axes:
        parts.append(f"N={axes['n_predators']}")
    if "variant" in axes:
        parts.append(str(axes["variant"]))
    if "seed" in axes:
        parts.append(f"seed {axes['seed']}")
    if "sign" in axes:
        parts.append(f"sign {int(axes['sign']):+d}")
    return " ".join(parts)


def axis_tags(axes: Mapping[str, Any]) -> dict[str, str]:
    """The axes as tags (what the report and the run table filter on)."""
    return {k: str(axes[k]) for k in TAG_AXES if k in axes}


def version_tags() -> dict[str, str]:
    """Package, git commit (``unknown`` outside a checkout), Ray and torch versions."""
    import importlib.metadata

    import ray
    import torch

    from cast_rllib.tracking.store import git_commit

    try:
        package = importlib.metadata.version("cast_rllib")
    except importlib.metadata.PackageNotFoundError:
        package = "unknown"
    commit = git_commit()
    return {"cast_rllib_version": package, MLFLOW_GIT_COMMIT: commit, "git_commit": commit,
            "ray_version": ray.__version__, "torch_version": torch.__version__.split("+")[0]}


def plain(value: Any) -> Any:
    """``value`` as plain YAML/JSON data: tuples -> lists, numpy scalars -> Python numbers,
    anything else that is not a number, string, bool or None (a callable) -> its ``str``."""
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        return value.item()
    return str(value)


def _param_value(value: Any) -> str:
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, list) or value is None or isinstance(value, bool):
        return json.dumps(value)
    return str(value)


def flat_params(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested ``config`` as ``{"ppo.lr": "0.0001", ...}`` (lists, booleans and None as JSON;
    an empty mapping is left out). Values longer than MLflow's 6000 characters are cut and
    marked; keys over its 250 are refused (a bug here, not in the data)."""
    out: dict[str, str] = {}
    for key, value in plain(config).items():
        name = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            out.update(flat_params(value, name))
            continue
        if len(name) > MAX_ENTITY_KEY_LENGTH:
            raise ValueError(f"MLflow param key {name[:60]!r}... is over "
                             f"{MAX_ENTITY_KEY_LENGTH} characters")
        text = _param_value(value)
        if len(text) > MAX_PARAM_VAL_LENGTH:
            text = text[:MAX_PARAM_VAL_LENGTH - len(TRUNCATED)] + TRUNCATED
        out[name] = text
    return out
