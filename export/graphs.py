"""PyTorch -> ONNX: one perception graph and one graph per command branch, dynamic batch everywhere.

Exporter: ``torch.onnx.export(dynamo=True)`` (torch.export + onnxscript). The TorchScript exporter is
deprecated in this torch and warns on every call; the dynamo one emits opset 18 natively, names the
dynamic batch dimension from ``torch.export.Dim`` and runs the onnxscript optimiser (constant folding,
BatchNorm folded into Conv). See export/README.md for the opset choice.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import warnings
from pathlib import Path

import onnx
import torch
from torch import nn

from sncm.commands import COMMAND_NAMES
from sncm.export.errors import ExportError
from sncm.frame import (
    FEATURES,
    FRAME_SHAPE,
    INPUT_IMAGE,
    INPUT_SPEED,
    MAX_SPEED_MS,
    OUTPUT_ACTION,
    PREDICTED_SPEED,
)
from sncm.manifest import PERCEPTION, GraphSpec, TensorSpec, graph_file, sha256_file
from sncm.training.model import SNCMPolicy

DEFAULT_OPSET = 18  # onnxscript's torchlib is written for 18; lower opsets go through a version converter
# Below 16 the exporter's version converter has no adapter for this graph and silently keeps 18;
# the written opset is checked anyway (describe_graph).
MIN_OPSET = 16
EXPORTER = f"torch.onnx.export(dynamo=True), torch {torch.__version__}"
BATCH = "batch"


def max_opset() -> int:
    """The newest opset the installed onnx knows (onnxruntime refuses newer ones at parity time)."""
    return onnx.defs.onnx_opset_version()


_ONNX_DTYPES = {
    onnx.TensorProto.UINT8: "uint8",
    onnx.TensorProto.FLOAT: "float32",
    onnx.TensorProto.INT32: "int32",
}


# torch.onnx's dynamo exporter builds its registry of ATen -> ONNX Script functions (thousands of them)
# anew on every call: about a fifth of a bundle's export on 2 cores, five times per bundle. The
# registry depends only on the opset and is only read by an export without a custom translation
# table (ours), so one per process serves every graph. Reached through torch 2.13's private
# ``_registration`` (torch is pinned); without it each call builds its own, as before.
# SNCM_EXPORT_SHARED_REGISTRY=0 turns it off (tests/export/test_registry_cache.py compares the bytes).
_REGISTRIES: dict = {}


@contextlib.contextmanager
def _shared_registry():
    try:
        from torch.onnx._internal.exporter import _registration

        original = _registration.ONNXRegistry.__dict__["from_torchlib"]
    except (ImportError, KeyError):
        yield
        return
    if os.environ.get("SNCM_EXPORT_SHARED_REGISTRY", "1") == "0":
        yield
        return

    def shared(cls, *args, **kwargs):
        key = (cls, args, tuple(sorted(kwargs.items())))
        if key not in _REGISTRIES:
            _REGISTRIES[key] = original.__func__(cls, *args, **kwargs)
        return _REGISTRIES[key]

    _registration.ONNXRegistry.from_torchlib = classmethod(shared)
    try:
        yield
    finally:
        _registration.ONNXRegistry.from_torchlib = original


def _export(
    module: nn.Module, args: tuple, names: tuple[list[str], list[str]], path: Path, opset: int
) -> None:
    batch = torch.export.Dim(BATCH, min=1, max=4096)
    dynamic = {name: {0: batch} for name in names[0]}
    # The exporter prints progress lines and deprecation chatter; the bundle log says what matters.
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), _shared_registry():
        warnings.simplefilter("ignore")
        logging.getLogger("torch.onnx").setLevel(logging.ERROR)
        program = torch.onnx.export(
            module,
            args,
            input_names=names[0],
            output_names=names[1],
            dynamic_shapes=dynamic,
            opset_version=opset,
            dynamo=True,
            external_data=False,
            verbose=False,
        )
        program.save(str(path), external_data=False)
    _strip_stack_traces(path)


# The dynamo exporter stamps every node with the Python stack that built it: absolute source paths of
# the exporting machine (its checkout, its venv). They are not the graph's business, they make a bundle
# exported in two folders differ byte for byte, and committed bundles would carry the host's paths.
# Name scopes and the FX node text (module names, no paths) stay for debugging.
STACK_TRACE_KEY = "pkg.torch.onnx.stack_trace"


def _strip_stack_traces(path: Path) -> None:
    model = onnx.load(str(path))

    def nodes(graph):
        for node in graph.node:
            yield node
            for attr in node.attribute:
                if attr.g.node:
                    yield from nodes(attr.g)
                for g in attr.graphs:
                    yield from nodes(g)

    touched = False
    for node in [*nodes(model.graph), *(n for f in model.functions for n in f.node)]:
        keep = [p for p in node.metadata_props if p.key != STACK_TRACE_KEY]
        if len(keep) != len(node.metadata_props):
            del node.metadata_props[:]
            node.metadata_props.extend(keep)
            touched = True
    if touched:
        onnx.save(model, str(path))


def _tensor_specs(values) -> list[TensorSpec]:
    specs = []
    for v in values:
        t = v.type.tensor_type
        dims: list[int | str] = [d.dim_param if d.dim_param else int(d.dim_value) for d in t.shape.dim]
        specs.append(
            TensorSpec(name=v.name, dtype=_ONNX_DTYPES.get(t.elem_type, f"onnx:{t.elem_type}"), shape=dims)
        )
    return specs


def describe_graph(
    path: Path,
    key: str,
    expect_in: list[TensorSpec],
    expect_out: list[TensorSpec],
    file: str | None = None,
    opset: int | None = None,
) -> GraphSpec:
    """Check a written graph (onnx.checker, names, dtypes, dynamic batch) and describe it for the manifest."""
    try:
        model = onnx.load(str(path))
        onnx.checker.check_model(model, full_check=True)
    except Exception as exc:  # onnx raises several unrelated types for a bad file
        raise ExportError(f"onnx.checker rejected the graph: {exc}", where=str(path)) from None
    written = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), None)
    if opset is not None and written != opset:
        raise ExportError(f"asked for opset {opset}, the exporter wrote opset {written}", where=str(path))
    inputs, outputs = _tensor_specs(model.graph.input), _tensor_specs(model.graph.output)
    for got, want, what in ((inputs, expect_in, "inputs"), (outputs, expect_out, "outputs")):
        if got != want:
            raise ExportError(f"graph {what} are {got}, expected {want}", where=str(path))
    return GraphSpec(file=file or graph_file(key), sha256=sha256_file(path), inputs=inputs, outputs=outputs)


def perception_io(feature_dim: int, speed_output: bool = False) -> tuple[list[TensorSpec], list[TensorSpec]]:
    """The contract's perception inputs and outputs (docs/architecture.md "Bundle"), with the optional
    ``predicted_speed`` output of a model that has CIL's speed head."""
    outputs = [TensorSpec(name=FEATURES, dtype="float32", shape=[BATCH, feature_dim])]
    if speed_output:
        outputs.append(TensorSpec(name=PREDICTED_SPEED, dtype="float32", shape=[BATCH, 1]))
    return (
        [
            TensorSpec(name=INPUT_IMAGE, dtype="uint8", shape=[BATCH, *FRAME_SHAPE]),
            TensorSpec(name=INPUT_SPEED, dtype="float32", shape=[BATCH, 1]),
        ],
        outputs,
    )


class PerceptionWithSpeed(nn.Module):
    """Perception plus CIL's speed head in one graph: (features, predicted speed [m/s], >= 0)."""

    def __init__(self, model: SNCMPolicy) -> None:
        super().__init__()
        self.perception = model.perception
        self.speed_head = model.speed_head

    def forward(self, image: torch.Tensor, speed: torch.Tensor):
        features, image_features = self.perception.head(self.perception.conv_features(image), speed)
        return features, torch.relu(self.speed_head(image_features)) * MAX_SPEED_MS


def branch_io(feature_dim: int) -> tuple[list[TensorSpec], list[TensorSpec]]:
    """The contract's branch inputs and outputs."""
    return (
        [TensorSpec(name=FEATURES, dtype="float32", shape=[BATCH, feature_dim])],
        [TensorSpec(name=OUTPUT_ACTION, dtype="float32", shape=[BATCH, 3])],
    )


def export_graphs(model: SNCMPolicy, out_dir: Path, opset: int = DEFAULT_OPSET) -> dict[str, GraphSpec]:
    """Write ``perception.onnx`` and the four ``branch_<command>.onnx`` into ``out_dir``; return their specs."""
    if not MIN_OPSET <= opset <= max_opset():
        raise ExportError(
            f"opset {opset} is outside the supported {MIN_OPSET}..{max_opset()}", where="--opset"
        )
    model = model.eval()
    f = model.cfg.feature_dim
    image = torch.zeros((2, *FRAME_SHAPE), dtype=torch.uint8)
    speed = torch.ones((2, 1), dtype=torch.float32)
    features = torch.rand((2, f), dtype=torch.float32)
    specs: dict[str, GraphSpec] = {}
    with_speed = model.speed_head is not None
    p_in, p_out = perception_io(f, with_speed)
    path = out_dir / graph_file(PERCEPTION)
    module, names = (
        (PerceptionWithSpeed(model), [FEATURES, PREDICTED_SPEED])
        if with_speed
        else (model.perception, [FEATURES])
    )
    with torch.no_grad():
        _export(module, (image, speed), ([INPUT_IMAGE, INPUT_SPEED], names), path, opset)
    specs[PERCEPTION] = describe_graph(path, PERCEPTION, p_in, p_out, opset=opset)
    b_in, b_out = branch_io(f)
    for name, branch in zip(COMMAND_NAMES, model.branches, strict=True):
        path = out_dir / graph_file(name)
        with torch.no_grad():
            _export(branch, (features,), ([FEATURES], [OUTPUT_ACTION]), path, opset)
        specs[name] = describe_graph(path, name, b_in, b_out, opset=opset)
    return specs
