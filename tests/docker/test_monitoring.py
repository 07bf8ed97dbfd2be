"""Dashboard and alert rules against the real service: every metric they name is exported, every
query runs in a real Prometheus scraping a real server, and the rules pass promtool.

promtool and prometheus come from Debian's ``prometheus`` package; the tests that need them skip,
saying so, where it is not installed. The Python checks of names and rule structure always run.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import time
import urllib.parse

import pytest
import yaml
from dockertest import DOCKER, free_port, http, raw_frame
from prometheus_client.parser import text_string_to_metric_families

from sncm.commands import COMMAND_NAMES
from sncm.service.metrics import METRIC_NAMES

DASHBOARD = DOCKER / "grafana/dashboards/sncm.json"
RULES = DOCKER / "prometheus/rules/sncm.yml"
PROM_CONFIG = DOCKER / "prometheus/prometheus.yml"
RULE_TESTS = DOCKER / "prometheus/tests/sncm.test.yml"
METRIC_RE = re.compile(r"\bsncm_[a-zA-Z0-9_]*[a-zA-Z0-9]")
DURATION_RE = re.compile(r"^([0-9]+(ms|s|m|h|d|w|y))+$")
SEVERITIES = {"info", "warning", "critical"}
# Grafana variables -> values that select the test server's series
SUBSTITUTIONS = {"$__rate_interval": "15s", "$instance": ".*", "$command": "left", "$route": "/act"}

promtool = shutil.which("promtool")
prometheus = shutil.which("prometheus")
needs_promtool = pytest.mark.skipif(
    promtool is None, reason="promtool not installed (apt-get install prometheus)"
)
needs_prometheus = pytest.mark.skipif(
    prometheus is None, reason="prometheus not installed (apt-get install prometheus)"
)


def dashboard_panels() -> list[dict]:
    out = []
    for p in json.loads(DASHBOARD.read_text())["panels"]:
        out.append(p)
        out.extend(p.get("panels", []))
    return out


def dashboard_exprs() -> list[tuple[str, str]]:
    """(panel title, PromQL) of every query the dashboard makes, template variable queries included."""
    exprs = [(p["title"], t["expr"]) for p in dashboard_panels() for t in p.get("targets", [])]
    for v in json.loads(DASHBOARD.read_text())["templating"]["list"]:
        if v["type"] == "query":
            exprs.append((f"variable {v['name']}", v["query"]["query"]))
    return exprs


def rules() -> list[dict]:
    return [r for g in yaml.safe_load(RULES.read_text())["groups"] for r in g["rules"]]


def sample_names(metrics_text: str) -> tuple[set[str], set[str]]:
    """(every sample name, every family name) in a Prometheus text exposition."""
    samples, families = set(), set()
    for fam in text_string_to_metric_families(metrics_text):
        families.add(fam.name)
        samples.update(s.name for s in fam.samples)
    return samples, families


def substitute(expr: str) -> str:
    for var, value in SUBSTITUTIONS.items():
        expr = expr.replace(var, value)
    assert "$" not in expr, f"unsubstituted Grafana variable in {expr!r}"
    return expr


# --- names --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_every_metric_in_dashboard_and_rules_is_exported(served):
    samples, families = sample_names(served.metrics_text)
    queried = {m for _, e in dashboard_exprs() for m in METRIC_RE.findall(e)}
    queried |= {m for r in rules() for m in METRIC_RE.findall(r["expr"])}
    missing = sorted(m for m in queried if m not in samples)
    assert not missing, f"queried but not exported by sncm-serve: {missing}"
    # in descriptions and annotations a family name (a histogram's, without _bucket) is fine too
    prose = DASHBOARD.read_text() + RULES.read_text()
    missing = sorted(m for m in set(METRIC_RE.findall(prose)) if m not in samples | families)
    assert not missing, f"named but not exported: {missing}"
    # and the dashboard covers what the issue asks for
    for needed in (
        "sncm_steering_distance",
        "sncm_drift_threshold",
        "sncm_drift",
        "sncm_requests_total",
        "sncm_request_duration_seconds_bucket",
        "sncm_batch_size_frames_bucket",
    ):
        assert needed in queried


@pytest.mark.slow
def test_exported_metrics_are_the_services_declared_list(served):
    """The service's METRIC_NAMES is what it exports (with histogram suffixes), nothing undeclared."""
    samples, _ = sample_names(served.metrics_text)
    ours = {s for s in samples if s.startswith("sncm_")}
    suffixes = ("_bucket", "_sum", "_count", "_created")
    undeclared = sorted(
        s
        for s in ours
        if s not in METRIC_NAMES
        and not any(s.endswith(x) and s[: -len(x)] in METRIC_NAMES for x in suffixes)
        and s.removesuffix("_created") + "_total" not in METRIC_NAMES
    )
    assert not undeclared, f"exported but not in sncm.service.metrics.METRIC_NAMES: {undeclared}"


# --- structure (always runs) --------------------------------------------------------------------


def test_dashboard_structure():
    dash = json.loads(DASHBOARD.read_text())
    variables = {v["name"] for v in dash["templating"]["list"]}
    panels = dashboard_panels()
    ids = [p["id"] for p in panels]
    assert len(ids) == len(set(ids)), "panel ids must be unique"
    for p in panels:
        g = p["gridPos"]
        assert 0 <= g["x"] and g["x"] + g["w"] <= 24, f"{p['title']}: off the 24-column grid"
        if p["type"] == "row":
            continue
        assert p["datasource"] == {"type": "prometheus", "uid": "${datasource}"}, p["title"]
        assert p["targets"], f"{p['title']} queries nothing"
        refs = [t["refId"] for t in p["targets"]]
        assert len(refs) == len(set(refs))
        for t in p["targets"]:
            used = set(re.findall(r"\$(?!__)\{?([a-z_]+)", t["expr"]))
            assert used <= variables, f"{p['title']}: unknown variables {used - variables}"
        if "repeat" in p:
            assert p["repeat"] in variables
    command = next(v for v in dash["templating"]["list"] if v["name"] == "command")
    assert command["query"].split(",") == list(COMMAND_NAMES)


def test_rules_structure():
    names = set()
    for r in rules():
        assert ("alert" in r) != ("record" in r), r
        assert isinstance(r["expr"], str) and r["expr"].strip()
        if "record" in r:
            assert re.fullmatch(r"[a-z_]+:[a-z_]+:[a-z_]+", r["record"]), "level:metric:operations"
            continue
        assert r["alert"] not in names
        names.add(r["alert"])
        assert DURATION_RE.match(r["for"]), r["for"]
        assert r["labels"]["severity"] in SEVERITIES
        assert r["annotations"]["summary"] and r["annotations"]["description"]
    assert "SNCMCommandDrift" in names


# --- promtool -----------------------------------------------------------------------------------


@needs_promtool
def test_promtool_checks_config_and_rules():
    for args in (["check", "config", str(PROM_CONFIG)], ["check", "rules", str(RULES)]):
        proc = subprocess.run([promtool, *args], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stdout + proc.stderr


@needs_promtool
def test_promtool_rule_unit_tests():
    """Synthetic replicas: drift on 2 of 3 fires SNCMCommandDrift, 1 of 3 only SNCMReplicaDrift, ..."""
    proc = subprocess.run(
        [promtool, "test", "rules", str(RULE_TESTS)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


@needs_promtool
@pytest.mark.slow
def test_promtool_lints_the_exposition(served):
    proc = subprocess.run(
        [promtool, "check", "metrics"], input=served.metrics_text, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


# --- a real Prometheus scraping the real server -------------------------------------------------


def _test_prometheus_config(tmp_path, target: str) -> str:
    """The repo's scrape config with the sncm job pointed at ``target`` and 1 s intervals."""
    cfg = yaml.safe_load(PROM_CONFIG.read_text())
    cfg["global"].update(scrape_interval="1s", scrape_timeout="1s", evaluation_interval="1s")
    cfg["rule_files"] = [str(RULES)]
    job = next(j for j in cfg["scrape_configs"] if j["job_name"] == "sncm")
    job.pop("dns_sd_configs")
    job["static_configs"] = [{"targets": [target]}]
    cfg["scrape_configs"] = [job]
    path = tmp_path / "prometheus.yml"
    path.write_text(yaml.safe_dump(cfg))
    return str(path)


def _query(base: str, expr: str) -> dict:
    status, _, body = http("GET", f"{base}/api/v1/query?" + urllib.parse.urlencode({"query": expr}))
    out = json.loads(body)
    assert status == 200 and out["status"] == "success", f"{expr}: {out}"
    return out["data"]


@pytest.fixture(scope="module")
def live_prometheus(served, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("prometheus")
    port = free_port()
    config = _test_prometheus_config(tmp, f"127.0.0.1:{served.port}")
    proc = subprocess.Popen(
        [
            prometheus,
            f"--config.file={config}",
            f"--storage.tsdb.path={tmp / 'data'}",
            f"--web.listen-address=127.0.0.1:{port}",
            "--log.level=warn",
        ],
        stdout=subprocess.DEVNULL,
        stderr=(tmp / "log").open("w"),
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 30
        scrapes = 0.0
        while time.monotonic() < deadline and scrapes < 3:  # traffic while it scrapes, so rates move
            assert proc.poll() is None, (tmp / "log").read_text()
            for k, c in enumerate(
                COMMAND_NAMES
            ):  # distinct frames: the monitor keeps one of a repeated frame
                body = {"image": raw_frame(60 + k + 4 * int(scrapes)), "speed": 2.0, "command": c}
                http("POST", served.url + "/act", body)
            try:
                result = _query(base, 'count_over_time(up{job="sncm"}[1m])')["result"]
                up = _query(base, 'up{job="sncm"}')["result"]
                if up and up[0]["value"][1] == "1":
                    scrapes = float(result[0]["value"][1])
            except (OSError, AssertionError, json.JSONDecodeError, KeyError, IndexError):
                pass
            time.sleep(0.3)
        assert scrapes >= 3, f"Prometheus did not scrape sncm-serve: {(tmp / 'log').read_text()[-2000:]}"
        time.sleep(1.2)  # one more rule evaluation after the last scrape
        yield base
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@needs_prometheus
@pytest.mark.parametrize("title_expr", dashboard_exprs(), ids=lambda te: te[0])
@pytest.mark.slow
def test_dashboard_query_returns_series(live_prometheus, title_expr):
    title, expr = title_expr
    query = substitute(expr)
    if query.startswith("label_values("):  # a Grafana function: check its metric and label exist
        metric, label = re.fullmatch(r"label_values\((\w+), (\w+)\)", query).groups()
        values = {s["metric"].get(label) for s in _query(live_prometheus, metric)["result"]}
        assert values - {None}, f"{title}: no {label} on {metric}"
        return
    result = _query(live_prometheus, query)["result"]
    assert result, f"{title}: {query} returns no series from a scraped sncm-serve"


@needs_prometheus
@pytest.mark.slow
def test_rules_evaluate_in_prometheus(live_prometheus):
    status, _, body = http("GET", live_prometheus + "/api/v1/rules")
    groups = json.loads(body)["data"]["groups"]
    evaluated = {r.get("name"): r for g in groups for r in g["rules"]}
    assert {r.get("alert", r.get("record")) for r in rules()} == set(evaluated)
    bad = {n: r.get("lastError") for n, r in evaluated.items() if r["health"] != "ok"}
    assert not bad, f"rules that fail to evaluate: {bad}"
    share = _query(live_prometheus, "sncm:drift_sample_share:by_command")["result"]
    assert sorted(s["metric"]["command"] for s in share) == sorted(COMMAND_NAMES)
    # a healthy model on a handful of frames: no command is flagged
    assert all(float(s["value"][1]) == 0 for s in share)
