"""``--int8``: onnxruntime static quantization (QDQ, per-channel int8 weights, uint8 activations),
calibrated on validation frames, with its own parity against the fp32 graphs."""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

from sncm.commands import COMMAND_NAMES
from sncm.export.errors import ExportError
from sncm.export.frames import ValidationFrames
from sncm.export.graphs import branch_io, describe_graph, perception_io
from sncm.frame import FEATURES, INPUT_IMAGE, INPUT_SPEED, STEER
from sncm.manifest import PERCEPTION, GraphSpec, Int8Report, graph_file
from sncm.runtime import BundleRunner, RuntimeOptions

MAX_CALIBRATION_FRAMES = 512
CALIBRATION_BATCH = 32


class _Feeds(CalibrationDataReader):
    """Hands onnxruntime's calibrator one input dict per batch."""

    def __init__(self, feeds: list[dict[str, np.ndarray]]) -> None:
        self._it = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)


def _quantize(src: Path, dst: Path, feeds: list[dict[str, np.ndarray]], work: Path) -> None:
    pre = work / f"{src.stem}.pre.onnx"
    quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
    quantize_static(
        str(pre),
        str(dst),
        _Feeds(feeds),
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        calibrate_method=CalibrationMethod.MinMax,
        calibration_providers=["CPUExecutionProvider"],
    )


def _batches(n: int) -> list[slice]:
    return [slice(i, min(i + CALIBRATION_BATCH, n)) for i in range(0, n, CALIBRATION_BATCH)]


def quantize_bundle(folder: Path, val: ValidationFrames, fp32: BundleRunner, threads: int = 1) -> Int8Report:
    """Write ``*.int8.onnx`` twins of the five graphs in ``folder`` and measure int8 against fp32."""
    if val is None or len(val) == 0:
        raise ExportError("int8 quantization needs validation frames", where="--val")
    n = min(len(val), MAX_CALIBRATION_FRAMES)
    images, speeds, commands = val.images[:n], val.speeds[:n], val.commands[:n]
    feats = np.concatenate([fp32.features(images[s], speeds[s]) for s in _batches(n)])
    logging.getLogger("onnxruntime.quantization").setLevel(logging.ERROR)
    specs: dict[str, GraphSpec] = {}
    with tempfile.TemporaryDirectory(dir=folder) as work:
        perception_feeds = [{INPUT_IMAGE: images[s], INPUT_SPEED: speeds[s]} for s in _batches(n)]
        dst = folder / graph_file(PERCEPTION, int8=True)
        _quantize(folder / graph_file(PERCEPTION), dst, perception_feeds, Path(work))
        specs[PERCEPTION] = _spec(dst, PERCEPTION, *perception_io(feats.shape[1], fp32.speed_output))
        # Branches are calibrated on every frame's fp32 features: wider ranges than one command's frames.
        branch_feeds = [{FEATURES: feats[s]} for s in _batches(n)]
        for name in COMMAND_NAMES:
            dst = folder / graph_file(name, int8=True)
            _quantize(folder / graph_file(name), dst, branch_feeds, Path(work))
            specs[name] = _spec(dst, name, *branch_io(feats.shape[1]))
    int8 = BundleRunner.from_graphs(folder, RuntimeOptions(intra_op_threads=threads, int8=True))
    steer_err, action_err = 0.0, 0.0
    for s in _batches(n):
        want = fp32.act(images[s], speeds[s], commands[s])
        got = int8.act(images[s], speeds[s], commands[s])
        steer_err = max(steer_err, float(np.abs(got[:, STEER] - want[:, STEER]).max()))
        action_err = max(action_err, float(np.abs(got - want).max()))
    return Int8Report(
        graphs=specs, steer_max_abs_diff=steer_err, action_max_abs_diff=action_err, calibration_frames=n
    )


def _spec(path: Path, key: str, inputs, outputs) -> GraphSpec:
    """Like the fp32 description (checker, names, dynamic batch), under the int8 file name."""
    return describe_graph(path, key, inputs, outputs, file=path.name)
