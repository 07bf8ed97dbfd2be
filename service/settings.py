"""Service settings: pydantic-settings, env prefix ``SNCM_``; ``sncm-serve --help`` mirrors every field."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from sncm.monitor import IntakeRules

_INTAKE = IntakeRules()  # the monitor's defaults, written once in sncm.monitor

MIB = 1 << 20
MIN_TOKEN_CHARS = 16


# settings renamed for the flag table (sncm/cli.py): the old names are refused, not ignored
RENAMED = {"intra_op_threads": "threads"}


class Settings(BaseSettings):
    """Everything ``sncm-serve`` can be told; each field reads ``SNCM_<NAME>`` from the environment."""

    model_config = SettingsConfigDict(env_prefix="SNCM_", extra="forbid", validate_default=True)

    bundle: Path | None = Field(
        default=None,
        description="Bundle directory written by sncm-export (manifest.json + ONNX graphs). Without one the "
        "server starts not ready; POST /admin/reload can load one later.",
    )
    host: str = Field(default="127.0.0.1", description="Address to listen on (0.0.0.0 in a container).")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port to listen on.")
    grpc_port: int | None = Field(
        default=None,
        ge=0,
        le=65535,
        description="Also serve the Open Inference Protocol over gRPC (inference.GRPCInferenceService and "
        "grpc.health.v1) on this port, in the same process and through the same batcher and monitor; "
        "None (the default): no gRPC endpoint. Needs the grpc extra (pip install sncm[grpc]).",
    )
    grpc_max_concurrent_calls: int = Field(
        default=256, ge=1, description="gRPC calls handled at once; RESOURCE_EXHAUSTED beyond it."
    )
    int8: Literal["auto", "true", "false"] = Field(
        default="false",
        description="int8 graphs: false (fp32), true (the bundle's int8 graphs, refused when they fail this CPU's "
        "check; fp32, with a note, when the bundle has none), or auto (int8 where the bundle has them and they pass the check: on the bundle's check frames, within its "
        "recorded int8 error plus a margin of fp32; else fp32). /v2/models/sncm, /monitor and the log say "
        "which was chosen and what was measured.",
    )
    backend: Literal["auto", "onnxruntime", "openvino"] = Field(
        default="auto",
        description="Inference backend: onnxruntime (CPU provider), openvino (the same ONNX graphs, bf16 where "
        "the CPU has BF16; pip install 'sncm[openvino]'), or auto (openvino where installed and the CPU has "
        "BF16, else onnxruntime). A backend other than onnxruntime serves a bundle only after its actions "
        "agree with onnxruntime's at load (steer within 0.005); auto falls back to onnxruntime, and says so "
        "in /monitor, when they do not.",
    )
    openvino_precision: Literal["bf16", "f32"] = Field(
        default="bf16", description="OpenVINO's inference precision (INFERENCE_PRECISION_HINT)."
    )
    threads: int = Field(
        default=1,
        ge=0,
        description="Intra-op threads per graph session, either backend (0 = the backend decides).",
    )
    inter_op_threads: int = Field(
        default=1, ge=0, description="onnxruntime inter-op threads per session (0 = onnxruntime decides)."
    )
    max_batch_size: int = Field(
        default=32,
        ge=1,
        le=1024,
        description="Most frames the micro-batcher puts through the graphs at once.",
    )
    max_wait_ms: float = Field(
        default=0.0,
        ge=0.0,
        le=1000.0,
        description="Longest a frame waits for others to join its batch [ms]. 0 = take whatever queued while the "
        "last batch ran (on CPU that batches under load already, and a lone client waits for nothing).",
    )
    queue_size: int = Field(
        default=512,
        ge=1,
        description="Most frames waiting for inference; beyond it requests get 503 with Retry-After.",
    )
    retry_after_s: float = Field(
        default=1.0, gt=0, description="Retry-After sent with a 503 for a full queue [s]."
    )
    max_request_frames: int = Field(
        default=64, ge=1, description="Most frames in one /act/batch or OIP infer request (422 above)."
    )
    max_body_bytes: int = Field(
        default=16 * MIB, ge=1024, description="Largest request body accepted [bytes]; 413 above."
    )
    max_header_bytes: int = Field(
        default=16 * 1024,
        ge=1024,
        le=MIB,
        description="Largest request line + headers [bytes]; 431 and the connection closed above (sncm's "
        "protocol layer on uvicorn).",
    )
    header_timeout_s: float = Field(
        default=10.0,
        gt=0,
        description="A request's headers must all arrive within this time of the connection opening or the "
        "previous response [s]; a client that trickles them is disconnected.",
    )
    body_timeout_s: float = Field(
        default=30.0,
        gt=0,
        description="A declared body must arrive within this time of its headers [s]; 408 and close after.",
    )
    keep_alive_s: int = Field(
        default=5, ge=1, description="Idle keep-alive connections are closed after this [s] (uvicorn)."
    )
    max_concurrent_requests: int = Field(
        default=256,
        ge=1,
        description="Requests handled at once (health and metrics excluded); 503 + Retry-After beyond it.",
    )
    max_connections: int = Field(
        default=2048,
        ge=1,
        description="Open connections + tasks beyond which uvicorn answers 503 itself (a backstop for floods).",
    )
    graceful_shutdown_s: int = Field(
        default=15, ge=0, description="On SIGTERM, in-flight requests get this long to finish [s] (uvicorn)."
    )
    decode_threads: int = Field(
        default=1,
        ge=1,
        le=16,
        description="Threads that decode PNG/JPEG/base64 frames and OIP tensors off the event loop.",
    )
    batch_timeout_s: float = Field(
        default=10.0,
        gt=0,
        description="A request whose batch has not come back within this time gets 503; a worker stuck "
        "longer than this makes /v2/health/ready false.",
    )
    allowed_hosts: list[str] | None = Field(
        default=None,
        description="Host header values accepted (400 otherwise); '*' = any. Default: localhost names when "
        "bound to loopback (no DNS rebinding from a browser), any otherwise. Comma-separated in the env.",
    )
    bundle_root: Path | None = Field(
        default=None,
        description="POST /admin/reload loads only bundles inside this folder. Default: the folder holding "
        "SNCM_BUNDLE (none at all without SNCM_BUNDLE).",
    )
    admin_token: SecretStr | None = Field(
        default=None,
        description="Bearer token for POST /admin/reload and /monitor/reset (16 characters at least); admin "
        "endpoints answer 403 when unset. Prefer the SNCM_ADMIN_TOKEN variable to the flag (flags show in ps).",
    )
    history_points: int = Field(
        default=600,
        ge=10,
        description="D_B points per command kept for the dashboard (one per history_interval_s).",
    )
    history_interval_s: float = Field(
        default=1.0, gt=0, description="Seconds between two D_B history points on the dashboard [s]."
    )
    monitor_min_speed_ms: float = Field(
        default=_INTAKE.frame_min_speed,
        ge=0,
        description="Frames slower than this [m/s] are left out of the drift monitor (a car waiting at a "
        "junction says nothing about command following).",
    )
    monitor_agent_share: float = Field(
        default=_INTAKE.agent_share,
        ge=0.5,
        le=1,
        description="Most of a full monitor window one agent_id may hold while other agents feed it too "
        "(0.5 to 1; 1 = no cap).",
    )
    monitor_skip_repeats: bool = Field(
        default=_INTAKE.skip_repeats,
        description="Leave out of the monitor a frame identical to the same agent's previous one (counted: "
        "a passage made mostly of repeated frames is 'frozen' and feeds the input verdict).",
    )
    monitor_passage_gap_s: float = Field(
        default=_INTAKE.gap_s,
        gt=0,
        description="An agent silent this long [s] has its open passage closed and judged (a passage also "
        "ends when the agent's command changes). Give each vehicle, or each episode, its own agent_id.",
    )
    traffic_log: Path | None = Field(
        default=None,
        description="Append one JSON line per served frame here (time, agent, command, steer, speed, frame "
        "digest): the closed-loop traffic benchmarks/bench_monitor.py calibrates and checks the monitor on. "
        "Off by default (it costs a write per frame).",
    )
    latency_window: int = Field(
        default=2000, ge=10, description="Recent request latencies kept for the dashboard's p50/p99."
    )
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        default="info", description="uvicorn and service log level."
    )
    access_log: bool = Field(default=False, description="Log one line per request (uvicorn's access log).")

    @field_validator("int8", mode="before")
    @classmethod
    def _int8_mode(cls, v):
        """Booleans and their usual spellings (1/0, yes/no, on/off) as ``true`` / ``false``."""
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            low = v.strip().lower()
            return {
                "1": "true",
                "yes": "true",
                "on": "true",
                "0": "false",
                "no": "false",
                "off": "false",
            }.get(low, low)
        return v

    def int8_option(self) -> bool | str:
        """The runner's ``RuntimeOptions.int8``: ``False``, ``True`` or ``"auto"``."""
        return {"false": False, "true": True, "auto": "auto"}[self.int8]

    @field_validator("allowed_hosts", mode="before")
    @classmethod
    def _split_hosts(cls, v):
        if isinstance(v, str):
            return [h.strip() for h in v.split(",") if h.strip()]
        return v

    @field_validator("admin_token")
    @classmethod
    def _token_length(cls, v: SecretStr | None) -> SecretStr | None:
        if v is not None and 0 < len(v.get_secret_value()) < MIN_TOKEN_CHARS:
            raise ValueError(f"must be at least {MIN_TOKEN_CHARS} characters")
        return v

    def hosts(self) -> list[str]:
        """The Host allow-list in force (see ``allowed_hosts``)."""
        if self.allowed_hosts is not None:
            return self.allowed_hosts
        if self.host in ("127.0.0.1", "localhost", "::1"):
            return ["127.0.0.1", "localhost", "::1", "[::1]"]
        return ["*"]

    def reload_root(self) -> Path | None:
        """The folder /admin/reload may load from, resolved; ``None``: only the configured bundle."""
        root = self.bundle_root or (self.bundle.parent if self.bundle is not None else None)
        return root.resolve() if root is not None else None

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data):
        for old, new in RENAMED.items():
            if f"SNCM_{old.upper()}" in os.environ or (isinstance(data, dict) and old in data):
                raise ValueError(f"SNCM_{old.upper()} / {old} is now SNCM_{new.upper()} / {new}")
        return data

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.max_request_frames > self.queue_size:
            raise ValueError(
                f"max_request_frames ({self.max_request_frames}) must be <= queue_size ({self.queue_size}): "
                "a request that large could never be queued"
            )
        return self

    def monitor_intake(self) -> IntakeRules:
        """The monitor's intake rules these settings give."""
        return IntakeRules(
            frame_min_speed=self.monitor_min_speed_ms,
            agent_share=self.monitor_agent_share,
            skip_repeats=self.monitor_skip_repeats,
            gap_s=self.monitor_passage_gap_s,
        )

    def admin_token_value(self) -> str | None:
        """The admin token, or ``None`` when admin endpoints are disabled (an empty string counts as unset)."""
        if self.admin_token is None:
            return None
        return self.admin_token.get_secret_value() or None
