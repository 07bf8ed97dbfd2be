"""The bundle manifest: a versioned pydantic schema, read by ``sncm-export inspect`` and ``sncm-serve``.

A bundle is a directory with ``manifest.json``, ``perception.onnx`` and one ``branch_<command>.onnx``
per command (optionally int8 twins). ``load_bundle_manifest`` validates the schema;
``verify_bundle_files`` checks every graph's presence and sha256 and names the file that is wrong.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from sncm.commands import CIL_CODES, COMMAND_NAMES
from sncm.errors import BundleError
from sncm.frame import FRAME_CHANNELS, FRAME_HEIGHT, FRAME_WIDTH
from sncm.monitor.schema import REFERENCE_FORMAT, MonitorReference
from sncm.steering import N_BINS, STEER_HIGH, STEER_LOW

# Format 2: an int8 bundle carries the frames its int8 graphs are checked on at load
# (``Int8Report.check``). Format 3: the monitor's reference, the demonstrations' passages (``monitor``,
# see ``sncm.monitor``). Format 4 (this sncm writes it): the reference typed and whole (every field
# written, the vehicle's source named); a format-3 reference is upgraded on load
# (``sncm.monitor.schema.upgrade``). Formats 1 and 2 still load: their int8 graphs cannot be checked
# (format 1) and their monitor is uncalibrated (no passage verdicts; formats 1 and 2).
FORMAT_VERSION = 4
READABLE_VERSIONS = (1, 2, 3, 4)
MANIFEST_FILE = "manifest.json"
INT8_CHECK_FILE = "int8_check.npz"
PERCEPTION = "perception"
GRAPH_KEYS: tuple[str, ...] = (PERCEPTION, *COMMAND_NAMES)


def graph_file(key: str, int8: bool = False) -> str:
    """File name of a graph: ``perception.onnx`` or ``branch_left.onnx`` (``*.int8.onnx`` for int8)."""
    stem = PERCEPTION if key == PERCEPTION else f"branch_{key}"
    return f"{stem}.int8.onnx" if int8 else f"{stem}.onnx"


def _names_every_command(v: dict, what: str) -> dict:
    """A per-command mapping must name exactly the four commands."""
    if set(v) != set(COMMAND_NAMES):
        raise ValueError(f"{what} must name exactly {list(COMMAND_NAMES)}, got {sorted(v)}")
    return v


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TensorSpec(_Strict):
    name: str
    dtype: Literal["uint8", "float32", "int32"]
    shape: list[int | str]  # a string names a dynamic dimension ("batch")


_PLAIN_FILE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,127}")


class GraphSpec(_Strict):
    file: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    inputs: list[TensorSpec]
    outputs: list[TensorSpec]

    @field_validator("file")
    @classmethod
    def _plain_file_name(cls, v: str) -> str:
        """A graph is a file directly inside the bundle: no folders, no '..', nothing absolute."""
        if not _PLAIN_FILE.fullmatch(v) or v in (".", ".."):
            raise ValueError(
                f"must be a plain file name inside the bundle (letters, digits, . _ -), got {v[:80]!r}"
            )
        return v


class FrameSpec(_Strict):
    height: Literal[FRAME_HEIGHT] = FRAME_HEIGHT
    width: Literal[FRAME_WIDTH] = FRAME_WIDTH
    channels: Literal[FRAME_CHANNELS] = FRAME_CHANNELS
    layout: Literal["HWC"] = "HWC"
    dtype: Literal["uint8"] = "uint8"
    color: Literal["RGB"] = "RGB"
    normalisation: str = "x / 255, HWC -> CHW, inside perception.onnx"


class SpeedSpec(_Strict):
    unit: Literal["m/s"] = "m/s"
    max: float = 25.0


class SteeringBins(_Strict):
    n_bins: Literal[N_BINS] = N_BINS
    low: float = STEER_LOW
    high: float = STEER_HIGH


class GraphParity(_Strict):
    max_abs_diff: float
    n_samples: int


class ParityReport(_Strict):
    """Largest |ONNX - PyTorch| per graph key, on random inputs and (when given) validation frames."""

    tolerance: float
    random: dict[str, GraphParity]
    validation: dict[str, GraphParity] | None = None
    end_to_end_max_abs_diff: float  # frame -> action through perception + branch, every command


class CommandThreshold(_Strict):
    threshold: float = Field(gt=0)
    false_alarm_rate: float = Field(ge=0, le=1)  # measured in the calibration trials


class DriftCalibration(_Strict):
    method: Literal["validation_outputs", "prior_sampling"]
    window: int = Field(gt=0)  # N: samples in the live histogram (the memory capacity)
    min_samples: int = Field(gt=0)  # no drift verdict until this many samples are held
    trials: int = Field(gt=0)
    quantile: float = Field(gt=0, lt=1)
    thresholds: dict[str, CommandThreshold]
    description: str = ""

    @field_validator("thresholds")
    @classmethod
    def _every_command(cls, v: dict[str, CommandThreshold]) -> dict[str, CommandThreshold]:
        return _names_every_command(v, "thresholds")


class Int8Check(_Strict):
    """Frames shipped in the bundle (``int8_check.npz``: images, speeds, commands) and what int8
    arithmetic gives on them, so every serving CPU checks its own int8 kernels at load.

    ``steer_max_abs_diff`` / ``action_max_abs_diff``: the int8 graphs run node by node as written
    (quantise, dequantise, fp32 operators: onnxruntime without graph optimisation), against the fp32
    graphs: the quantisation error itself, the same on every CPU. ``kernel_*``: the exporting CPU's
    fused int8 kernels on the same frames (``exported_on`` says which CPU).
    """

    file: str = INT8_CHECK_FILE
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    frames: int = Field(gt=0)
    steer_max_abs_diff: float = Field(ge=0)
    action_max_abs_diff: float = Field(ge=0)
    kernel_steer_max_abs_diff: float = Field(ge=0)
    kernel_action_max_abs_diff: float = Field(ge=0)
    reduce_range: bool  # weights quantised to 7 bits (no 16-bit saturation on CPUs without VNNI)
    exported_on: dict[str, Any] = Field(default_factory=dict)  # sncm.machine.describe()

    @field_validator("file")
    @classmethod
    def _plain_file_name(cls, v: str) -> str:
        if v != INT8_CHECK_FILE:
            raise ValueError(f"must be {INT8_CHECK_FILE!r}, got {v[:80]!r}")
        return v


class Int8Report(_Strict):
    graphs: dict[str, GraphSpec]
    steer_max_abs_diff: float  # int8 vs fp32 end to end, on the calibration frames (the exporting CPU)
    action_max_abs_diff: float
    calibration_frames: int
    check: Int8Check | None = None  # format 2 and later: what every serving CPU checks at load


class Manifest(_Strict):
    format_version: Literal[1, 2, 3, 4] = FORMAT_VERSION
    model_name: str
    model_version: str
    created_at: str
    source_checkpoint_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    opset: int
    exporter: str
    feature_dim: int = Field(gt=0)
    graphs: dict[str, GraphSpec]
    int8: Int8Report | None = None
    frame: FrameSpec = FrameSpec()
    speed: SpeedSpec = SpeedSpec()
    commands: dict[str, int] = Field(default_factory=lambda: dict(CIL_CODES))
    steering_bins: SteeringBins = SteeringBins()
    priors: dict[str, list[float]]
    memory_capacity: int = Field(gt=0)
    drift: DriftCalibration
    monitor: MonitorReference | None = None  # format 3 and later: the passage reference (None: exported
    # without demonstrations, or format 1/2: the monitor gives no passage verdicts)
    parity: ParityReport
    training: dict[str, Any] = Field(default_factory=dict)  # summary: steps, losses, resolved config

    @field_validator("graphs")
    @classmethod
    def _graph_keys(cls, v: dict[str, GraphSpec]) -> dict[str, GraphSpec]:
        if set(v) != set(GRAPH_KEYS):
            missing = sorted(set(GRAPH_KEYS) - set(v))
            extra = sorted(set(v) - set(GRAPH_KEYS))
            raise ValueError(
                f"graphs must be exactly {list(GRAPH_KEYS)} (missing {missing}, unexpected {extra})"
            )
        return v

    @field_validator("commands")
    @classmethod
    def _command_codes(cls, v: dict[str, int]) -> dict[str, int]:
        if v != CIL_CODES:
            raise ValueError(f"command codes must be {CIL_CODES}, got {v}")
        return v

    @field_validator("priors")
    @classmethod
    def _priors(cls, v: dict[str, list[float]]) -> dict[str, list[float]]:
        if set(v) != set(COMMAND_NAMES):
            raise ValueError(f"priors must name exactly {list(COMMAND_NAMES)}, got {sorted(v)}")
        for name, p in v.items():
            if len(p) != N_BINS:
                raise ValueError(f"prior {name!r} has {len(p)} bins, expected {N_BINS}")
            if any((not math.isfinite(x)) or x < 0 for x in p):
                raise ValueError(f"prior {name!r} has negative or non-finite entries")
            if abs(sum(p) - 1.0) > 1e-4:
                raise ValueError(f"prior {name!r} sums to {sum(p):.6f}, expected 1")
        return v

    @model_validator(mode="before")
    @classmethod
    def _reference_format(cls, data):
        """A format-4 manifest stores the reference whole: one without its format is refused, not upgraded."""
        if isinstance(data, dict) and isinstance(data.get("monitor"), dict):
            if data.get("format_version") == FORMAT_VERSION and "format" not in data["monitor"]:
                raise ValueError(
                    f"monitor: a format-{FORMAT_VERSION} manifest's reference needs format {REFERENCE_FORMAT}"
                )
        return data

    @model_validator(mode="after")
    def _graph_files(self) -> Manifest:
        for key, spec in self.graphs.items():
            if spec.file != graph_file(key):
                raise ValueError(f"graph {key!r} must be stored as {graph_file(key)!r}, not {spec.file!r}")
        return self

    @model_validator(mode="after")
    def _int8_check_from_format_2(self) -> Manifest:
        if self.format_version >= 2 and self.int8 is not None and self.int8.check is None:
            raise ValueError(
                "int8: a format-2 manifest with int8 graphs must carry their check frames (check)"
            )
        return self


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _format_validation(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "<root>"
        parts.append(f"{loc}: {e['msg']}")
    return "; ".join(parts)


def load_bundle_manifest(bundle_dir: str | Path) -> Manifest:
    """Read and validate ``manifest.json``; ``BundleError`` names the file and the bad field."""
    path = Path(bundle_dir) / MANIFEST_FILE
    if not path.is_file():
        raise BundleError("manifest.json not found: not a bundle directory", where=str(bundle_dir))
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"cannot parse JSON: {exc}", where=str(path)) from None
    if not isinstance(raw, dict):
        raise BundleError("the manifest must be a JSON object", where=str(path))
    version = raw.get("format_version")
    if version not in READABLE_VERSIONS:
        raise BundleError(
            f"unknown format_version {version!r}; this sncm reads format versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}",
            where=str(path),
        )
    try:
        return Manifest.model_validate(raw)
    except ValidationError as exc:
        raise BundleError(f"invalid manifest: {_format_validation(exc)}", where=str(path)) from None


def read_graph(bundle_dir: str | Path, spec: GraphSpec | Int8Check, where: str | None = None) -> bytes:
    """A graph file's (or the int8 check frames') bytes, checked against the manifest's sha256
    (callers load these very bytes); ``BundleError`` names ``where`` (default: the file's path)."""
    path = Path(bundle_dir) / spec.file
    where = where or str(path)
    if not path.is_file():
        raise BundleError("graph file named in the manifest is missing", where=where)
    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if digest != spec.sha256:
        raise BundleError(
            f"sha256 mismatch: manifest says {spec.sha256[:12]}…, file has {digest[:12]}… "
            "(the file was changed after export)",
            where=where,
        )
    return data


def verify_bundle_files(bundle_dir: str | Path, manifest: Manifest, *, int8: bool = True) -> None:
    """Check every graph the manifest names exists and has its sha256; raise ``BundleError`` naming the file."""
    specs = list(manifest.graphs.values())
    if int8 and manifest.int8 is not None:
        specs += list(manifest.int8.graphs.values())
        if manifest.int8.check is not None:
            specs.append(manifest.int8.check)
    for spec in specs:
        read_graph(bundle_dir, spec)


def write_manifest(bundle_dir: str | Path, manifest: Manifest) -> Path:
    """Write ``manifest.json`` (pretty, stable key order)."""
    path = Path(bundle_dir) / MANIFEST_FILE
    path.write_text(manifest.model_dump_json(indent=2) + "\n", encoding="utf-8")
    return path
