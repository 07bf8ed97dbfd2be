"""Prometheus metrics on an injected ``CollectorRegistry`` (never the global one).

Names follow Prometheus conventions: ``sncm_`` prefix, base units (seconds), ``_total`` counters.
``METRIC_NAMES`` is the one list of what the service exports; dashboards and alerts in ``docker/``
are checked against it. Monitor state (D_B, thresholds, drift flags, samples) and model info are
read at scrape time by a collector, so they are always the live values of the bundle being served.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import numpy as np
from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector

from sncm.monitor import VERDICTS

# Request latencies of a CPU service are milliseconds: 0.25 ms .. 2.5 s.
LATENCY_BUCKETS = (
    0.00025,
    0.0005,
    0.001,
    0.002,
    0.003,
    0.005,
    0.0075,
    0.01,
    0.015,
    0.02,
    0.03,
    0.05,
    0.075,
    0.1,
    0.2,
    0.5,
    1.0,
    2.5,
)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)  # [frames]

# (name as exposed, type, labels, help); the exposition adds _bucket/_sum/_count to histograms and
# _created to counters and histograms.
METRICS: tuple[tuple[str, str, tuple[str, ...], str], ...] = (
    (
        "sncm_requests_total",
        "counter",
        ("command", "outcome"),
        "Frames asked for through /act, /act/batch and OIP infer, by command and outcome (ok, invalid, rejected, error).",
    ),
    (
        "sncm_http_requests_total",
        "counter",
        ("route", "code"),
        "HTTP requests by route template and status code.",
    ),
    ("sncm_request_duration_seconds", "histogram", ("route",), "HTTP request latency by route [s]."),
    (
        "sncm_grpc_requests_total",
        "counter",
        ("method", "code"),
        "gRPC calls (Open Inference Protocol, grpc.health.v1) by method and status code name.",
    ),
    ("sncm_grpc_duration_seconds", "histogram", ("method",), "gRPC call latency by method [s]."),
    (
        "sncm_inference_duration_seconds",
        "histogram",
        (),
        "Time to run one micro-batch through the graphs [s].",
    ),
    ("sncm_queue_wait_seconds", "histogram", (), "Time the oldest frame of a batch waited in the queue [s]."),
    ("sncm_batch_size_frames", "histogram", (), "Frames per micro-batch."),
    ("sncm_reloads_total", "counter", ("outcome",), "Bundle loads and reloads by outcome (ok, failed)."),
    ("sncm_ready", "gauge", (), "1 when a bundle is loaded and requests are served."),
    ("sncm_queue_frames", "gauge", (), "Frames waiting for inference now."),
    ("sncm_queue_capacity_frames", "gauge", (), "Most frames the queue takes before answering 503."),
    (
        "sncm_model_info",
        "gauge",
        ("model_name", "model_version", "source_checkpoint_sha256", "int8"),
        "1, labelled with the bundle being served.",
    ),
    (
        "sncm_steering_distance",
        "gauge",
        ("command",),
        "Bhattacharyya distance D_B between the command's served-steer window and its prior (NaN when empty).",
    ),
    (
        "sncm_drift_threshold",
        "gauge",
        ("command",),
        "The exporter's D_B threshold for the frame window (shown; the verdict comes from passages).",
    ),
    ("sncm_drift", "gauge", ("command",), "1 while the command's verdict is 'not followed', else 0."),
    (
        "sncm_monitor_verdict",
        "gauge",
        ("command", "state"),
        "1 for the command's current verdict state (no_verdict, following, not_followed, uncalibrated).",
    ),
    (
        "sncm_monitor_passages",
        "gauge",
        ("command",),
        "Judged passages in the command's steering window (the verdict needs min_passages of them).",
    ),
    (
        "sncm_monitor_passages_unlike",
        "gauge",
        ("command",),
        "Passages in the command's steering window unlike every demonstration of the command.",
    ),
    (
        "sncm_monitor_passages_alarm",
        "gauge",
        ("command",),
        "Unlike (or frozen / stalled) passages in a window that make the command 'not followed'.",
    ),
    (
        "sncm_monitor_interrupted",
        "gauge",
        ("command",),
        "Passages in the command's interrupted window that were frozen (repeated frames), stalled or unfinished.",
    ),
    (
        "sncm_monitor_combined",
        "gauge",
        ("command",),
        "Passages in the command's combined window that were unlike the demonstrations or interrupted "
        "(NaN: the bundle's reference predates the combined signal).",
    ),
    ("sncm_monitor_samples", "gauge", ("command",), "Served steers held in the command's window."),
    (
        "sncm_monitor_window_samples",
        "gauge",
        (),
        "Window capacity N per command (the manifest's memory capacity).",
    ),
)
METRIC_NAMES: tuple[str, ...] = tuple(m[0] for m in METRICS)
OUTCOMES = ("ok", "invalid", "rejected", "error")
_SPECS = {m[0]: m for m in METRICS}  # every name, type, label set and help below comes from METRICS
_PER_COMMAND = tuple(m[0] for m in METRICS if m[1] == "gauge" and m[2] == ("command",))


class _StateCollector(Collector):
    """Reads the served bundle's monitor and the queue at scrape time."""

    def __init__(self, state: Callable[[], dict]) -> None:
        self._state = state

    def collect(self):
        s = self._state()
        yield _gauge("sncm_ready", float(s["ready"]))
        yield _gauge("sncm_queue_frames", float(s["queue_frames"]))
        yield _gauge("sncm_queue_capacity_frames", float(s["queue_capacity"]))
        labels = list(_SPECS["sncm_model_info"][2])
        info = GaugeMetricFamily("sncm_model_info", _help("sncm_model_info"), labels=labels)
        if s.get("model") is not None:
            m = s["model"]
            info.add_metric([str(m[k]).lower() if k == "int8" else str(m[k]) for k in labels], 1.0)
        yield info
        commands = s.get("commands") or []
        fams = {name: GaugeMetricFamily(name, _help(name), labels=["command"]) for name in _PER_COMMAND}
        verdict = GaugeMetricFamily(
            "sncm_monitor_verdict", _help("sncm_monitor_verdict"), labels=["command", "state"]
        )
        for c in commands:
            lab = [c["command"]]
            d = c["distance"]
            fams["sncm_steering_distance"].add_metric(lab, float("nan") if d is None else d)
            fams["sncm_drift_threshold"].add_metric(lab, c["threshold"])
            fams["sncm_drift"].add_metric(lab, float(c["drifting"]))
            fams["sncm_monitor_samples"].add_metric(lab, float(c["samples"]))
            fams["sncm_monitor_passages"].add_metric(lab, float(c["steering"]["passages"]))
            fams["sncm_monitor_passages_unlike"].add_metric(lab, float(c["steering"]["flagged"]))
            alarm = c["steering"]["alarm"]
            fams["sncm_monitor_passages_alarm"].add_metric(lab, float("nan") if alarm is None else alarm)
            fams["sncm_monitor_interrupted"].add_metric(lab, float(c["interrupted"]["flagged"]))
            comb = c.get("combined") or {}
            fams["sncm_monitor_combined"].add_metric(
                lab, float(comb["flagged"]) if comb.get("alarm") is not None else float("nan")
            )
            for state in VERDICTS:
                verdict.add_metric([c["command"], state], float(c["verdict"] == state))
        yield from fams.values()
        yield verdict
        if s.get("window") is not None:
            yield _gauge("sncm_monitor_window_samples", float(s["window"]))

    def describe(self):  # no samples at registration time: the state may not exist yet
        return []


def _help(name: str) -> str:
    return _SPECS[name][3]


def _counter(name: str, registry: CollectorRegistry) -> Counter:
    _, kind, labels, text = _SPECS[name]
    assert kind == "counter" and name.endswith("_total"), name
    return Counter(
        name.removesuffix("_total"), text, list(labels), registry=registry
    )  # the client appends _total


def _histogram(name: str, buckets: tuple, registry: CollectorRegistry) -> Histogram:
    _, kind, labels, text = _SPECS[name]
    assert kind == "histogram", name
    return Histogram(name, text, list(labels), buckets=buckets, registry=registry)


def _gauge(name: str, value: float) -> GaugeMetricFamily:
    return GaugeMetricFamily(name, _help(name), value=value)


class Metrics:
    """The service's metrics, registered on ``registry``; ``state`` feeds the scrape-time collector."""

    def __init__(self, registry: CollectorRegistry, state: Callable[[], dict]) -> None:
        self.registry = registry
        self.requests = _counter("sncm_requests_total", registry)
        self.http = _counter("sncm_http_requests_total", registry)
        self.latency = _histogram("sncm_request_duration_seconds", LATENCY_BUCKETS, registry)
        self.inference = _histogram("sncm_inference_duration_seconds", LATENCY_BUCKETS, registry)
        self.queue_wait = _histogram("sncm_queue_wait_seconds", LATENCY_BUCKETS, registry)
        self.batch_size = _histogram("sncm_batch_size_frames", BATCH_BUCKETS, registry)
        self.reloads = _counter("sncm_reloads_total", registry)
        self.grpc = _counter("sncm_grpc_requests_total", registry)
        self.grpc_latency = _histogram("sncm_grpc_duration_seconds", LATENCY_BUCKETS, registry)
        registry.register(_StateCollector(state))

    def count_frames(self, commands: list[str], outcome: str) -> None:
        """One count per frame, labelled by its command (``unknown`` when it never parsed)."""
        for c in commands:
            self.requests.labels(command=c, outcome=outcome).inc()

    def observe_grpc(self, method: str, code: str, seconds: float) -> None:
        self.grpc.labels(method=method, code=code).inc()
        self.grpc_latency.labels(method=method).observe(seconds)

    def observe_batch(self, frames: int, inference_s: float, wait_s: float) -> None:
        self.batch_size.observe(frames)
        self.inference.observe(inference_s)
        self.queue_wait.observe(wait_s)


TRAFFIC_WINDOW_S = 10.0  # [s] over which the dashboard's request rate and latency percentiles are taken


class TrafficStats:
    """The dashboard's request rate and latency percentiles over the last ``TRAFFIC_WINDOW_S``, with a
    history sampled every ``interval_s`` (event loop only: no locking)."""

    def __init__(self, latency_window: int, history_points: int, interval_s: float) -> None:
        self._latencies: deque[tuple[float, float]] = deque(maxlen=latency_window)
        self._history: deque[list] = deque(maxlen=history_points)
        self._interval_s = interval_s
        self._last_point = 0.0
        self.served_total = 0

    def record(self, seconds: float) -> None:
        """One /act-family request's latency."""
        now = time.time()
        self._latencies.append((now, seconds))
        if now - self._last_point >= self._interval_s:
            self._last_point = now
            t = self.recent(now)
            self._history.append(
                [round(now, 3), t["requests_per_s"], t["latency_ms_p50"], t["latency_ms_p99"]]
            )

    def recent(self, now: float | None = None) -> dict:
        now = time.time() if now is None else now
        recent = [s for t, s in list(self._latencies) if now - t <= TRAFFIC_WINDOW_S]
        span = (
            min(TRAFFIC_WINDOW_S, max(now - self._latencies[0][0], 1.0))
            if self._latencies
            else TRAFFIC_WINDOW_S
        )
        q = (np.quantile(recent, [0.5, 0.99]) * 1000).tolist() if recent else [None, None]
        return {"requests_per_s": len(recent) / span, "latency_ms_p50": q[0], "latency_ms_p99": q[1]}

    def view(self, queue_frames: int) -> dict:
        return {
            "window_s": TRAFFIC_WINDOW_S,
            **self.recent(),
            "frames_served_total": self.served_total,
            "queue_frames": queue_frames,
            "history": list(self._history),  # [t, requests/s, p50 ms, p99 ms]
        }
