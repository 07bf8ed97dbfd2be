"""docker/k8s/ray/: the KubeRay RayCluster and RayJob, checked statically (no cluster here): they
parse, run the train image that has the ray extra, pin the Ray the project pins, run as non-root
within their resources, mount a claim that exists, and the RayJob runs an experiment file that loads."""

from __future__ import annotations

import re
import shlex

import kubernetes_validate
import pytest
import yaml
from dockertest import DOCKER, REPO, dockerfile_instructions

RAY = DOCKER / "k8s" / "ray"


def docs() -> dict[str, dict]:
    out = {}
    for p in sorted(RAY.glob("*.yaml")):
        for d in yaml.safe_load_all(p.read_text()):
            if d:
                out[d["kind"]] = d
    return out


def cluster_specs() -> list[dict]:
    d = docs()
    return [d["RayCluster"]["spec"], d["RayJob"]["spec"]["rayClusterSpec"]]


def pod_specs(spec: dict) -> list[dict]:
    return [
        spec["headGroupSpec"]["template"]["spec"],
        *(g["template"]["spec"] for g in spec["workerGroupSpecs"]),
    ]


def test_the_objects_are_kuberays_and_pin_the_projects_ray():
    pinned = re.search(r"^ray==(\S+)$", (REPO / "constraints.txt").read_text(), re.M).group(1)
    d = docs()
    assert {"RayCluster", "RayJob", "PersistentVolumeClaim"} <= set(d)
    assert d["RayCluster"]["apiVersion"] == d["RayJob"]["apiVersion"] == "ray.io/v1"
    assert all(spec["rayVersion"] == pinned for spec in cluster_specs())


def test_pods_run_the_train_image_with_the_ray_extra_as_non_root_within_limits():
    env = dict(
        a.split("=", 1)
        for st, i, a in dockerfile_instructions(DOCKER / "Dockerfile.train")
        if i == "ARG" and "=" in a
    )
    assert {"ray", "workflows"} <= set(env["EXTRAS"].split(","))
    cpu = lambda v: float(v[:-1]) / 1000 if str(v).endswith("m") else float(v)  # noqa: E731
    for spec in cluster_specs():
        for g in spec["workerGroupSpecs"]:
            limit = cpu(g["template"]["spec"]["containers"][0]["resources"]["limits"]["cpu"])
            assert float(g["rayStartParams"]["num-cpus"]) == limit  # Ray schedules what the pod may use
            assert g["minReplicas"] <= g["replicas"] <= g["maxReplicas"]
        for pod in pod_specs(spec):
            assert pod["securityContext"]["runAsNonRoot"] and pod["securityContext"]["runAsUser"] != 0
            for c in pod["containers"]:
                assert c["image"].split(":")[0] == "sncm-train"
                r = c["resources"]
                assert cpu(r["requests"]["cpu"]) <= cpu(r["limits"]["cpu"])
            claims = {v["persistentVolumeClaim"]["claimName"] for v in pod["volumes"]}
            assert claims == {docs()["PersistentVolumeClaim"]["metadata"]["name"]}


def test_the_claim_passes_the_kubernetes_schema():
    kubernetes_validate.validate(docs()["PersistentVolumeClaim"], "1.31.0", strict=True)


def test_the_rayjob_runs_an_experiment_file_that_loads_on_the_cluster():
    from sncm.workflows.experiment import load

    argv = shlex.split(docs()["RayJob"]["spec"]["entrypoint"])
    assert (
        argv[:3] == ["sncm", "experiment", "run"]
        and "--ray" in argv
        and argv[argv.index("--ray") + 1] == "auto"
    )
    path = argv[3]
    assert path.startswith("/src/experiments/")  # Dockerfile.train copies experiments/ to /src/experiments
    copies = [a for st, i, a in dockerfile_instructions(DOCKER / "Dockerfile.train") if i == "COPY"]
    assert "experiments /src/experiments" in copies
    exp = load(REPO / "experiments" / path.removeprefix("/src/experiments/"))
    assert exp.stages
    assert argv[argv.index("--out") + 1].startswith("/srv/runs/")  # the shared runs volume


@pytest.mark.parametrize("name", ["raycluster.yaml", "rayjob.yaml"])
def test_no_pod_uses_the_host_network(name):
    text = (RAY / name).read_text()
    assert "hostNetwork" not in text and "hostPID" not in text
