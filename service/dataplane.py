"""The handler every transport calls: parse and validate, batch, infer, monitor.

Routes in ``sncm.service.app`` only move bytes and headers; everything a request means happens
here, so a second transport (gRPC) calls the same methods. What is served -- the bundle and its
monitor, loaded, verified and swapped as one -- is the ``Registry``'s (``sncm.service.registry``).
Every parser reports a refused request through one counting context (``_refused``), and the batch
the inference worker answered is handed to the monitor explicitly (``ServedBatch``).
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from prometheus_client import CollectorRegistry

from sncm import machine
from sncm.commands import COMMAND_NAMES, Command
from sncm.errors import SNCMError
from sncm.frame import BRAKE, STEER, THROTTLE
from sncm.monitor import TrafficRow
from sncm.runtime import BundleRunner
from sncm.service import oip
from sncm.service.batcher import BatcherConfig, Job, MicroBatcher
from sncm.service.errors import ModelNotFoundError, UnsupportedMediaTypeError
from sncm.service.metrics import Metrics, TrafficStats
from sncm.service.parsing import RequestParsing
from sncm.service.registry import Deployment, Registry
from sncm.service.schemas import (
    ActResponse,
    Frames,
)
from sncm.service.settings import Settings

log = logging.getLogger("sncm.service")
# OIP JSON bodies larger than this are parsed in a worker process (a small one is cheaper in a thread)
JSON_IN_PROCESS_BYTES = 16 * 1024


@dataclass(frozen=True)
class ServedBatch:
    """What one batch was, handed from the inference worker to the monitor after the answers left."""

    deployment: Deployment  # the one that served it (a reload may have swapped since)
    frames: list[Frames]
    images: np.ndarray  # (B, 88, 200, 3)
    speeds: np.ndarray  # (B,)
    commands: np.ndarray  # (B,)
    steers: np.ndarray  # (B,)


@dataclass(frozen=True)
class BatchResult:
    """One job's share of a batch's outputs."""

    actions: np.ndarray  # (n, 3)
    consistency: np.ndarray  # (n,)
    posterior: np.ndarray  # (n, 4)
    model_version: str
    predicted_speed: np.ndarray | None = None  # (n,) m/s, bundles with CIL's speed head only
    batch: ServedBatch | None = None  # the whole batch this share came from (the monitor's input)


class DataPlane(RequestParsing):
    """Owns the registry, the batcher, the metrics and the request log the dashboard reads; parses
    requests as ``RequestParsing`` (``sncm.service.parsing``)."""

    def __init__(
        self, settings: Settings, registry: CollectorRegistry, policy: BundleRunner | None = None
    ) -> None:
        self.settings = settings
        self.metrics = Metrics(registry, self.state)
        self.registry = Registry(
            settings, policy, on_reload=lambda outcome: self.metrics.reloads.labels(outcome=outcome).inc()
        )
        cfg = BatcherConfig(
            max_batch=settings.max_batch_size,
            max_wait_s=settings.max_wait_ms / 1000.0,
            queue_size=settings.queue_size,
            retry_after_s=settings.retry_after_s,
            timeout_s=settings.batch_timeout_s,
        )
        # Decoding (PNG/JPEG/base64, JSON bodies, OIP tensors) runs here, off the event loop; the
        # number of requests in flight (SNCM_MAX_CONCURRENT_REQUESTS) bounds what can wait for it.
        self._decode_pool = ThreadPoolExecutor(settings.decode_threads, thread_name_prefix="sncm-decode")
        self._json_pool: ProcessPoolExecutor | None = None  # OIP JSON tensors: started on first use
        self._traffic = open(settings.traffic_log, "a", buffering=1 << 16) if settings.traffic_log else None  # noqa: SIM115
        self.batcher = MicroBatcher(
            self._run, cfg, on_batch=self.metrics.observe_batch, after_delivery=self._observe
        )
        self.traffic_stats = TrafficStats(
            settings.latency_window, settings.history_points, settings.history_interval_s
        )

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> None:
        self.batcher.start()

    def stop(self) -> None:
        self.batcher.stop()
        self._decode_pool.shutdown(wait=False, cancel_futures=True)
        if self._json_pool is not None:
            # wait: the worker is joined, not left behind (its one task is a bounded parse)
            self._json_pool.shutdown(wait=True, cancel_futures=True)
            self._json_pool = None
        if self._traffic is not None:
            self._traffic.close()
            self._traffic = None

    @property
    def ready(self) -> bool:
        return self.registry.loaded and self.batcher.health() is None

    def not_ready_reason(self) -> str:
        if not self.registry.loaded:
            return self.registry.why_not_loaded()
        return self.batcher.health() or ""

    async def offload(self, fn, *args):
        """``fn(*args)`` on the decode pool: CPU work that must not hold the event loop."""
        return await asyncio.get_running_loop().run_in_executor(self._decode_pool, fn, *args)

    @property
    def deployment(self) -> Deployment:
        return self.registry.current

    async def reload(self, bundle: str | Path | None = None) -> dict:
        """``Registry.reload``: load and verify beside the old bundle, then swap."""
        return await self.registry.reload(bundle)

    # -- inference -----------------------------------------------------------------------------
    def _run(self, jobs: list[Job]) -> list[BatchResult]:
        """Worker thread: one batch through one deployment; each job's share carries the batch."""
        dep = self.deployment  # read once: the whole batch is served by one bundle
        frames = [j.payload for j in jobs]
        images = np.concatenate([f.images for f in frames])  # (B, 88, 200, 3)
        speeds = np.concatenate([f.speeds for f in frames])  # (B,)
        commands = np.concatenate([f.commands for f in frames])  # (B,)
        actions, predicted = dep.policy.act_full(images, speeds, commands)  # (B, 3), (B,) or None
        consistency, posterior = dep.monitor.consistency(commands, actions[:, STEER])
        served = ServedBatch(dep, frames, images, speeds, commands, actions[:, STEER].copy())
        out, start = [], 0
        for f in frames:
            s = slice(start, start + len(f))
            pred = predicted[s] if predicted is not None else None
            out.append(
                BatchResult(actions[s], consistency[s], posterior[s], dep.policy.model_version, pred, served)
            )
            start += len(f)
        return out

    def _observe(self, results: list[BatchResult]) -> None:
        """Worker thread, after the batch's answers went out: the drift monitor and the traffic log."""
        served = results[0].batch if results else None
        if served is None:
            return
        dep, images = served.deployment, served.images
        agents = [a for f in served.frames for a in (f.agent_ids or [None] * len(f))]
        stamps = [t for f in served.frames for t in (f.timestamps or [None] * len(f))]
        hinted = any(f.hints is not None for f in served.frames)
        hints = [h for f in served.frames for h in (f.hints or [None] * len(f))] if hinted else None
        digests = (
            [hash(images[i].tobytes()) for i in range(len(images))] if dep.monitor.skip_repeats else None
        )
        dep.monitor.observe(served.commands, served.steers, served.speeds, agents, digests, stamps, hints)
        if self._traffic is not None:
            self._log_traffic(agents, served.commands, served.steers, served.speeds, images, stamps, hints)

    def _log_traffic(self, agents, commands, steers, speeds, images, stamps, hints=None) -> None:
        now = round(time.time(), 3)
        hints_ = hints if hints is not None else [None] * len(agents)
        rows = zip(agents, commands.tolist(), steers, speeds, images, stamps, hints_, strict=True)
        lines = [
            TrafficRow(
                now, a, c, round(float(st), 5), round(float(v), 3), hash(img.tobytes()), t, h
            ).to_json()
            for a, c, st, v, img, t, h in rows
        ]
        self._traffic.write("\n".join(lines) + "\n")

    async def infer(self, frames: Frames) -> BatchResult:
        """Run validated frames through the batcher; counts each frame's outcome."""
        labels = [COMMAND_NAMES[c] for c in frames.commands.tolist()]
        try:
            dep = self.deployment  # raises NotReadyError before anything is queued
            if frames.timestamps is not None:  # a timestamp going back for its agent: 422, nothing recorded
                dep.monitor.check_timestamps(frames.agent_ids or [None] * len(frames), frames.timestamps)
            result = await self.batcher.submit(frames, len(frames))
        except SNCMError as exc:
            self.metrics.count_frames(labels, "rejected" if exc.status_code >= 500 else "invalid")
            raise
        except Exception:
            self.metrics.count_frames(labels, "error")
            raise
        self.metrics.count_frames(labels, "ok")
        self.traffic_stats.served_total += len(frames)
        return result

    async def act(self, frames: Frames) -> list[ActResponse]:
        """Actions for validated frames, one ``ActResponse`` each."""
        r = await self.infer(frames)
        return [
            ActResponse(
                steer=float(r.actions[i, STEER]),
                throttle=float(r.actions[i, THROTTLE]),
                brake=float(r.actions[i, BRAKE]),
                command=COMMAND_NAMES[c],
                command_code=Command(c).cil_code,
                branch=c,
                consistency=float(r.consistency[i]),
                command_probabilities={
                    n: float(p) for n, p in zip(COMMAND_NAMES, r.posterior[i], strict=True)
                },
                model_version=r.model_version,
                agent_id=frames.agent_ids[i] if frames.agent_ids else None,
                predicted_speed=None if r.predicted_speed is None else float(r.predicted_speed[i]),
            )
            for i, c in enumerate(frames.commands.tolist())
        ]

    # -- monitor and state ---------------------------------------------------------------------
    def record_latency(self, seconds: float) -> None:
        """An /act-family request's latency, for the dashboard's rate and percentiles (event loop only)."""
        self.traffic_stats.record(seconds)

    def traffic(self) -> dict:
        """Request rate and latency over the last ``TRAFFIC_WINDOW_S``, with their history."""
        return self.traffic_stats.view(self.batcher.pending_frames)

    # -- Open Inference Protocol (KServe v2) -----------------------------------------------------------
    def model_parameters(self) -> dict:
        """How the served bundle runs (OIP model metadata ``parameters``): backend, precision, and the
        int8 check this CPU ran at load."""
        policy = self.deployment.policy
        check = policy.int8_check or {}
        params = {
            "backend": policy.backend_label,
            "precision": "int8" if policy.int8 else "fp32",
            "int8_setting": self.settings.int8,
            "int8_check_passed": check.get("passed"),
            "int8_check_steer_max_abs_diff": check.get("steer_max_abs_diff"),
            "int8_check_steer_bound": check.get("steer_bound"),
            "cpu_class": machine.cpu_class(),
            "notes": "; ".join(policy.notes),
        }
        return {
            k: v for k, v in params.items() if v is not None
        }  # a protocol parameter is a bool, number or string

    def model_metadata(self, model_name: str, version: str | None = None) -> dict:
        """The OIP model metadata of the served bundle (both transports)."""
        served = self.served_version(model_name, version)
        return oip.model_metadata(served, self.model_parameters(), self.deployment.policy.speed_output)

    def served_version(self, model_name: str, version: str | None = None) -> str:
        """The served model's version, after checking the OIP model name (and version, when given)."""
        if model_name != oip.MODEL_NAME:
            raise ModelNotFoundError(f"unknown model {model_name!r}; this server serves {oip.MODEL_NAME!r}")
        served = self.deployment.policy.model_version
        if version is not None and version != served:
            raise ModelNotFoundError(f"model {model_name!r} has no version {version!r}; serving {served!r}")
        return served

    async def infer_oip(
        self,
        body: bytes,
        header_length: str | None,
        model_name: str,
        version: str | None = None,
        content_encoding: str = "identity",
    ) -> tuple[bytes, dict[str, str]]:
        """One OIP infer request, transport-free: (response body, response headers)."""
        self.served_version(model_name, version)
        encoding = (content_encoding or "identity").lower()
        if encoding != "identity":
            raise UnsupportedMediaTypeError(
                f"Content-Encoding {encoding!r} is not supported", where="Content-Encoding"
            )
        if header_length is None and len(body) > JSON_IN_PROCESS_BYTES:
            req = await self._parse_oip_json_elsewhere(body)
        else:
            req = await self.offload(self._parse_oip, body, header_length)
        req.check_outputs(self.deployment.policy.speed_output)
        result = await self.infer(req.frames)
        return oip.infer_response(
            req, result.model_version, result.actions, result.consistency, result.predicted_speed
        )

    async def _parse_oip_json_elsewhere(self, body: bytes) -> oip.InferRequest:
        """The JSON form (tensors as nested lists) parsed in a worker process: parsing JSON numbers holds
        the GIL in C for milliseconds at a time, which a thread cannot hide from the event loop."""
        if self._json_pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._json_pool = ProcessPoolExecutor(
                1, mp_context=ctx, initializer=oip.exit_with_parent, initargs=(os.getpid(),)
            )
        loop = asyncio.get_running_loop()
        result = await loop.run_in_executor(
            self._json_pool, oip.parse_infer_portable, body, self.settings.max_request_frames
        )
        if result[0] == "ok":
            return result[1]
        with self._refused(["unknown"]):
            oip.raise_portable(*result[1:])

    async def parse_oip_split(self, split, inline: bool = False) -> oip.InferRequest:
        """An infer request another transport has: ``split()`` gives its JSON-shaped header and binary
        part (gRPC's message converted); validated as the HTTP body is, on the decode pool, or here
        when ``inline`` (raw tensors of a few frames: a bounded copy, cheaper than the hand-off, as
        the binary ``/act`` form is parsed)."""
        if inline:
            return self._parse_oip_split(split)
        return await self.offload(self._parse_oip_split, split)

    def _parse_oip_split(self, split) -> oip.InferRequest:
        with self._refused(["unknown"]):
            header, binary = split()
            return oip.parse_infer_header(header, binary, self.settings.max_request_frames)

    def _parse_oip(self, body: bytes, header_length: str | None) -> oip.InferRequest:
        with self._refused(["unknown"]):
            return oip.parse_infer(body, header_length, self.settings.max_request_frames)

    def monitor_view(self) -> dict:
        """GET /monitor: the bundle, every command's window against its prior, and recent traffic."""
        dep = self.deployment
        return {"model": dep.policy.describe(), "traffic": self.traffic(), **dep.monitor.snapshot()}

    def reset_monitor(self) -> dict:
        dep = self.deployment
        dep.monitor.reset()
        return {"status": "ok", "window": dep.monitor.capacity}

    def state(self) -> dict:
        """What the scrape-time metrics collector reads."""
        dep = self.registry.peek()
        base = {
            "ready": dep is not None,
            "queue_frames": self.batcher.pending_frames,
            "queue_capacity": self.settings.queue_size,
        }
        if dep is None:
            return base
        return {
            **base,
            "model": dep.policy.describe(),
            "commands": dep.monitor.state(),
            "window": dep.monitor.capacity,
        }
