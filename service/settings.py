"""Service settings: pydantic-settings, env prefix ``SNCM_``; ``sncm-serve --help`` mirrors every field."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

MIB = 1 << 20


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
    int8: bool = Field(
        default=False,
        description="Serve the bundle's int8 graphs when it has them (falls back to fp32, and says so, when not).",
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
    intra_op_threads: int = Field(
        default=1, ge=0, description="Intra-op threads per graph session (0 = the backend decides)."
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
    admin_token: SecretStr | None = Field(
        default=None,
        description="Bearer token for POST /admin/reload and /monitor/reset; admin endpoints answer 403 when unset. "
        "Prefer the SNCM_ADMIN_TOKEN variable to the flag (flags show in ps).",
    )
    history_points: int = Field(
        default=600,
        ge=10,
        description="D_B points per command kept for the dashboard (one per history_interval_s).",
    )
    history_interval_s: float = Field(
        default=1.0, gt=0, description="Seconds between two D_B history points on the dashboard [s]."
    )
    latency_window: int = Field(
        default=2000, ge=10, description="Recent request latencies kept for the dashboard's p50/p99."
    )
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        default="info", description="uvicorn and service log level."
    )
    access_log: bool = Field(default=False, description="Log one line per request (uvicorn's access log).")

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.max_request_frames > self.queue_size:
            raise ValueError(
                f"max_request_frames ({self.max_request_frames}) must be <= queue_size ({self.queue_size}): "
                "a request that large could never be queued"
            )
        return self

    def admin_token_value(self) -> str | None:
        """The admin token, or ``None`` when admin endpoints are disabled (an empty string counts as unset)."""
        if self.admin_token is None:
            return None
        return self.admin_token.get_secret_value() or None
