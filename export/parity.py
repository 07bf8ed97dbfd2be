"""Parity: the exported graphs against the PyTorch model, on random inputs and validation frames."""

from __future__ import annotations

import numpy as np
import torch

from sncm.commands import COMMAND_NAMES
from sncm.export.errors import ParityError
from sncm.export.frames import ValidationFrames
from sncm.frame import FRAME_SHAPE, MAX_SPEED_MS
from sncm.manifest import PERCEPTION, GraphParity, ParityReport
from sncm.runtime import BundleRunner
from sncm.training.model import SNCMPolicy

RANDOM_BATCHES = (1, 17, 14)  # odd sizes on purpose: the batch dimension must be dynamic
MAX_VAL_PARITY_FRAMES = 256


def _torch_outputs(
    model: SNCMPolicy, images: np.ndarray, speeds: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Features (B, F) and every branch's action (B, 4, 3) from PyTorch, in eval mode."""
    with torch.no_grad():
        feats = model.perception(torch.from_numpy(images), torch.from_numpy(speeds))
        actions = torch.stack([b(feats) for b in model.branches], dim=1)
    return feats.numpy(), actions.numpy()


def _compare(
    model: SNCMPolicy, runner: BundleRunner, images: np.ndarray, speeds: np.ndarray
) -> tuple[dict, float]:
    """Largest |ONNX - torch| per graph (branches fed torch's features) and end to end."""
    t_feats, t_actions = _torch_outputs(model, images, speeds)
    o_feats = runner.features(images, speeds)
    diffs = {PERCEPTION: float(np.abs(o_feats - t_feats).max())}
    e2e = 0.0
    for i, name in enumerate(COMMAND_NAMES):
        diffs[name] = float(np.abs(runner.branch(i, t_feats) - t_actions[:, i]).max())
        e2e = max(e2e, float(np.abs(runner.branch(i, o_feats) - t_actions[:, i]).max()))
    return diffs, e2e


def _merge(parts: list[tuple[dict, float]], n: int) -> tuple[dict[str, GraphParity], float]:
    keys = parts[0][0].keys()
    per_graph = {k: GraphParity(max_abs_diff=max(p[0][k] for p in parts), n_samples=n) for k in keys}
    return per_graph, max(p[1] for p in parts)


def random_inputs(batch: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Uniform random frames (uint8) and speeds in [0, 25] m/s."""
    images = rng.integers(0, 256, size=(batch, *FRAME_SHAPE), dtype=np.uint8)
    speeds = rng.uniform(0.0, MAX_SPEED_MS, size=(batch, 1)).astype(np.float32)
    return images, speeds


def check_parity(
    model: SNCMPolicy,
    runner: BundleRunner,
    tolerance: float,
    val: ValidationFrames | None = None,
    seed: int = 0,
) -> ParityReport:
    """Measure parity; raise ``ParityError`` naming the graph when any difference exceeds ``tolerance``."""
    rng = np.random.default_rng(seed)
    parts = [_compare(model, runner, *random_inputs(b, rng)) for b in RANDOM_BATCHES]
    random, e2e = _merge(parts, sum(RANDOM_BATCHES))
    validation = None
    if val is not None:
        n = min(len(val), MAX_VAL_PARITY_FRAMES)
        chunks = [
            _compare(model, runner, val.images[i : i + 64], val.speeds[i : i + 64]) for i in range(0, n, 64)
        ]
        validation, e2e_val = _merge(chunks, n)
        e2e = max(e2e, e2e_val)
    report = ParityReport(
        tolerance=tolerance, random=random, validation=validation, end_to_end_max_abs_diff=e2e
    )
    worst = worst_graph(report)
    if worst[1] > tolerance:
        raise ParityError(
            f"largest |ONNX - PyTorch| is {worst[1]:.3g} on {worst[0]}, above the tolerance {tolerance:.3g}",
            where=f"parity ({worst[0]})",
        )
    return report


def worst_graph(report: ParityReport) -> tuple[str, float]:
    """The (graph, difference) with the largest difference in the report, end to end included."""
    items = [(f"{k} (random)", v.max_abs_diff) for k, v in report.random.items()]
    items += [(f"{k} (validation)", v.max_abs_diff) for k, v in (report.validation or {}).items()]
    items.append(("end to end", report.end_to_end_max_abs_diff))
    return max(items, key=lambda kv: kv[1])
