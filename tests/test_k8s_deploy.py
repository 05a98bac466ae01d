"""The Kubernetes deployment (deploy/k8s/), validated as far as a machine without a cluster allows:
the instance config loads into a real DagsterInstance (a real PostgreSQL for its storage) with a
K8sRunLauncher, the code location loads with the k8s executor on its jobs, and the manifests are
Kubernetes objects of the expected kinds (checked field by field against the official client's
models), consistent with each other and with the instance config. Nothing is applied to a cluster."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from distributed_helpers import postgres_server

REPO = Path(__file__).resolve().parent.parent
K8S = REPO / "deploy" / "k8s"
IMAGE = "openego-platform:latest"


def _manifests() -> list[dict]:
    return [d for d in yaml.safe_load_all((K8S / "openego.yaml").read_text()) if d]


def _by_kind(kind: str) -> dict[str, dict]:
    return {d["metadata"]["name"]: d for d in _manifests() if d["kind"] == kind}


def _unknown_fields(obj, type_name: str, path: str) -> list[str]:
    """Fields the official Kubernetes models do not have (a typo, a wrong nesting level)."""
    import kubernetes.client as k8s

    if type_name.startswith("list["):
        if not isinstance(obj, list):
            return [f"{path}: expected a list"]
        return [
            p for i, item in enumerate(obj) for p in _unknown_fields(item, type_name[5:-1], f"{path}[{i}]")
        ]
    if type_name.startswith("dict("):
        inner = type_name[5:-1].split(", ", 1)[1]
        if not isinstance(obj, dict):
            return [f"{path}: expected a mapping"]
        return [p for k, v in obj.items() for p in _unknown_fields(v, inner, f"{path}.{k}")]
    model = getattr(k8s, type_name, None)
    if model is None:  # str, int, bool, object (int-or-string), ...
        return []
    if not isinstance(obj, dict):
        return [f"{path}: expected a {type_name} mapping"]
    fields = {json_key: attr for attr, json_key in model.attribute_map.items()}
    out = [f"{path}.{k}: not a field of {type_name}" for k in obj if k not in fields]
    for k, v in obj.items():
        if k in fields:
            out += _unknown_fields(v, model.openapi_types[fields[k]], f"{path}.{k}")
    return out


class _Response:
    def __init__(self, obj: dict):
        self.data = json.dumps(obj)


def test_manifests_are_kubernetes_objects_of_the_expected_kinds():
    import kubernetes.client as k8s

    docs = _manifests()
    kinds = {d["kind"] for d in docs}
    assert {
        "Namespace",
        "ServiceAccount",
        "Role",
        "RoleBinding",
        "ConfigMap",
        "PersistentVolumeClaim",
        "Deployment",
        "Service",
    } <= kinds
    client = k8s.ApiClient()
    for d in docs:
        model = f"V1{d['kind']}"
        assert not _unknown_fields(d, model, d["metadata"]["name"])
        client.deserialize(_Response(d), model)  # raises on a missing required field
    # The strict check can fail: a misplaced field is caught.
    bad = _by_kind("Deployment")["openego-daemon"]
    bad["spec"]["template"]["spec"]["containers"][0]["imagePullPolcy"] = "Always"
    assert _unknown_fields(bad, "V1Deployment", "x") == [
        "x.spec.template.spec.containers[0].imagePullPolcy: not a field of V1Container"
    ]


def test_manifests_agree_with_each_other_and_the_instance_config():
    deployments, services = _by_kind("Deployment"), _by_kind("Service")
    assert {"openego-user-code", "openego-webserver", "openego-daemon", "openego-api"} <= set(deployments)
    for name, dep in deployments.items():
        pod = dep["spec"]["template"]
        assert dep["spec"]["selector"]["matchLabels"].items() <= pod["metadata"]["labels"].items(), name
        assert {c["image"] for c in pod["spec"]["containers"]} == {IMAGE}, name
        claims = {
            v["persistentVolumeClaim"]["claimName"]
            for v in pod["spec"].get("volumes", [])
            if "persistentVolumeClaim" in v
        }
        assert claims <= set(_by_kind("PersistentVolumeClaim")), name
    for name, svc in services.items():
        assert any(
            svc["spec"]["selector"].items() <= d["spec"]["template"]["metadata"]["labels"].items()
            for d in deployments.values()
        ), f"service {name} selects no pods"
    user_code = deployments["openego-user-code"]["spec"]["template"]["spec"]["containers"][0]
    assert user_code["command"][:5] == ["dagster", "api", "grpc", "-m", "orchestration.k8s"]
    grpc = yaml.safe_load((K8S / "workspace.yaml").read_text())["load_from"][0]["grpc_server"]
    assert grpc["host"] in services and grpc["port"] == services[grpc["host"]]["spec"]["ports"][0]["port"]

    launcher = yaml.safe_load((K8S / "dagster.yaml").read_text())["run_launcher"]
    assert (launcher["module"], launcher["class"]) == ("dagster_k8s", "K8sRunLauncher")
    cfg = launcher["config"]
    assert cfg["service_account_name"] in _by_kind("ServiceAccount")
    assert set(cfg["env_config_maps"]) <= set(_by_kind("ConfigMap"))
    assert {v["persistentVolumeClaim"]["claimName"] for v in cfg["volumes"]} <= set(
        _by_kind("PersistentVolumeClaim")
    )
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    (generated,) = kustomization["configMapGenerator"]
    assert generated["name"] == cfg["instance_config_map"]
    assert kustomization["generatorOptions"]["disableNameSuffixHash"] is True
    assert all((K8S / f).is_file() for f in generated["files"] + kustomization["resources"])
    namespaces = {d["metadata"].get("namespace") for d in _manifests() if d["kind"] != "Namespace"}
    assert namespaces == {cfg["job_namespace"]} == {kustomization["namespace"]}


def test_run_launcher_config_validates_against_dagster_k8s_schema():
    from dagster._config import validate_config
    from dagster_k8s import K8sRunLauncher

    cfg = yaml.safe_load((K8S / "dagster.yaml").read_text())["run_launcher"]["config"]
    assert validate_config(K8sRunLauncher.config_type(), cfg).success
    broken = {**cfg, "service_acount_name": cfg["service_account_name"]}
    del broken["service_account_name"]
    assert not validate_config(K8sRunLauncher.config_type(), broken).success


def test_instance_loads_from_the_k8s_config_with_a_k8s_run_launcher(tmp_path, monkeypatch):
    """DagsterInstance from deploy/k8s/dagster.yaml, storage on a real PostgreSQL. Outside a
    cluster the one change is where the Kubernetes client config comes from: a kubeconfig file
    naming an unreachable API server (never contacted), instead of the in-cluster service account."""
    from dagster import DagsterInstance
    from dagster_k8s import K8sRunLauncher
    from dagster_postgres import PostgresRunStorage

    kubeconfig = tmp_path / "kubeconfig"
    kubeconfig.write_text(
        yaml.safe_dump(
            {
                "apiVersion": "v1",
                "kind": "Config",
                "clusters": [{"name": "none", "cluster": {"server": "https://127.0.0.1:9"}}],
                "users": [{"name": "none", "user": {"token": "unused"}}],
                "contexts": [{"name": "none", "context": {"cluster": "none", "user": "none"}}],
                "current-context": "none",
            }
        )
    )
    instance_yaml = yaml.safe_load((K8S / "dagster.yaml").read_text())
    instance_yaml["run_launcher"]["config"].update(
        load_incluster_config=False, kubeconfig_file=str(kubeconfig)
    )
    home = tmp_path / "home"
    home.mkdir()
    (home / "dagster.yaml").write_text(yaml.safe_dump(instance_yaml))
    with postgres_server() as pg:
        for name, value in {
            "USER": pg.user,
            "HOST": pg.host,
            "PORT": str(pg.port),
            "DB": pg.db_name,
        }.items():
            monkeypatch.setenv(f"DAGSTER_POSTGRES_{name}", value)
        monkeypatch.setenv("DAGSTER_PG_PASSWORD", "unused-trust-auth")
        with DagsterInstance.from_config(str(home)) as instance:
            assert isinstance(instance.run_storage, PostgresRunStorage)
            launcher = instance.run_launcher
            assert isinstance(launcher, K8sRunLauncher)
            assert (launcher.job_namespace, launcher.instance_config_map) == ("openego", "dagster-instance")
            assert instance.get_runs() == []


def test_code_location_loads_with_the_k8s_executor():
    from orchestration.definitions import defs as single_machine
    from orchestration.distributed import INGEST_CELERY_JOB
    from orchestration.k8s import defs

    names = {j.name for j in defs.resolve_all_job_defs()}
    assert names == {j.name for j in single_machine.resolve_all_job_defs()}
    assert "ingest_sources" in names
    for name in names - {INGEST_CELERY_JOB}:
        assert defs.resolve_job_def(name).executor_def.name == "k8s", name
    assert single_machine.resolve_job_def("ingest_sources").executor_def.name != "k8s"
    p = subprocess.run(
        [str(Path(sys.executable).parent / "dagster"), "definitions", "validate", "-m", "orchestration.k8s"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
    )
    assert p.returncode == 0 and "Validation successful" in p.stdout + p.stderr, p.stdout + p.stderr


@pytest.mark.parametrize("path", ["dagster.yaml", "workspace.yaml", "kustomization.yaml", "openego.yaml"])
def test_deploy_files_are_yaml(path):
    assert list(yaml.safe_load_all((K8S / path).read_text()))


def test_the_image_has_the_kubernetes_packages():
    """The user code deployment imports orchestration.k8s (dagster-k8s: the `distributed` extra)."""
    import tomllib

    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert any(d.startswith("dagster-k8s==") for d in extras["distributed"])
    assert "-e '.[distributed]'" in (REPO / "Dockerfile").read_text()
