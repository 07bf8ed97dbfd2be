"""compose.yaml and docker/k8s/: they parse, pass their schemas, and point at what the service really has.

Ports, probe paths, settings and metric paths are compared with the service itself: ``Settings``
for names and defaults, the running server's OpenAPI document for routes.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import kubernetes_validate
import pytest
import yaml
from dockertest import DOCKER, REPO, dockerfile_instructions, http

from sncm.service.settings import Settings

K8S = DOCKER / "k8s"
K8S_VERSION = "1.31.0"  # oldest Kubernetes release the manifests are checked against
DEFAULT_PORT = Settings.model_fields["port"].default
GRPC_PORT = 8001  # the images' gRPC port (Triton's default); off unless SNCM_GRPC_PORT is set
LIVE, READY, METRICS = "/v2/health/live", "/v2/health/ready", "/metrics"


def load_all(path):
    return [d for d in yaml.safe_load_all(path.read_text()) if d is not None]


def k8s_docs() -> dict[str, dict]:
    """kind -> the one object of that kind under docker/k8s (kustomization excluded)."""
    docs = {}
    for p in sorted(K8S.glob("*.yaml")):
        if p.name == "kustomization.yaml":
            continue
        for d in load_all(p):
            assert d["kind"] not in docs, f"two {d['kind']} objects"
            docs[d["kind"]] = d
    return docs


def sncm_env(pairs: dict[str, str]) -> dict[str, str]:
    """SNCM_* entries as Settings keyword arguments, checking every name is a real setting."""
    out = {k.removeprefix("SNCM_").lower(): v for k, v in pairs.items() if k.startswith("SNCM_")}
    unknown = set(out) - set(Settings.model_fields)
    assert not unknown, f"SNCM_ variables that no setting reads: {sorted(unknown)}"
    return out


def compose_default(value: str) -> str:
    """``${VAR:-default}`` -> default (what compose substitutes with VAR unset)."""
    return re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", str(value))


@pytest.fixture(scope="module")
def routes(served) -> set[str]:
    status, _, body = http("GET", served.url + "/openapi.json")
    assert status == 200
    paths = set(json.loads(body)["paths"])
    assert {LIVE, READY, METRICS, "/act", "/admin/reload"} <= paths
    return paths


# --- compose ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def test_compose_passes_the_compose_spec_schema():
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "check_jsonschema",
            "--builtin-schema",
            "vendor.compose-spec",
            str(DOCKER / "compose.yaml"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.slow
def test_compose_service_matches_image_and_settings(compose, routes):
    svc = compose["services"]["sncm"]
    context = (DOCKER / svc["build"]["context"]).resolve()
    assert context == REPO, "the build context must be the repository root (.dockerignore lives there)"
    dockerfile = context / svc["build"]["dockerfile"]
    stages = [a.split()[-1] for _, i, a in dockerfile_instructions(dockerfile) if i == "FROM"]
    assert svc["build"]["target"] in stages
    env = {k: compose_default(v) for k, v in svc["environment"].items()}
    settings = Settings(**sncm_env(env))
    assert settings.port == DEFAULT_PORT and settings.host == "0.0.0.0"
    container_ports = {int(p.rsplit(":", 1)[1]) for p in svc["ports"]}
    assert container_ports == {settings.port, settings.grpc_port} and settings.grpc_port == GRPC_PORT
    targets = {v["target"] for v in svc["volumes"]}
    assert str(settings.bundle) in targets, "SNCM_BUNDLE must be a mounted path"
    assert int(env["SNCM_THREADS"]) == svc["cpus"], "onnxruntime threads should equal the CPUs given"


@pytest.mark.slow
def test_compose_monitoring_files_exist_and_connect(compose):
    for name in ("prometheus", "grafana"):
        for vol in compose["services"][name]["volumes"]:
            source = vol.split(":")[0]
            if source.startswith("./"):
                assert (DOCKER / source).exists(), f"{name} mounts missing {source}"
    prom = yaml.safe_load((DOCKER / "prometheus/prometheus.yml").read_text())
    job = next(j for j in prom["scrape_configs"] if j["job_name"] == "sncm")
    assert job["metrics_path"] == METRICS
    sd = job["dns_sd_configs"][0]
    assert sd["names"] == ["sncm"] and sd["port"] == DEFAULT_PORT, "Prometheus must find every sncm replica"
    ds = yaml.safe_load((DOCKER / "grafana/provisioning/datasources/prometheus.yml").read_text())[
        "datasources"
    ][0]
    assert ds["url"] == "http://prometheus:9090" and "9090:9090" in compose["services"]["prometheus"]["ports"]
    home = compose["services"]["grafana"]["environment"]["GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH"]
    provider = yaml.safe_load((DOCKER / "grafana/provisioning/dashboards/sncm.yml").read_text())["providers"][
        0
    ]
    assert home.startswith(provider["options"]["path"] + "/")
    assert (DOCKER / "grafana/dashboards" / home.rsplit("/", 1)[1]).is_file()


# --- Kubernetes ---------------------------------------------------------------------------------


def test_kustomization_lists_every_manifest():
    kust = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    files = {p.name for p in K8S.glob("*.yaml")} - {"kustomization.yaml"}
    assert set(kust["resources"]) == files


@pytest.mark.parametrize(
    "kind",
    [
        "Namespace",
        "PersistentVolumeClaim",
        "Deployment",
        "Service",
        "HorizontalPodAutoscaler",
        "PodDisruptionBudget",
    ],
)
def test_builtin_objects_pass_strict_schema(kind):
    # strict: an unknown or misspelt field (readinessprobe, containerport) is an error, as kubectl would say
    kubernetes_validate.validate(k8s_docs()[kind], K8S_VERSION, strict=True)


def test_kustomize_builds():
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip(
            "kubectl not installed: `kubectl kustomize docker/k8s` not checked (the YAML checks still ran)"
        )
    proc = subprocess.run([kubectl, "kustomize", str(K8S)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    objs = [d for d in yaml.safe_load_all(proc.stdout) if d]
    assert {o["kind"] for o in objs} >= {
        "Deployment",
        "Service",
        "HorizontalPodAutoscaler",
        "ServiceMonitor",
        "PrometheusRule",
    }
    assert all(o["metadata"].get("namespace") == "sncm" for o in objs if o["kind"] != "Namespace")


def _container(docs):
    return docs["Deployment"]["spec"]["template"]["spec"]["containers"][0]


@pytest.mark.slow
def test_deployment_probes_ports_and_settings(routes):
    docs = k8s_docs()
    c = _container(docs)
    ports = {p["name"]: p["containerPort"] for p in c["ports"]}
    assert ports == {"http": DEFAULT_PORT, "grpc": GRPC_PORT}
    assert c["livenessProbe"]["httpGet"]["path"] == LIVE and c["startupProbe"]["httpGet"]["path"] == LIVE
    assert c["readinessProbe"]["httpGet"]["path"] == READY
    for probe in ("livenessProbe", "readinessProbe", "startupProbe"):
        get = c[probe]["httpGet"]
        assert get["path"] in routes and get["port"] in ports
    env = {e["name"]: e.get("value") for e in c["env"]}
    threads = next(e for e in c["env"] if e["name"] == "SNCM_THREADS")["valueFrom"]["resourceFieldRef"]
    assert threads["resource"] == "limits.cpu" and threads["containerName"] == c["name"]
    env["SNCM_THREADS"] = str(-(-int(c["resources"]["limits"]["cpu"]) // 1))
    env.pop("SNCM_ADMIN_TOKEN")  # from a Secret
    settings = Settings(**sncm_env(env))
    assert settings.port == DEFAULT_PORT and settings.host == "0.0.0.0" and settings.grpc_port == GRPC_PORT
    mounts = [m["mountPath"] for m in c["volumeMounts"]]
    assert any(str(settings.bundle).startswith(m + "/") for m in mounts), (
        "SNCM_BUNDLE must lie on a mounted volume"
    )
    assert c["resources"]["requests"] == c["resources"]["limits"], "Guaranteed QoS: requests = limits"


def test_deployment_runs_as_the_image_user():
    pod = k8s_docs()["Deployment"]["spec"]["template"]["spec"]
    uid = next(
        a
        for st, i, a in dockerfile_instructions(DOCKER / "Dockerfile")
        if st == "runtime" and i == "ARG" and a.startswith("SNCM_UID=")
    ).split("=")[1]
    assert pod["securityContext"]["runAsNonRoot"] is True
    assert pod["securityContext"]["runAsUser"] == int(uid)


@pytest.mark.slow
def test_service_hpa_pdb_monitor_select_the_pods(routes):
    docs = k8s_docs()
    pod_labels = docs["Deployment"]["spec"]["template"]["metadata"]["labels"]
    c = _container(docs)

    def selects(selector):
        return selector.items() <= pod_labels.items()

    svc = docs["Service"]
    assert selects(svc["spec"]["selector"])
    assert {p["targetPort"] for p in svc["spec"]["ports"]} == {p["name"] for p in c["ports"]}
    hpa = docs["HorizontalPodAutoscaler"]["spec"]
    assert hpa["scaleTargetRef"] == {
        "apiVersion": "apps/v1",
        "kind": "Deployment",
        "name": docs["Deployment"]["metadata"]["name"],
    }
    assert hpa["minReplicas"] >= 2, "one replica cannot roll out without a gap"
    assert "requests" in c["resources"] and "cpu" in c["resources"]["requests"], (
        "CPU utilisation needs a request"
    )
    assert selects(docs["PodDisruptionBudget"]["spec"]["selector"]["matchLabels"])
    sm = docs["ServiceMonitor"]
    assert sm["spec"]["selector"]["matchLabels"].items() <= svc["metadata"]["labels"].items()
    (endpoint,) = sm["spec"]["endpoints"]
    assert endpoint["port"] in {p["name"] for p in svc["spec"]["ports"]} and endpoint["path"] == METRICS
    annotations = docs["Deployment"]["spec"]["template"]["metadata"]["annotations"]
    assert annotations["prometheus.io/path"] in routes
    assert int(annotations["prometheus.io/port"]) == DEFAULT_PORT


def test_prometheusrule_has_the_compose_rules():
    rule = k8s_docs()["PrometheusRule"]
    assert rule["apiVersion"] == "monitoring.coreos.com/v1"
    compose_rules = yaml.safe_load((DOCKER / "prometheus/rules/sncm.yml").read_text())
    assert rule["spec"]["groups"] == compose_rules["groups"]
