"""The one bundle runner: a bundle's five graphs as inference sessions, perception once per batch,
then each sample's commanded branch.

Export (parity, drift calibration, int8), the service, the tests and the benchmarks all run
bundles through ``BundleRunner``, so the thresholds are calibrated by the code that serves them.

- ``BundleRunner.load(bundle_dir, opts)``: the manifest schema, every graph's sha256, each graph's
  tensors against the contract (``sncm.frame`` names, the manifest's dtypes and shapes, a dynamic
  batch) and one blank frame through every graph, before anything may run; int8 graphs on request,
  with an honest fp32 fallback (and a note) when the bundle has none.
- ``BundleRunner.from_graphs(folder, opts)``: the graphs of a folder that has no manifest yet (the
  exporter's temp folder), contract checked by tensor names and shapes only.

One speed shape everywhere: ``speeds`` may be (B,) or (B, 1); it is fed as (B, 1) float32.
Torch-free; onnxruntime is imported here only, and only when a runner is built, so ``import
sncm`` stays light (DESIGN.md: the runner may live in ``sncm/``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sncm.commands import COMMAND_NAMES, N_COMMANDS
from sncm.errors import BundleError
from sncm.frame import FEATURES, FRAME_SHAPE, INPUT_IMAGE, INPUT_SPEED, OUTPUT_ACTION
from sncm.manifest import (
    GRAPH_KEYS,
    PERCEPTION,
    Manifest,
    graph_file,
    load_bundle_manifest,
    verify_bundle_files,
)

N_ACTION = 3  # steer, throttle, brake
ORT_TYPES = {"uint8": "tensor(uint8)", "float32": "tensor(float)", "int32": "tensor(int32)"}


@dataclass(frozen=True)
class RuntimeOptions:
    """Session knobs: one set of options for every runner."""

    intra_op_threads: int = 1  # 0 = onnxruntime decides
    inter_op_threads: int = 1
    int8: bool = False  # run the int8 graphs when the bundle has them

    def __post_init__(self) -> None:
        if self.intra_op_threads < 0 or self.inter_op_threads < 0:
            raise ValueError(
                f"thread counts must be >= 0, got intra={self.intra_op_threads} inter={self.inter_op_threads}"
            )

    def session_options(self):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = self.intra_op_threads
        so.inter_op_num_threads = self.inter_op_threads
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3  # errors only: warnings about unused initialisers are not ours to fix
        return so


def make_session(path: str | Path, opts: RuntimeOptions | None = None):
    """A CPU onnxruntime session; ``BundleError`` names a graph onnxruntime cannot load."""
    import onnxruntime as ort

    opts = opts or RuntimeOptions()
    try:
        return ort.InferenceSession(
            str(path), sess_options=opts.session_options(), providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # noqa: BLE001 (onnxruntime raises its own untyped errors for a bad graph)
        raise BundleError(f"onnxruntime cannot load the graph: {exc}", where=str(path)) from None


def contract(key: str, feature_dim: int | None) -> tuple[list[tuple], list[tuple]]:
    """(name, dtype, trailing dims) of a graph's inputs and outputs; ``None`` dims are not checked."""
    feat = [feature_dim] if feature_dim is not None else None
    if key == PERCEPTION:
        return [(INPUT_IMAGE, "uint8", list(FRAME_SHAPE)), (INPUT_SPEED, "float32", [1])], [
            (FEATURES, "float32", feat)
        ]
    return [(FEATURES, "float32", feat)], [(OUTPUT_ACTION, "float32", [N_ACTION])]


def _check_session(where: str, what: str, nodes, expected: list[tuple]) -> None:
    """The session's tensors against the contract: names, types, a dynamic batch, trailing dims."""
    actual = {n.name: n for n in nodes}
    if sorted(actual) != sorted(e[0] for e in expected):
        raise BundleError(
            f"graph {what} are {sorted(actual)}, the contract says {[e[0] for e in expected]}", where=where
        )
    for name, dtype, dims in expected:
        node = actual[name]
        if node.type != ORT_TYPES[dtype]:
            raise BundleError(
                f"{what[:-1]} {name!r} is {node.type} in the graph, expected {dtype}", where=where
            )
        if isinstance(node.shape[0], int) or (dims is not None and list(node.shape[1:]) != dims):
            raise BundleError(
                f"{what[:-1]} {name!r} has shape {node.shape} in the graph, expected [batch, *{dims}]",
                where=where,
            )


def _check_manifest(where: str, what: str, declared, expected: list[tuple]) -> None:
    """The manifest's tensor specs against the contract."""
    names = [t.name for t in declared]
    if names != [e[0] for e in expected]:
        raise BundleError(
            f"manifest {what} are {names}, the contract says {[e[0] for e in expected]}", where=where
        )
    for spec, (name, dtype, dims) in zip(declared, expected, strict=True):
        if spec.dtype != dtype or list(spec.shape[1:]) != dims or not isinstance(spec.shape[0], str):
            raise BundleError(
                f"manifest {what[:-1]} {name!r} is {spec.dtype} {spec.shape}, expected {dtype} "
                f"['batch', *{dims}]",
                where=where,
            )


class BundleRunner:
    """Five graphs (perception + one branch per command) behind ``act``; thread-safe (onnxruntime
    sessions allow concurrent ``run``)."""

    def __init__(
        self,
        folder: Path,
        sessions: dict[str, Any],
        *,
        manifest: Manifest | None = None,
        int8: bool = False,
        notes: list[str] | None = None,
    ) -> None:
        self.bundle_dir = Path(folder)
        self.manifest = manifest
        self.int8 = int8
        self.notes = list(notes or [])
        self._perception = sessions[PERCEPTION]
        self._branches = [sessions[n] for n in COMMAND_NAMES]  # index = branch index = CIL code - 2

    # -- construction ------------------------------------------------------------------------------
    @classmethod
    def load(cls, bundle_dir: str | Path, opts: RuntimeOptions | None = None) -> BundleRunner:
        """A verified bundle; ``BundleError`` names the file and what is wrong with it."""
        opts = opts or RuntimeOptions()
        bundle_dir = Path(bundle_dir)
        manifest = load_bundle_manifest(bundle_dir)
        notes = []
        use_int8 = opts.int8 and manifest.int8 is not None
        if opts.int8 and not use_int8:
            notes.append("int8 graphs were asked for but the bundle has none: serving fp32")
        verify_bundle_files(bundle_dir, manifest, int8=use_int8)
        specs = manifest.int8.graphs if use_int8 else manifest.graphs
        missing = [k for k in GRAPH_KEYS if k not in specs]
        if missing:
            raise BundleError(f"{'int8 ' if use_int8 else ''}graphs lack {missing}", where=str(bundle_dir))
        sessions = {}
        for key in GRAPH_KEYS:
            path = bundle_dir / specs[key].file
            inputs, outputs = contract(key, manifest.feature_dim)
            _check_manifest(str(path), "inputs", specs[key].inputs, inputs)
            _check_manifest(str(path), "outputs", specs[key].outputs, outputs)
            sessions[key] = cls._session(path, key, manifest.feature_dim, opts)
        runner = cls(bundle_dir, sessions, manifest=manifest, int8=use_int8, notes=notes)
        runner.smoke_test()
        return runner

    @classmethod
    def from_graphs(cls, folder: str | Path, opts: RuntimeOptions | None = None) -> BundleRunner:
        """The graphs of a folder without a manifest (an export in progress); ``opts.int8`` picks the twins."""
        opts = opts or RuntimeOptions()
        folder = Path(folder)
        sessions = {
            key: cls._session(folder / graph_file(key, opts.int8), key, None, opts) for key in GRAPH_KEYS
        }
        return cls(folder, sessions, int8=opts.int8)

    @staticmethod
    def _session(path: Path, key: str, feature_dim: int | None, opts: RuntimeOptions):
        sess = make_session(path, opts)
        inputs, outputs = contract(key, feature_dim)
        _check_session(str(path), "inputs", sess.get_inputs(), inputs)
        _check_session(str(path), "outputs", sess.get_outputs(), outputs)
        return sess

    def smoke_test(self) -> None:
        """One blank frame through perception and every branch: shapes right and values finite."""
        image = np.zeros((N_COMMANDS, *FRAME_SHAPE), dtype=np.uint8)
        try:
            out = self.act(image, np.zeros(N_COMMANDS, np.float32), np.arange(N_COMMANDS))
        except Exception as exc:  # noqa: BLE001 (a graph that loads but cannot run is a bad bundle, not a bug here)
            raise BundleError(
                f"the graphs fail on a blank frame: {exc}", where=str(self.bundle_dir)
            ) from None
        if out.shape != (N_COMMANDS, N_ACTION) or not np.isfinite(out).all():
            raise BundleError(
                f"blank-frame actions are {out.shape} with non-finite values", where=str(self.bundle_dir)
            )

    # -- running -----------------------------------------------------------------------------------
    def features(self, images: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Perception: (B, 88, 200, 3) uint8 and (B,) or (B, 1) m/s -> (B, F) float32."""
        feed = {
            INPUT_IMAGE: np.ascontiguousarray(images, np.uint8),
            INPUT_SPEED: np.asarray(speeds, np.float32).reshape(-1, 1),
        }
        return self._perception.run([FEATURES], feed)[0]

    def branch(self, index: int, features: np.ndarray) -> np.ndarray:
        """Branch ``index`` (CIL code - 2): (B, F) -> (B, 3) [steer, throttle, brake]."""
        return self._branches[index].run(
            [OUTPUT_ACTION], {FEATURES: np.ascontiguousarray(features, np.float32)}
        )[0]

    def act(self, images: np.ndarray, speeds: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """(B, 88, 200, 3) uint8, (B,) m/s, (B,) branch indices -> (B, 3); perception once per batch."""
        feats = self.features(images, speeds)
        commands = np.asarray(commands)
        out = np.empty((len(commands), N_ACTION), dtype=np.float32)
        for c in np.unique(commands):
            idx = np.flatnonzero(commands == c)
            out[idx] = self.branch(int(c), feats[idx])
        return out

    def act_batched(
        self, images: np.ndarray, speeds: np.ndarray, commands: np.ndarray, batch: int = 64
    ) -> np.ndarray:
        """``act`` in chunks of ``batch`` frames (bounded memory on thousands of frames)."""
        parts = [
            self.act(images[i : i + batch], speeds[i : i + batch], commands[i : i + batch])
            for i in range(0, len(images), batch)
        ]
        return np.concatenate(parts) if parts else np.empty((0, N_ACTION), np.float32)

    # -- description -------------------------------------------------------------------------------
    @property
    def model_version(self) -> str:
        return self.manifest.model_version if self.manifest else ""

    @property
    def model_name(self) -> str:
        return self.manifest.model_name if self.manifest else ""

    def describe(self) -> dict:
        """What /monitor and /admin/reload report about the bundle being run."""
        m = self.manifest
        return {
            "model_name": m.model_name if m else None,
            "model_version": m.model_version if m else None,
            "source_checkpoint_sha256": m.source_checkpoint_sha256 if m else None,
            "bundle": str(self.bundle_dir),
            "int8": self.int8,
            "created_at": m.created_at if m else None,
            "memory_capacity": m.memory_capacity if m else None,
            "notes": list(self.notes),
        }
