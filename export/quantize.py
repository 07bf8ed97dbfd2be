"""``--int8``: onnxruntime static quantization (QDQ, per-channel int8 weights, uint8 activations),
calibrated on validation frames, with its own parity against the fp32 graphs.

**Weights in 7 bits** (``reduce_range``). On CPUs without VNNI (AVX2 or AVX-512 without
AVX512-VNNI: AMD Zen 2, Intel Skylake-SP), onnxruntime's and OpenVINO's u8 x s8 kernels add products
in pairs into 16-bit sums (``vpmaddubsw``), and a pair of large activations (up to 255) times large
weights (up to 127) saturates at 32767. Measured on the suite's tiny bundle on an AVX-512 Xeon without
VNNI: both backends' fused int8 perception departed from the int8 arithmetic itself (the graph run
node by node) by 12 % and 19 % of the feature scale on validation frames, the steer by up to 0.12 and
0.39. With 7-bit weights a pair sums to at most 2 x 255 x 63 < 32767, both matched it to one
quantisation step (0.4 %), and the quantisation error against fp32 was unchanged (0.5 % vs 0.6 %).

**Check frames.** ``CHECK_FRAMES`` validation frames (balanced over the commands) travel in the bundle
(``int8_check.npz``), with the int8 arithmetic's difference from fp32 on them (the graphs run without
graph optimisation: the same on every CPU) and the exporting CPU's kernels' (``Int8Check``). The runner
runs them again at load on the serving CPU.
"""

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

from sncm import machine
from sncm.commands import COMMAND_NAMES, N_COMMANDS
from sncm.export.errors import ExportError
from sncm.export.frames import ValidationFrames
from sncm.export.graphs import branch_io, describe_graph, perception_io
from sncm.frame import FEATURES, INPUT_IMAGE, INPUT_SPEED, STEER
from sncm.manifest import (
    INT8_CHECK_FILE,
    PERCEPTION,
    GraphSpec,
    Int8Check,
    Int8Report,
    graph_file,
    sha256_file,
)
from sncm.runtime import BundleRunner, RuntimeOptions, max_action_diff, write_check_frames

MAX_CALIBRATION_FRAMES = 512
CALIBRATION_BATCH = 32
CHECK_FRAMES = 32  # shipped in the bundle: 8 per command where the validation set has them
REDUCE_RANGE = True  # 7-bit weights: no 16-bit saturation on CPUs without VNNI (module docstring)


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
        reduce_range=REDUCE_RANGE,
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
    check = _check(folder, val, fp32, int8, threads)
    return Int8Report(
        graphs=specs,
        steer_max_abs_diff=steer_err,
        action_max_abs_diff=action_err,
        calibration_frames=n,
        check=check,
    )


def check_frame_indices(commands: np.ndarray, n: int = CHECK_FRAMES) -> np.ndarray:
    """Up to ``n`` frame indices, as even over the commands as the frames allow (spread over the set)."""
    per = max(1, n // N_COMMANDS)
    picks = []
    for c in range(N_COMMANDS):
        idx = np.flatnonzero(commands == c)
        if len(idx):
            picks.append(idx[np.unique(np.linspace(0, len(idx) - 1, min(per, len(idx))).astype(int))])
    chosen = np.concatenate(picks) if picks else np.empty(0, np.int64)
    if len(chosen) < n:  # a command with few frames: fill with others, spread over the set
        rest = np.setdiff1d(np.arange(len(commands)), chosen)
        extra = rest[np.unique(np.linspace(0, len(rest) - 1, min(n - len(chosen), len(rest))).astype(int))]
        chosen = np.concatenate([chosen, extra]) if len(rest) else chosen
    return np.sort(chosen[:n])


def _check(
    folder: Path, val: ValidationFrames, fp32: BundleRunner, int8: BundleRunner, threads: int
) -> Int8Check:
    """Write the check frames and measure int8 against fp32 on them: the arithmetic, and this CPU's kernels."""
    idx = check_frame_indices(val.commands)
    images, speeds, commands = val.images[idx], val.speeds[idx].reshape(-1), val.commands[idx]
    path = folder / INT8_CHECK_FILE
    write_check_frames(path, images, speeds, commands)
    exact = BundleRunner.from_graphs(
        folder, RuntimeOptions(intra_op_threads=threads, int8=True, graph_optimization=False)
    )
    steer, action = max_action_diff(exact, fp32, images, speeds, commands)
    k_steer, k_pedals = max_action_diff(int8, fp32, images, speeds, commands)
    return Int8Check(
        sha256=sha256_file(path),
        frames=len(idx),
        steer_max_abs_diff=steer,
        action_max_abs_diff=max(steer, action),
        kernel_steer_max_abs_diff=k_steer,
        kernel_action_max_abs_diff=max(k_steer, k_pedals),
        reduce_range=REDUCE_RANGE,
        exported_on=machine.describe(),
    )


def _spec(path: Path, key: str, inputs, outputs) -> GraphSpec:
    """Like the fp32 description (checker, names, dynamic batch), under the int8 file name."""
    return describe_graph(path, key, inputs, outputs, file=path.name)
