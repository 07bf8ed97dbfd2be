"""The handler every transport calls: parse and validate, batch, infer, monitor, reload.

Routes in ``sncm.service.app`` only move bytes and headers; everything a request means happens
here, so a gRPC or message-queue front end could call the same methods. The served bundle and its
monitor form one ``Deployment`` behind a single reference: a batch reads it once and uses that
bundle throughout, and a reload swaps the reference only after the new bundle is fully verified,
so requests in flight during a swap finish on the old one.
"""

from __future__ import annotations

import asyncio
import ctypes
import gc
import json
import logging
import multiprocessing
import os
import re
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from prometheus_client import CollectorRegistry

from sncm import machine
from sncm.commands import COMMAND_NAMES, Command, parse_command
from sncm.errors import InvalidInputError, SNCMError
from sncm.frame import BRAKE, FRAME_SHAPE, STEER, THROTTLE, validate_speed
from sncm.runtime import BundleRunner, RuntimeOptions
from sncm.service import oip
from sncm.service.batcher import BatcherConfig, Job, MicroBatcher
from sncm.service.decode import decode_base64, decode_frame
from sncm.service.errors import (
    ForbiddenPathError,
    ModelNotFoundError,
    NotReadyError,
    ReloadFailedError,
    UnsupportedMediaTypeError,
)
from sncm.service.metrics import Metrics, TrafficStats
from sncm.service.monitor import SteeringMonitor
from sncm.service.schemas import (
    MAX_REQUEST_SPEED_MS,
    ActBatchRequest,
    ActRequest,
    ActResponse,
    Frames,
    json_body,
    validate_body,
)
from sncm.service.settings import Settings

log = logging.getLogger("sncm.service")
# OIP JSON bodies larger than this are parsed in a worker process (a small one is cheaper in a thread)
JSON_IN_PROCESS_BYTES = 16 * 1024
_ABS_PATH = re.compile(r"(?<![\w.])/(?:[^\s:'\"]+/)+([^\s:'\"/]+)")


def _release_memory() -> None:
    """After a reload: collect the old deployment's cycles, then hand freed heap back to the OS
    (glibc keeps what onnxruntime freed in its arenas, which showed as RSS growing with each reload)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim
        pass


def _public(message: str) -> str:
    """A message fit for a response body: absolute paths cut to their last part, memory addresses gone."""
    message = _ABS_PATH.sub(lambda m: m.group(1), message)
    return re.sub(r" at 0x[0-9a-fA-F]+", "", message)


@dataclass(frozen=True)
class Deployment:
    """A verified policy and the monitor built from its manifest; swapped as one."""

    policy: BundleRunner
    monitor: SteeringMonitor
    loaded_at: float


@dataclass(frozen=True)
class BatchResult:
    """One job's share of a batch's outputs."""

    actions: np.ndarray  # (n, 3)
    consistency: np.ndarray  # (n,)
    posterior: np.ndarray  # (n, 4)
    model_version: str
    predicted_speed: np.ndarray | None = None  # (n,) m/s, bundles with CIL's speed head only


def _command_labels(frames: list) -> list[str]:
    """Best-effort command label per raw frame, for counting rejected requests."""
    out = []
    for f in frames:
        try:
            out.append(parse_command(f.get("command")).label if isinstance(f, dict) else "unknown")
        except (SNCMError, TypeError, ValueError):
            out.append("unknown")
    return out or ["unknown"]


class DataPlane:
    """Owns the deployment, the batcher, the metrics and the request log the dashboard reads."""

    def __init__(
        self, settings: Settings, registry: CollectorRegistry, policy: BundleRunner | None = None
    ) -> None:
        self.settings = settings
        self.metrics = Metrics(registry, self.state)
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
            self._run, cfg, on_batch=self.metrics.observe_batch, after_delivery=self._observe_last
        )
        self._last_batch: tuple | None = (
            None  # what the monitor sees of the batch just answered (worker only)
        )
        self._deployment: Deployment | None = self._deploy(policy) if policy is not None else None
        self._reload_lock = asyncio.Lock()
        self.load_error: str | None = None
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
        return self._deployment is not None and self.batcher.health() is None

    def not_ready_reason(self) -> str:
        if self._deployment is None:
            return _public(self.load_error) if self.load_error else "no bundle loaded yet"
        return self.batcher.health() or ""

    async def offload(self, fn, *args):
        """``fn(*args)`` on the decode pool: CPU work that must not hold the event loop."""
        return await asyncio.get_running_loop().run_in_executor(self._decode_pool, fn, *args)

    @property
    def deployment(self) -> Deployment:
        dep = self._deployment
        if dep is None:
            why = f": {self.load_error}" if self.load_error else " yet"
            raise NotReadyError(f"no bundle is loaded{why}")
        return dep

    def _deploy(self, policy: BundleRunner) -> Deployment:
        st = self.settings
        monitor = SteeringMonitor.from_manifest(
            policy.manifest,
            history_points=st.history_points,
            history_interval_s=st.history_interval_s,
            min_speed=st.monitor_min_speed_ms,
            agent_share=st.monitor_agent_share,
            skip_repeats=st.monitor_skip_repeats,
            passage_gap_s=st.monitor_passage_gap_s,
        )
        return Deployment(policy, monitor, time.time())

    def _load(self, path: Path) -> Deployment:
        st = self.settings
        opts = RuntimeOptions(
            st.intra_op_threads,
            st.inter_op_threads,
            st.int8_option(),
            backend=st.backend,
            openvino_precision=st.openvino_precision,
        )
        policy = BundleRunner.load(path, opts)
        log.info(
            "bundle %s: %s on %s (int8 setting %s, check %s)%s",
            policy.model_version,
            "int8" if policy.int8 else "fp32",
            policy.backend_label,
            st.int8,
            policy.int8_check,
            "".join(f"; {n}" for n in policy.notes),
        )
        return self._deploy(policy)

    def _reload_path(self, bundle: str | None) -> Path:
        """The bundle a reload may load: the configured one, or a folder inside the bundle root.

        Refusals never say whether a path exists (no probing of the host's files through this route).
        """
        if not bundle:
            if self.settings.bundle is None:
                raise InvalidInputError("no bundle given and SNCM_BUNDLE is not set", where="bundle")
            return self.settings.bundle
        root = self.settings.reload_root()
        if root is None:
            raise ForbiddenPathError("reloading another bundle needs SNCM_BUNDLE_ROOT", where="bundle")
        candidate = Path(bundle)
        if not candidate.is_absolute():
            candidate = root / candidate
        resolved = candidate.resolve()
        if resolved != root and root not in resolved.parents:
            raise ForbiddenPathError("the bundle must be a folder inside the bundle root", where="bundle")
        return resolved

    async def reload(self, bundle: str | Path | None = None) -> dict:
        """Load and verify ``bundle`` (default: the configured one) beside the old, then swap atomically."""
        path = self._reload_path(str(bundle) if bundle else None)
        async with self._reload_lock:
            old = self._deployment
            try:
                new = await asyncio.to_thread(self._load, path)
            except Exception as exc:  # any failure to load is the bundle's, and the old one keeps serving
                self.metrics.reloads.labels(outcome="failed").inc()
                serving = f"still serving {old.policy.model_version}" if old else "nothing is being served"
                if not isinstance(exc, SNCMError):
                    log.exception("unexpected error loading %s", path)
                self.load_error = str(exc)
                reason = _public(str(exc)) if isinstance(exc, SNCMError) else "unexpected error (logged)"
                raise ReloadFailedError(f"bundle {path.name!r} not loaded ({serving}): {reason}") from None
            self._deployment = new  # one reference store: atomic for every reader
            self.load_error = None
            self.metrics.reloads.labels(outcome="ok").inc()
        log.info("serving %s from %s", new.policy.model_version, path)
        previous = old.policy.describe() if old else None
        del old
        await asyncio.to_thread(_release_memory)
        return {"status": "ok", "serving": new.policy.describe(), "previous": previous}

    # -- parsing -------------------------------------------------------------------------------
    def _frames(self, reqs: list[ActRequest], prefix: str) -> Frames:
        images = np.empty((len(reqs), *FRAME_SHAPE), dtype=np.uint8)
        for i, r in enumerate(reqs):
            where = f"{prefix}.{i}.image" if prefix else "image"
            images[i] = decode_frame(decode_base64(r.image, where), r.format, where)
        speeds = np.array([r.speed for r in reqs], dtype=np.float32)
        commands = np.array([int(parse_command(r.command)) for r in reqs], dtype=np.int64)
        return Frames(images, speeds, commands, [r.agent_id for r in reqs])

    def _json(self, body: bytes) -> object:
        try:
            return json_body(body)
        except InvalidInputError:
            self.metrics.count_frames(["unknown"], "invalid")
            raise

    def parse_act_body(self, body: bytes) -> Frames:
        """A JSON /act body (bytes) to one validated frame (decode pool)."""
        return self.parse_act(self._json(body))

    def parse_act_batch_body(self, body: bytes) -> Frames:
        """A JSON /act/batch body (bytes) to validated frames (decode pool)."""
        return self.parse_act_batch(self._json(body))

    async def parse_binary_async(
        self, body: bytes, fmt: str, speed: object, command: object, agent_id: str | None
    ) -> Frames:
        """``parse_binary``: raw frames inline (a bounded copy), PNG/JPEG on the decode pool."""
        if fmt == "raw":
            return self.parse_binary(body, fmt, speed, command, agent_id)
        return await self.offload(self.parse_binary, body, fmt, speed, command, agent_id)

    def parse_act(self, obj: object) -> Frames:
        """A JSON /act body (already parsed) to one validated frame."""
        try:
            return self._frames([validate_body(ActRequest, obj)], "")
        except InvalidInputError:
            self.metrics.count_frames(_command_labels([obj]), "invalid")
            raise

    def parse_act_batch(self, obj: object) -> Frames:
        """A JSON /act/batch body to validated frames (at most ``max_request_frames``)."""
        raw = obj.get("frames") if isinstance(obj, dict) else None
        raw = raw if isinstance(raw, list) else []
        try:
            if len(raw) > self.settings.max_request_frames:
                raise InvalidInputError(
                    f"{len(raw)} frames in one request; at most {self.settings.max_request_frames}",
                    where="frames",
                )
            return self._frames(validate_body(ActBatchRequest, obj).frames, "frames")
        except InvalidInputError:
            self.metrics.count_frames(_command_labels(raw), "invalid")
            raise

    def parse_binary(
        self, body: bytes, fmt: str, speed: object, command: object, agent_id: str | None
    ) -> Frames:
        """The binary /act form: the body is the frame, speed and command come beside it."""
        label = _command_labels([{"command": command}])
        try:
            if speed is None:
                raise InvalidInputError(
                    "missing: the binary form takes speed as a query parameter", where="speed"
                )
            if command is None:
                raise InvalidInputError(
                    "missing: the binary form takes command as a query parameter", where="command"
                )
            v = validate_speed(speed, where="speed")
            if v > MAX_REQUEST_SPEED_MS:
                raise InvalidInputError(
                    f"must be at most {MAX_REQUEST_SPEED_MS:g} m/s, got {v}", where="speed"
                )
            cmd = parse_command(command)
            image = decode_frame(body, fmt, where="body")  # type: ignore[arg-type]
        except InvalidInputError:
            self.metrics.count_frames(label, "invalid")
            raise
        return Frames(image[None], np.array([v], dtype=np.float32), np.array([int(cmd)]), [agent_id])

    # -- inference -----------------------------------------------------------------------------
    def _run(self, jobs: list[Job]) -> list[BatchResult]:
        """Worker thread: one batch through one deployment, then the monitor."""
        dep = self.deployment  # read once: the whole batch is served by one bundle
        frames = [j.payload for j in jobs]
        images = np.concatenate([f.images for f in frames])  # (B, 88, 200, 3)
        speeds = np.concatenate([f.speeds for f in frames])  # (B,)
        commands = np.concatenate([f.commands for f in frames])  # (B,)
        actions, predicted = dep.policy.act_full(images, speeds, commands)  # (B, 3), (B,) or None
        consistency, posterior = dep.monitor.consistency(commands, actions[:, STEER])
        self._last_batch = (dep, frames, images, speeds, commands, actions[:, STEER].copy())
        out, start = [], 0
        for f in frames:
            s = slice(start, start + len(f))
            pred = predicted[s] if predicted is not None else None
            out.append(BatchResult(actions[s], consistency[s], posterior[s], dep.policy.model_version, pred))
            start += len(f)
        return out

    def _observe_last(self) -> None:
        """Worker thread, after the batch's answers went out: the drift monitor and the traffic log."""
        if self._last_batch is None:
            return
        dep, frames, images, speeds, commands, steers = self._last_batch
        self._last_batch = None
        agents = [a for f in frames for a in (f.agent_ids or [None] * len(f))]
        digests = (
            [hash(images[i].tobytes()) for i in range(len(images))] if dep.monitor.skip_repeats else None
        )
        dep.monitor.observe(commands, steers, speeds, agents, digests)
        if self._traffic is not None:
            self._log_traffic(agents, commands, steers, speeds, images)

    def _log_traffic(self, agents, commands, steers, speeds, images) -> None:
        now = round(time.time(), 3)
        lines = [
            json.dumps(
                [now, a, COMMAND_NAMES[c], round(float(st), 5), round(float(v), 3), hash(img.tobytes())]
            )
            for a, c, st, v, img in zip(agents, commands.tolist(), steers, speeds, images, strict=True)
        ]
        self._traffic.write("\n".join(lines) + "\n")

    async def infer(self, frames: Frames) -> BatchResult:
        """Run validated frames through the batcher; counts each frame's outcome."""
        labels = [COMMAND_NAMES[c] for c in frames.commands.tolist()]
        try:
            self.deployment  # noqa: B018  (raises NotReadyError before anything is queued)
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
        result = await self.infer(req.frames)
        return oip.infer_response(req, result.model_version, result.actions, result.consistency)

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
        self.metrics.count_frames(["unknown"], "invalid")
        oip.raise_portable(*result[1:])

    def _parse_oip(self, body: bytes, header_length: str | None) -> oip.InferRequest:
        try:
            return oip.parse_infer(body, header_length, self.settings.max_request_frames)
        except InvalidInputError:
            self.metrics.count_frames(["unknown"], "invalid")
            raise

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
        dep = self._deployment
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
