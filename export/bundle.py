"""``export_bundle``: checkpoint -> verified bundle directory, written to a temp folder and moved in whole."""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sncm.commands import COMMAND_NAMES, N_COMMANDS
from sncm.errors import InvalidInputError
from sncm.export.calibration import CalibrationConfig, calibrate
from sncm.export.errors import ExportError
from sncm.export.frames import ValidationFrames, read_validation_frames
from sncm.export.graphs import DEFAULT_OPSET, EXPORTER, MIN_OPSET, export_graphs, max_opset
from sncm.export.parity import check_parity
from sncm.export.plot import plot_calibration
from sncm.export.quantize import quantize_bundle
from sncm.export.reference import monitor_reference
from sncm.frame import STEER
from sncm.manifest import Manifest, load_bundle_manifest, sha256_file, verify_bundle_files, write_manifest
from sncm.monitor import ReferenceConfig
from sncm.runtime import BundleRunner, RuntimeOptions
from sncm.training.checkpoint import Checkpoint, load_checkpoint, model_from_checkpoint
from sncm.training.priors import validate_priors

PLOT_FILE = "drift_calibration.png"


@dataclass(frozen=True)
class ExportConfig:
    """Everything ``export_bundle`` can be told; validated here so bad values fail before any work."""

    val_dir: Path | None = None  # CIL folder of validation frames: parity on real frames, calibration, int8
    opset: int = DEFAULT_OPSET
    name: str = "sncm"
    version: str = ""  # "": step-<the checkpoint's step>
    int8: bool = False
    force: bool = False
    tolerance: float = 1e-4
    max_val_frames: int = 2000
    memory_capacity: int | None = None  # None: from the checkpoint's config
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    threads: int = 1  # onnxruntime intra-op threads for parity and calibration
    progress: bool = False
    # demonstrations the monitor's passage reference is built from (None: val_dir; neither: no
    # reference, the served monitor gives no passage verdicts)
    reference_dir: Path | None = None
    command_blind: bool = False  # every branch gets follow_lane's weights (the monitor's negative control)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)  # how the reference is built

    def __post_init__(self) -> None:
        if self.val_dir is not None:
            object.__setattr__(self, "val_dir", Path(self.val_dir))
        if self.reference_dir is not None:
            object.__setattr__(self, "reference_dir", Path(self.reference_dir))

        if self.int8 and self.val_dir is None:
            raise ExportError(
                "--int8 needs --val: static quantization is calibrated on validation frames", where="--int8"
            )
        if not MIN_OPSET <= self.opset <= max_opset():
            raise ExportError(
                f"opset {self.opset} is outside the supported {MIN_OPSET}..{max_opset()}", where="--opset"
            )
        if not self.tolerance > 0:
            raise ExportError(f"tolerance must be > 0, got {self.tolerance}", where="tolerance")
        if not self.name.strip():
            raise ExportError("model name must not be empty", where="--name")
        if self.max_val_frames < 1:
            raise ExportError(
                f"max_val_frames must be >= 1, got {self.max_val_frames}", where="max_val_frames"
            )
        if self.memory_capacity is not None and self.memory_capacity < 1:
            raise ExportError(
                f"memory capacity must be >= 1, got {self.memory_capacity}", where="memory_capacity"
            )


def make_command_blind(model) -> None:
    """Every branch of ``model`` (in place) gets the follow_lane branch's weights: a policy that
    ignores its command, the negative control of the monitor's evaluation."""
    state = model.branches[0].state_dict()
    for branch in model.branches[1:]:
        branch.load_state_dict(state)


def _priors_of(ckpt: Checkpoint, where: str) -> np.ndarray:
    arr = ckpt.priors.double().numpy()
    try:
        return validate_priors(arr, where)  # the trainer's own check: (4, 200), each row sums to 1
    except InvalidInputError as exc:
        raise ExportError(exc.message, where=where) from None


def _check_target(out_dir: Path, force: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ExportError("exists and is not a directory", where=str(out_dir))
    if out_dir.is_dir() and any(out_dir.iterdir()) and not force:
        raise ExportError("already exists and is not empty; pass --force to replace it", where=str(out_dir))


def _move_into_place(tmp: Path, out_dir: Path) -> None:
    """Rename the finished temp folder onto ``out_dir``; an old bundle is set aside first, then removed."""
    old = None
    if out_dir.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old-", dir=out_dir.parent))
        old.rmdir()
        out_dir.rename(old)
    tmp.rename(out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def steering_by_command(runner: BundleRunner, val: ValidationFrames) -> list[np.ndarray]:
    """The bundle's own steering on each validation frame, grouped by the frame's command."""
    actions = runner.act_batched(val.images, val.speeds, val.commands)
    return [actions[val.commands == i, STEER] for i in range(N_COMMANDS)]


def export_bundle(
    checkpoint_path: str | Path, out_dir: str | Path, config: ExportConfig | None = None
) -> Path:
    """Export ``checkpoint_path`` to a bundle at ``out_dir`` and return its path.

    ``config`` (an ``ExportConfig``) is everything else it can be told. Nothing is written at
    ``out_dir`` unless every graph passes ``onnx.checker`` and parity within ``tolerance`` (on random
    inputs and, with ``val_dir``, real frames), the drift calibration ran
    and the manifest validates against its own files. ``ExportError`` (or ``CheckpointError``,
    ``DatasetError``) says what failed and where.
    """
    cfg = config or ExportConfig()
    out_dir = Path(out_dir).resolve()
    _check_target(out_dir, cfg.force)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; a bundle is read by the service's user too
    try:
        _build(Path(checkpoint_path), tmp, cfg, cfg.val_dir)
        _check_target(out_dir, cfg.force)  # another process may have written there meanwhile
        _move_into_place(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


class _Stages:
    """One tqdm bar over the export's stages: ``with stages("parity"): ...``."""

    NAMES = (
        "read checkpoint",
        "onnx export",
        "parity",
        "drift calibration",
        "monitor reference",
        "int8",
        "manifest + PNG",
    )

    def __init__(self, enabled: bool) -> None:
        self.bar = tqdm(total=len(self.NAMES), desc="export", disable=not enabled, unit="stage")

    @contextlib.contextmanager
    def __call__(self, name: str):
        self.bar.set_postfix_str(name, refresh=False)
        yield
        self.bar.update()

    def close(self) -> None:
        self.bar.close()


def _build(checkpoint_path: Path, tmp: Path, cfg: ExportConfig, val_dir: str | Path | None) -> Manifest:
    stage = _Stages(cfg.progress)
    try:
        with stage("read checkpoint"):
            ckpt = load_checkpoint(checkpoint_path)
            model = model_from_checkpoint(ckpt)
            if cfg.command_blind:
                make_command_blind(model)
            priors = _priors_of(ckpt, str(checkpoint_path))
            window = cfg.memory_capacity or ckpt.memory_capacity
            val = read_validation_frames(val_dir, cfg.max_val_frames) if val_dir is not None else None
        with stage("onnx export"):
            graphs = export_graphs(model, tmp, cfg.opset)
        with stage("parity"):
            runner = BundleRunner.from_graphs(tmp, RuntimeOptions(intra_op_threads=cfg.threads))
            parity = check_parity(model, runner, cfg.tolerance, val)
        with stage("drift calibration"):
            outputs = steering_by_command(runner, val) if val is not None else None
            drift, details = calibrate(priors, window, cfg.calibration, outputs)
        with stage("monitor reference"):
            demos = cfg.reference_dir or cfg.val_dir
            reference = monitor_reference(demos, cfg=cfg.reference) if demos is not None else None
        with stage("int8"):
            int8_report = quantize_bundle(tmp, val, runner, threads=cfg.threads) if cfg.int8 else None
        with stage("manifest + PNG"):
            manifest = Manifest(
                model_name=cfg.name,
                model_version=cfg.version or f"step-{ckpt.step}",
                created_at=datetime.now(UTC).isoformat(timespec="seconds"),
                source_checkpoint_sha256=sha256_file(checkpoint_path),
                opset=cfg.opset,
                exporter=EXPORTER,
                feature_dim=model.cfg.feature_dim,
                graphs=graphs,
                int8=int8_report,
                priors={n: priors[i].tolist() for i, n in enumerate(COMMAND_NAMES)},
                memory_capacity=window,
                drift=drift,
                monitor=reference,
                parity=parity,
                training={**_training_summary(ckpt, val), "command_blind": cfg.command_blind},
            )
            write_manifest(tmp, manifest)
            plot_calibration(tmp / PLOT_FILE, manifest, details)
            # The bundle must load the way the service loads it before it is moved into place.
            verify_bundle_files(tmp, load_bundle_manifest(tmp))
    finally:
        stage.close()
    return manifest


def _training_summary(ckpt: Checkpoint, val: ValidationFrames | None) -> dict[str, Any]:
    summary = {
        "step": ckpt.step,
        "model_config": ckpt.model_config.to_dict(),
        "config": ckpt.config.to_dict() if ckpt.config is not None else None,
        "metrics": ckpt.metrics,  # plain floats (the trainer logs them)
        # how it was trained: the resolved precision (fp32 / bf16 / fp16) and seconds of training
        "precision": ckpt.extra.get("precision"),
        "train_seconds": ckpt.extra.get("train_seconds"),
    }
    if val is not None:
        summary["validation_frames"] = {"n": len(val), "files": val.files, "per_command": val.per_command()}
    return summary
