"""Round trip: checkpoint -> bundle -> onnxruntime equals PyTorch, per branch, batch sizes 1 and 17."""

import json

import numpy as np
import pytest
import torch

from sncm.commands import COMMAND_NAMES
from sncm.frame import FRAME_SHAPE
from sncm.manifest import GRAPH_KEYS, graph_file, load_bundle_manifest, verify_bundle_files
from sncm.runtime import BundleRunner
from sncm.training.checkpoint import load_checkpoint, model_from_checkpoint


@pytest.fixture(scope="module")
def model(tiny_checkpoint):
    return model_from_checkpoint(load_checkpoint(tiny_checkpoint))


@pytest.fixture(scope="module")
def runner(tiny_bundle):
    return BundleRunner.load(tiny_bundle)


@pytest.mark.parametrize("batch", [1, 17])
def test_every_branch_matches_pytorch(model, runner, tiny_bundle, batch):
    tol = load_bundle_manifest(tiny_bundle).parity.tolerance
    rng = np.random.default_rng(batch)
    images = rng.integers(0, 256, size=(batch, *FRAME_SHAPE), dtype=np.uint8)
    speeds = rng.uniform(0, 25, size=(batch, 1)).astype(np.float32)
    with torch.no_grad():
        want = model.forward_all(torch.from_numpy(images), torch.from_numpy(speeds)).numpy()  # (B, 4, 3)
    for i, name in enumerate(COMMAND_NAMES):
        got = runner.act(images, speeds, np.full(batch, i))
        assert got.shape == (batch, 3), name
        assert np.abs(got - want[:, i]).max() <= tol, name


def test_manifest_describes_the_files(tiny_bundle, tiny_checkpoint):
    m = load_bundle_manifest(tiny_bundle)
    verify_bundle_files(tiny_bundle, m)
    assert set(m.graphs) == set(GRAPH_KEYS)
    for key, spec in m.graphs.items():
        assert spec.file == graph_file(key)
        assert spec.inputs[0].shape[0] == "batch" and spec.outputs[0].shape[0] == "batch"
    assert m.opset == 18 and m.memory_capacity == 200 and m.drift.window == 200
    assert m.drift.method == "validation_outputs"
    assert m.parity.validation is not None
    assert max(g.max_abs_diff for g in m.parity.random.values()) <= m.parity.tolerance
    assert (tiny_bundle / "drift_calibration.png").stat().st_size > 10_000
    raw = json.loads((tiny_bundle / "manifest.json").read_text())
    assert raw["format_version"] == 4  # 2: int8 check frames; 3: the monitor's reference; 4: typed
    assert raw["monitor"]["method"] == "expert_passages" and set(raw["monitor"]["commands"]) == set(
        GRAPH_KEYS[1:]
    )


def test_graphs_carry_no_stack_traces_or_paths_of_the_exporting_machine(tiny_bundle):
    import sys
    from pathlib import Path

    import onnx

    from sncm.export.graphs import STACK_TRACE_KEY

    checkout = str(Path(__file__).resolve().parents[2]).encode()
    env = sys.prefix.encode()
    for key in GRAPH_KEYS:
        path = tiny_bundle / graph_file(key)
        raw = path.read_bytes()
        assert checkout not in raw and env not in raw, key
        model = onnx.load(str(path))
        props = [p.key for n in model.graph.node for p in n.metadata_props]
        assert props, "the exporter's other node metadata (name scopes) stays"
        assert STACK_TRACE_KEY not in props, key
