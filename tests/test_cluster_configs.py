"""Cloud configs are validated, not run: Ray's cluster-launcher schema for ``cluster/aws.yaml``
and a structural (kubectl-style) schema for the KubeRay manifests."""

from __future__ import annotations

import copy
import subprocess
from pathlib import Path

import jsonschema
import pytest
import yaml
from ray.autoscaler._private.util import prepare_config, validate_config

CLUSTER = Path(__file__).resolve().parents[1] / "cluster"

_CONTAINER = {"type": "object", "required": ["name", "image", "resources"],
              "properties": {"name": {"type": "string"}, "image": {"type": "string"},
                             "resources": {"type": "object", "required": ["requests"]}}}
_POD = {"type": "object", "required": ["spec"], "properties": {"spec": {
    "type": "object", "required": ["containers"],
    "properties": {"containers": {"type": "array", "minItems": 1, "items": _CONTAINER}}}}}
_HEAD = {"type": "object", "required": ["rayStartParams", "template"],
         "properties": {"rayStartParams": {"type": "object",
                                           "additionalProperties": {"type": "string"}},
                        "template": _POD}}
_WORKER = {"type": "object",
           "required": ["groupName", "replicas", "minReplicas", "maxReplicas", "rayStartParams",
                        "template"],
           "properties": {**_HEAD["properties"], "groupName": {"type": "string"},
                          "replicas": {"type": "integer", "minimum": 0},
                          "minReplicas": {"type": "integer", "minimum": 0},
                          "maxReplicas": {"type": "integer", "minimum": 1}}}
_CLUSTER_SPEC = {"type": "object", "required": ["headGroupSpec", "workerGroupSpecs"],
                 "properties": {"rayVersion": {"const": "2.61.0"}, "headGroupSpec": _HEAD,
                                "workerGroupSpecs": {"type": "array", "items": _WORKER}}}
_META = {"type": "object", "required": ["name"], "properties": {"name": {"type": "string"}}}
SCHEMAS = {
    "RayCluster": {"type": "object", "required": ["apiVersion", "kind", "metadata", "spec"],
                   "properties": {"apiVersion": {"const": "ray.io/v1"}, "metadata": _META,
                                  "spec": _CLUSTER_SPEC}},
    "RayJob": {"type": "object", "required": ["apiVersion", "kind", "metadata", "spec"],
               "properties": {"apiVersion": {"const": "ray.io/v1"}, "metadata": _META,
                              "spec": {"type": "object",
                                       "required": ["entrypoint", "rayClusterSpec"],
                                       "properties": {"entrypoint": {"type": "string"},
                                                      "rayClusterSpec": _CLUSTER_SPEC}}}},
    "Deployment": {"type": "object", "required": ["apiVersion", "metadata", "spec"],
                   "properties": {"apiVersion": {"const": "apps/v1"}, "metadata": _META,
                                  "spec": {"type": "object",
                                           "required": ["selector", "template"],
                                           "properties": {"template": _POD}}}},
    "Service": {"type": "object", "required": ["apiVersion", "metadata", "spec"],
                "properties": {"apiVersion": {"const": "v1"}, "metadata": _META}},
}


def _documents():
    for path in sorted((CLUSTER / "kuberay").glob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            yield path.name, doc


def test_aws_config_passes_rays_cluster_schema() -> None:
    config = yaml.safe_load((CLUSTER / "aws.yaml").read_text())
    validate_config(prepare_config(copy.deepcopy(config)))
    bad = copy.deepcopy(config)
    bad["available_node_types"]["worker"]["min_wokers"] = 1  # a typo must be caught
    with pytest.raises(jsonschema.ValidationError, match="min_wokers"):
        validate_config(prepare_config(bad))


def test_aws_nodes_require_rays_token_and_mlflow_binds_loopback() -> None:
    """Every `ray start` of aws.yaml runs with token auth on a token file mounted on every
    node; the MLflow server binds 127.0.0.1 only."""
    config = yaml.safe_load((CLUSTER / "aws.yaml").read_text())
    token = "/home/ubuntu/.cast-rllib/ray_token"
    assert token in config["file_mounts"]
    commands = config["head_start_ray_commands"] + config["worker_start_ray_commands"]
    starts = [c for c in commands if "ray start" in c]
    assert len(starts) == 2
    for command in starts:
        assert command.startswith("RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH=$HOME/.cast-rllib/"
                                  "ray_token "), command
    (mlflow,) = [c for c in commands if "mlflow server" in c]
    assert "--host 127.0.0.1" in mlflow and "0.0.0.0" not in mlflow


def test_kuberay_manifests_pass_their_schemas() -> None:
    kinds = []
    for name, doc in _documents():
        assert doc["kind"] in SCHEMAS, (name, doc["kind"])
        jsonschema.validate(doc, SCHEMAS[doc["kind"]])
        kinds.append(doc["kind"])
    assert {"RayCluster", "RayJob", "Deployment", "Service"} <= set(kinds)


def test_kuberay_ray_cpus_fit_their_pods_and_mlflow_is_reachable() -> None:
    for name, doc in _documents():
        spec = doc["spec"].get("rayClusterSpec", doc["spec"])
        if doc["kind"] not in ("RayCluster", "RayJob"):
            continue
        for group in [spec["headGroupSpec"], *spec["workerGroupSpecs"]]:
            cpus = float(group["rayStartParams"].get("num-cpus", "1"))
            limit = group["template"]["spec"]["containers"][0]["resources"]["limits"]["cpu"]
            assert cpus <= float(limit), (name, cpus, limit)
    services = {d["metadata"]["name"]: d for _, d in _documents() if d["kind"] == "Service"}
    assert services["mlflow"]["spec"]["ports"][0]["port"] == 5000


def test_local_sh_is_valid_bash_and_refuses_unknown_commands() -> None:
    subprocess.run(["bash", "-n", str(CLUSTER / "local.sh")], check=True)
    out = subprocess.run(["bash", str(CLUSTER / "local.sh"), "explode"], capture_output=True,
                         text=True)
    assert out.returncode == 2 and "usage" in out.stderr


def test_submit_refuses_a_store_the_nodes_cannot_share(monkeypatch) -> None:
    from cast_rllib.tune.submit import SubmitArgs, submit_sweep

    smoke = str(CLUSTER.parent / "tune_configs" / "smoke.yaml")
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    with pytest.raises(ValueError, match="needs an MLflow tracking server"):
        submit_sweep(SubmitArgs(config=smoke, address="http://127.0.0.1:1"))
    with pytest.raises(ValueError, match="needs an MLflow tracking server"):
        submit_sweep(SubmitArgs(config=smoke, address="http://127.0.0.1:1",
                                mlflow_uri="sqlite:////tmp/x.db"))
    with pytest.raises(ValueError, match="not reachable"):
        submit_sweep(SubmitArgs(config=smoke, address="http://127.0.0.1:1",
                                mlflow_uri="http://127.0.0.1:1"))
    with pytest.raises(ValueError, match="no such sweep config"):
        submit_sweep(SubmitArgs(config="nope.yaml", address="http://127.0.0.1:1"))
