"""The one bundle runner: a bundle's five graphs as inference sessions, perception once per batch,
then each sample's commanded branch.

Export (parity, drift calibration, int8), the service, the tests and the benchmarks all run
bundles through ``BundleRunner``, so the thresholds are calibrated by the code that serves them.

- ``BundleRunner.load(bundle_dir, opts)``: the manifest schema, every graph's sha256, each graph's
  tensors against the contract (``sncm.frame`` names, the manifest's dtypes and shapes, a dynamic
  batch) and one blank frame through every graph, before anything may run; int8 graphs on request
  (``int8`` True or ``"auto"``), checked on this CPU against fp32 over the check frames the bundle
  carries (``_load_int8``): ``True`` refuses graphs that fail, ``"auto"`` serves fp32; either way,
  and when the bundle has no int8 graphs, ``notes`` says so.
- ``BundleRunner.from_graphs(folder, opts)``: the graphs of a folder that has no manifest yet (the
  exporter's temp folder), contract checked by tensor names and shapes only.

Backends (``RuntimeOptions.backend``): ``onnxruntime`` (CPU provider, the reference) or ``openvino``
(the same ONNX files, bf16 inference where the CPU has BF16: AMX / AVX-512-BF16); ``auto`` picks
OpenVINO bf16 only where the package is installed and the CPU has BF16. A bundle stays ONNX: a
backend other than the reference serves it only after the bundle's own graphs, run on both, agree
within ``STEER_TOLERANCE`` / ``PEDAL_TOLERANCE`` on ``PARITY_FRAMES`` deterministic frames (``backend_parity``); under
``auto`` a failing check falls back to onnxruntime and says so in ``notes``.

Every graph is read once into memory, hashed, and the session is built from those bytes, so the
file cannot change between the sha256 check and the load.

One speed shape everywhere: ``speeds`` may be (B,) or (B, 1); it is fed as (B, 1) float32.
Torch-free; onnxruntime and openvino are imported here only, and only when a runner is built, so
``import sncm`` stays light (docs/architecture.md: the runner may live in ``sncm/``).
"""

from __future__ import annotations

import functools
import io
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from sncm import machine
from sncm.commands import COMMAND_NAMES, N_COMMANDS
from sncm.errors import BundleError
from sncm.frame import FEATURES, FRAME_SHAPE, INPUT_IMAGE, INPUT_SPEED, OUTPUT_ACTION, PREDICTED_SPEED
from sncm.manifest import (
    GRAPH_KEYS,
    PERCEPTION,
    Manifest,
    graph_file,
    load_bundle_manifest,
    read_graph,
)

N_ACTION = 3  # steer, throttle, brake
ORT_TYPES = {"uint8": "tensor(uint8)", "float32": "tensor(float)", "int32": "tensor(int32)"}


BACKENDS = ("auto", "onnxruntime", "openvino")
OPENVINO_PRECISIONS = ("bf16", "f32")
# Largest |difference| from onnxruntime a backend may serve with: steer (what the monitor and the car
# read most finely) and throttle / brake.
STEER_TOLERANCE = 0.005
PEDAL_TOLERANCE = 0.02
PARITY_FRAMES = 16  # deterministic frames of the load-time backend parity check
# What a serving CPU's int8 kernels may add to the quantisation error the bundle records for its check
# frames (``Int8Check``): a kernel that computes the int8 arithmetic exactly differs from it by float
# rounding and at most one quantisation step (measured <= 0.004 of the feature scale).
INT8_STEER_MARGIN = 0.02
INT8_PEDAL_MARGIN = 0.05


class BackendUnavailableError(BundleError):
    """A backend was named that this installation or CPU cannot run."""


def cpu_has_bf16() -> bool:
    """True when the CPU advertises native BF16 arithmetic (AVX-512-BF16 or AMX-BF16) and
    ``SNCM_CPU_FLAGS_CAP`` does not take it away (``sncm.machine``)."""
    from sncm import machine

    return machine.has("bf16")


@functools.cache
def openvino_available() -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(name: str) -> str:
    """``auto`` -> ``openvino`` where it is installed and the CPU has BF16, else ``onnxruntime``;
    a named backend that cannot run here -> ``BackendUnavailableError``."""
    if name not in BACKENDS:
        raise BackendUnavailableError(
            f"unknown backend {name!r}; one of {', '.join(BACKENDS)}", where="backend"
        )
    if name == "auto":
        return "openvino" if openvino_available() and cpu_has_bf16() else "onnxruntime"
    if name == "openvino" and not openvino_available():
        raise BackendUnavailableError(
            "backend 'openvino' asked for but the openvino package is not installed "
            "(pip install 'sncm[openvino]', or use backend onnxruntime)",
            where="backend",
        )
    return name


@dataclass(frozen=True)
class RuntimeOptions:
    """Session knobs: one set of options for every runner."""

    intra_op_threads: int = 1  # 0 = the backend decides
    inter_op_threads: int = 1
    # int8 graphs: False (fp32), True (int8, refused when they fail this CPU's check), "auto" (int8 where
    # the bundle has them and they pass this CPU's check, else fp32, with a note)
    int8: bool | str = False
    backend: str = "onnxruntime"  # auto | onnxruntime | openvino (the reference is onnxruntime)
    openvino_precision: str = "bf16"  # OpenVINO's INFERENCE_PRECISION_HINT: bf16 | f32
    # False: onnxruntime runs each graph node by node as written (no fusion). For int8 QDQ graphs that is
    # the quantisation arithmetic in fp32, the same on every CPU: the reference the int8 check records.
    graph_optimization: bool = True
    # Intermediate tensors of perception.onnx to expose as extra outputs by name (e.g. the first conv
    # layer's activations for sncm-visualize); read with ``BundleRunner.perception_outputs``. Needs the
    # ``onnx`` package (imported here only when asked).
    extra_outputs: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.intra_op_threads < 0 or self.inter_op_threads < 0:
            raise ValueError(
                f"thread counts must be >= 0, got intra={self.intra_op_threads} inter={self.inter_op_threads}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if not (isinstance(self.int8, bool) or self.int8 == "auto"):
            raise ValueError(f"int8 must be False, True or 'auto', got {self.int8!r}")
        if self.openvino_precision not in OPENVINO_PRECISIONS:
            raise ValueError(
                f"openvino_precision must be one of {OPENVINO_PRECISIONS}, got {self.openvino_precision!r}"
            )

    def session_options(self):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = self.intra_op_threads
        so.inter_op_num_threads = self.inter_op_threads
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = (
            ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            if self.graph_optimization
            else ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        )
        so.log_severity_level = 3  # errors only: warnings about unused initialisers are not ours to fix
        return so


class _Node(NamedTuple):
    """A graph tensor as ``_check_session`` reads it (onnxruntime's NodeArg has the same three fields)."""

    name: str
    type: str
    shape: list


_OV_TYPES = {"u8": "tensor(uint8)", "f32": "tensor(float)", "i32": "tensor(int32)"}


@functools.cache
def _ov_core():
    import openvino as ov

    return ov.Core()


class OpenVINOSession:
    """An OpenVINO compiled model behind onnxruntime's ``run`` / ``get_inputs`` / ``get_outputs``.

    One infer request per calling thread (an infer request is not thread-safe; the compiled model
    is), so a runner stays safe to call from several threads like an onnxruntime session.
    """

    def __init__(self, model_bytes: bytes, opts: RuntimeOptions) -> None:
        core = _ov_core()
        model = core.read_model(model_bytes)
        config = {
            "INFERENCE_PRECISION_HINT": opts.openvino_precision,
            "PERFORMANCE_HINT": "LATENCY",
        }
        if opts.intra_op_threads:
            config["INFERENCE_NUM_THREADS"] = opts.intra_op_threads
        self._compiled = core.compile_model(model, "CPU", config)
        self._local = threading.local()

    @staticmethod
    def _node(port) -> _Node:
        shape = [d.get_length() if d.is_static else "batch" for d in port.get_partial_shape()]
        return _Node(port.get_any_name(), _OV_TYPES.get(port.get_element_type().get_type_name(), "?"), shape)

    def get_inputs(self) -> list[_Node]:
        return [self._node(p) for p in self._compiled.inputs]

    def get_outputs(self) -> list[_Node]:
        return [self._node(p) for p in self._compiled.outputs]

    def run(self, output_names: list[str], feed: dict[str, np.ndarray]) -> list[np.ndarray]:
        req = getattr(self._local, "request", None)
        if req is None:
            req = self._local.request = self._compiled.create_infer_request()
        results = req.infer(feed)
        by_name = {port.get_any_name(): value for port, value in results.items()}
        return [np.array(by_name[n], copy=True) for n in output_names]  # the request reuses its buffers


def make_session(source: str | Path | bytes, opts: RuntimeOptions | None = None, where: str | None = None):
    """A session on ``opts.backend`` (``auto`` resolved) from a graph file or its bytes; ``BundleError``
    names a graph the backend cannot load."""
    opts = opts or RuntimeOptions()
    where = where or (str(source) if not isinstance(source, bytes) else "graph")
    backend = resolve_backend(opts.backend)
    try:
        if backend == "openvino":
            data = source if isinstance(source, bytes) else Path(source).read_bytes()
            return OpenVINOSession(data, opts)
        import onnxruntime as ort

        return ort.InferenceSession(
            source if isinstance(source, bytes) else str(source),
            sess_options=opts.session_options(),
            providers=["CPUExecutionProvider"],
        )
    except Exception as exc:  # noqa: BLE001 (both backends raise their own untyped errors for a bad graph)
        raise BundleError(f"{backend} cannot load the graph: {_first_line(exc)}", where=where) from None


def _first_line(exc: BaseException) -> str:
    """An exception's first line, without the backend's stack dumps."""
    text = str(exc).strip().splitlines()
    return text[0][:300] if text else type(exc).__name__


def parity_frames(n: int = PARITY_FRAMES, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic test frames: smooth road-like gradients with noise, speeds 0..12 m/s."""
    rng = np.random.default_rng(seed)
    h, w, _ = FRAME_SHAPE
    rows = np.linspace(0.0, 1.0, h)[None, :, None, None]
    cols = np.linspace(-1.0, 1.0, w)[None, None, :, None]
    base = rng.uniform(40, 200, (n, 1, 1, 3)) + 50 * rows * rng.uniform(-1, 1, (n, 1, 1, 3))
    base = base + 30 * cols * rng.uniform(-1, 1, (n, 1, 1, 1))
    images = np.clip(base + rng.normal(0, 12, (n, h, w, 3)), 0, 255).astype(np.uint8)
    return images, np.linspace(0.0, 12.0, n, dtype=np.float32)


def contract(
    key: str, feature_dim: int | None, speed_output: bool = False
) -> tuple[list[tuple], list[tuple]]:
    """(name, dtype, trailing dims) of a graph's inputs and outputs; ``None`` dims are not checked.
    ``speed_output``: perception also gives ``predicted_speed`` (CIL's speed head), an optional extra."""
    feat = [feature_dim] if feature_dim is not None else None
    if key == PERCEPTION:
        outputs = [(FEATURES, "float32", feat)]
        if speed_output:
            outputs.append((PREDICTED_SPEED, "float32", [1]))
        return [(INPUT_IMAGE, "uint8", list(FRAME_SHAPE)), (INPUT_SPEED, "float32", [1])], outputs
    return [(FEATURES, "float32", feat)], [(OUTPUT_ACTION, "float32", [N_ACTION])]


def _has_speed_output(names) -> bool:
    return PREDICTED_SPEED in list(names)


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
        opts: RuntimeOptions | None = None,
    ) -> None:
        self.bundle_dir = Path(folder)
        self.manifest = manifest
        self.int8 = int8
        self.notes = list(notes or [])
        self.opts = opts or RuntimeOptions()
        self.backend = resolve_backend(self.opts.backend)
        self.backend_parity: dict | None = None  # max |diff| from onnxruntime, for non-reference backends
        self.int8_check: dict | None = None  # what this CPU's int8 kernels gave on the check frames
        self._perception = sessions[PERCEPTION]
        self._branches = [sessions[n] for n in COMMAND_NAMES]  # index = branch index = CIL code - 2
        # perception also predicts the speed (CIL's speed head) in bundles of models trained with one
        self.speed_output = _has_speed_output(o.name for o in self._perception.get_outputs())

    # -- construction ------------------------------------------------------------------------------
    @classmethod
    def load(cls, bundle_dir: str | Path, opts: RuntimeOptions | None = None) -> BundleRunner:
        """A verified bundle; ``BundleError`` names the file and what is wrong with it.

        int8 (``opts.int8`` True or ``"auto"``): the int8 graphs run on this CPU against the fp32
        graphs on onnxruntime over the bundle's check frames, and must stay within the recorded
        quantisation error plus ``INT8_*_MARGIN`` (``int8_check``). ``True`` refuses a bundle that
        fails it; ``"auto"`` then serves fp32. Either way ``notes`` and ``describe()`` say what was
        measured and chosen.
        """
        opts = opts or RuntimeOptions()
        bundle_dir = Path(bundle_dir)
        manifest = load_bundle_manifest(bundle_dir)
        notes: list[str] = []
        fp32 = cls._read_graphs(bundle_dir, manifest, int8=False)
        check = None
        if opts.int8 and manifest.int8 is None:
            notes.append("int8 graphs were asked for but the bundle has none: serving fp32")
        elif opts.int8:
            runner, check = cls._load_int8(bundle_dir, manifest, fp32, opts, notes)
            if runner is not None:
                return runner
        runner = cls._load_fp32(bundle_dir, manifest, fp32, opts, notes)
        runner.int8_check = check
        return runner

    @staticmethod
    def _read_graphs(bundle_dir: Path, manifest: Manifest, int8: bool) -> dict[str, bytes]:
        """The five graphs' bytes (sha256-checked), after the manifest's tensor specs are checked."""
        specs = manifest.int8.graphs if int8 else manifest.graphs
        missing = [k for k in GRAPH_KEYS if k not in specs]
        if missing:
            raise BundleError(f"{'int8 ' if int8 else ''}graphs lack {missing}", where="manifest.json")
        graphs = {}
        speed_output = _has_speed_output(t.name for t in specs[PERCEPTION].outputs)
        for key in GRAPH_KEYS:
            inputs, outputs = contract(key, manifest.feature_dim, speed_output)
            _check_manifest(specs[key].file, "inputs", specs[key].inputs, inputs)
            _check_manifest(specs[key].file, "outputs", specs[key].outputs, outputs)
            graphs[key] = read_graph(bundle_dir, specs[key], where=specs[key].file)  # no host path
        return graphs

    @classmethod
    def _load_fp32(cls, bundle_dir, manifest, graphs, opts: RuntimeOptions, notes) -> BundleRunner:
        """fp32 graphs on the asked backend; a backend other than onnxruntime must agree with it."""
        backend = resolve_backend(opts.backend)
        build = functools.partial(cls._from_bytes, bundle_dir, graphs, manifest, False, notes)
        try:
            runner = build(replace(opts, backend=backend))
        except BundleError as exc:
            if opts.backend != "auto" or backend == "onnxruntime":
                raise
            # auto chose OpenVINO and it cannot compile the graph here (e.g. bf16 under an ISA cap such
            # as ONEDNN_MAX_CPU_ISA=AVX2): serve on the reference backend instead of not at all
            notes.append(f"{exc}: serving on onnxruntime")
            return build(replace(opts, backend="onnxruntime"))
        if backend == "onnxruntime":
            return runner
        steer, pedals = backend_parity(runner, build(replace(opts, backend="onnxruntime")))
        if steer <= STEER_TOLERANCE and pedals <= PEDAL_TOLERANCE:
            runner.backend_parity = {"steer": steer, "throttle_brake": pedals}
            return runner
        why = (
            f"{runner.backend_label} differs from onnxruntime on this bundle by {steer:.4f} in steer "
            f"and {pedals:.4f} in throttle/brake (tolerances {STEER_TOLERANCE:.4f}, {PEDAL_TOLERANCE:.4f})"
        )
        if opts.backend != "auto":
            raise BundleError(f"{why}: not served on it; use backend onnxruntime", where="backend")
        notes.append(f"{why}: serving on onnxruntime")
        return build(replace(opts, backend="onnxruntime"))

    @classmethod
    def _load_int8(
        cls, bundle_dir, manifest, fp32_graphs, opts: RuntimeOptions, notes
    ) -> tuple[BundleRunner | None, dict | None]:
        """The int8 runner when it passes this CPU's check (or cannot be checked and ``int8=True``),
        else ``None`` (``"auto"``) or ``BundleError`` (``True``); with the check's record."""
        graphs = cls._read_graphs(bundle_dir, manifest, int8=True)
        check_spec = manifest.int8.check
        frames = _read_check_frames(bundle_dir, check_spec) if check_spec is not None else None
        backend = resolve_backend(opts.backend)
        runner = cls._from_bytes(bundle_dir, graphs, manifest, True, notes, replace(opts, backend=backend))
        if frames is None:
            why = (
                f"the bundle (manifest format {manifest.format_version}) carries no int8 check frames, "
                "so its int8 graphs cannot be checked on this CPU"
            )
            if opts.int8 == "auto":
                notes.append(f"{why}: serving fp32")
                return None, {"checked": False, "passed": None}
            runner.notes.append(f"{why}: serving int8 unchecked (int8=true)")
            runner.int8_check = {"checked": False, "passed": None}
            return runner, runner.int8_check
        reference = cls._from_bytes(
            bundle_dir, fp32_graphs, manifest, False, [], replace(opts, backend="onnxruntime")
        )
        steer, pedals = max_action_diff(runner, reference, *frames)
        bounds = (
            check_spec.steer_max_abs_diff + INT8_STEER_MARGIN,
            check_spec.action_max_abs_diff + INT8_PEDAL_MARGIN,
        )
        record = {
            "checked": True,
            "passed": steer <= bounds[0] and pedals <= bounds[1],
            "backend": runner.backend_label,
            "frames": check_spec.frames,
            "steer_max_abs_diff": steer,
            "throttle_brake_max_abs_diff": pedals,
            "steer_bound": bounds[0],
            "throttle_brake_bound": bounds[1],
        }
        if record["passed"]:
            runner.int8_check = record
            return runner, record
        why = (
            f"the int8 graphs on {runner.backend_label} differ from fp32 on the bundle's "
            f"{check_spec.frames} check frames by {steer:.4f} in steer and {pedals:.4f} in throttle/brake "
            f"(bounds {bounds[0]:.4f}, {bounds[1]:.4f}: the recorded int8 error plus the margin) on this CPU "
            f"({machine.one_line()})"
        )
        if opts.int8 is True:
            raise BundleError(f"{why}: int8 not served; serve fp32 (int8 false or auto)", where="int8")
        notes.append(f"{why}: serving fp32")
        return None, record

    @classmethod
    def _from_bytes(cls, bundle_dir, graphs, manifest, use_int8, notes, opts) -> BundleRunner:
        speed_output = _has_speed_output(t.name for t in manifest.graphs[PERCEPTION].outputs)
        if opts.extra_outputs:
            graphs = {**graphs, PERCEPTION: expose_outputs(graphs[PERCEPTION], opts.extra_outputs)}
        sessions = {
            key: cls._session(data, key, manifest.feature_dim, opts, graph_file(key, use_int8), speed_output)
            for key, data in graphs.items()
        }
        runner = cls(bundle_dir, sessions, manifest=manifest, int8=use_int8, notes=notes, opts=opts)
        runner.smoke_test()
        return runner

    @classmethod
    def from_graphs(cls, folder: str | Path, opts: RuntimeOptions | None = None) -> BundleRunner:
        """The graphs of a folder without a manifest (an export in progress); ``opts.int8`` picks the twins."""
        opts = opts or RuntimeOptions()
        folder = Path(folder)
        sessions = {}
        for key in GRAPH_KEYS:
            path = folder / graph_file(key, opts.int8)
            sess = make_session(path.read_bytes(), opts, where=str(path))
            speed_output = key == PERCEPTION and _has_speed_output(o.name for o in sess.get_outputs())
            sessions[key] = cls._checked(sess, key, None, str(path), speed_output)
        return cls(folder, sessions, int8=opts.int8, opts=opts)

    @classmethod
    def _session(
        cls,
        data: bytes,
        key: str,
        feature_dim: int | None,
        opts: RuntimeOptions,
        where: str,
        speed_output: bool,
    ):
        extra = opts.extra_outputs if key == PERCEPTION else ()
        return cls._checked(
            make_session(data, opts, where=where), key, feature_dim, where, speed_output, extra
        )

    @staticmethod
    def _checked(sess, key: str, feature_dim: int | None, where: str, speed_output: bool, extra=()):
        inputs, outputs = contract(key, feature_dim, speed_output)
        outputs = outputs + [(name, "float32", None) for name in extra]
        _check_session(where, "inputs", sess.get_inputs(), inputs)
        _check_session(where, "outputs", sess.get_outputs(), outputs)
        return sess

    def smoke_test(self) -> None:
        """One blank frame through perception and every branch: shapes right and values finite."""
        image = np.zeros((N_COMMANDS, *FRAME_SHAPE), dtype=np.uint8)
        try:
            out = self.act(image, np.zeros(N_COMMANDS, np.float32), np.arange(N_COMMANDS))
        except Exception as exc:  # noqa: BLE001 (a graph that loads but cannot run is a bad bundle, not a bug here)
            raise BundleError(
                f"the graphs fail on a blank frame: {_first_line(exc)}", where="graphs"
            ) from None
        if out.shape != (N_COMMANDS, N_ACTION) or not np.isfinite(out).all():
            raise BundleError(f"blank-frame actions are {out.shape} with non-finite values", where="graphs")

    # -- running -----------------------------------------------------------------------------------
    @staticmethod
    def _feed(images: np.ndarray, speeds: np.ndarray) -> dict[str, np.ndarray]:
        return {
            INPUT_IMAGE: np.ascontiguousarray(images, np.uint8),
            INPUT_SPEED: np.asarray(speeds, np.float32).reshape(-1, 1),
        }

    def features(self, images: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Perception: (B, 88, 200, 3) uint8 and (B,) or (B, 1) m/s -> (B, F) float32."""
        return self._perception.run([FEATURES], self._feed(images, speeds))[0]

    def features_and_speed(
        self, images: np.ndarray, speeds: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Perception with its predicted speed: (B, F) and (B,) m/s, or ``None`` without a speed head."""
        if not self.speed_output:
            return self.features(images, speeds), None
        feats, predicted = self._perception.run([FEATURES, PREDICTED_SPEED], self._feed(images, speeds))
        return feats, predicted.reshape(-1)

    def perception_outputs(self, images: np.ndarray, speeds: np.ndarray, names) -> list[np.ndarray]:
        """Perception's outputs by name: ``features``, ``predicted_speed`` or any tensor named in
        ``RuntimeOptions.extra_outputs``."""
        return self._perception.run(list(names), self._feed(images, speeds))

    def branch(self, index: int, features: np.ndarray) -> np.ndarray:
        """Branch ``index`` (CIL code - 2): (B, F) -> (B, 3) [steer, throttle, brake]."""
        return self._branches[index].run(
            [OUTPUT_ACTION], {FEATURES: np.ascontiguousarray(features, np.float32)}
        )[0]

    def act(self, images: np.ndarray, speeds: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """(B, 88, 200, 3) uint8, (B,) m/s, (B,) branch indices -> (B, 3); perception once per batch."""
        return self._route(self.features(images, speeds), commands)

    def act_full(
        self, images: np.ndarray, speeds: np.ndarray, commands: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``act`` plus the predicted speed [m/s] (B,), or ``None`` when the bundle has no speed head."""
        feats, predicted = self.features_and_speed(images, speeds)
        return self._route(feats, commands), predicted

    def _route(self, feats: np.ndarray, commands: np.ndarray) -> np.ndarray:
        commands = np.asarray(commands)
        present = set(commands.tolist())  # a set, not np.unique: cheaper on the few frames of a request
        if len(present) == 1:  # one command (every lone frame): its branch takes the whole batch
            return np.asarray(self.branch(int(commands[0]), feats), np.float32)
        out = np.empty((len(commands), N_ACTION), dtype=np.float32)
        for c in sorted(present):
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
    def backend_label(self) -> str:
        """``onnxruntime`` or ``openvino bf16`` (the backend and, for OpenVINO, its inference precision)."""
        return f"openvino {self.opts.openvino_precision}" if self.backend == "openvino" else self.backend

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
            "bundle": self.bundle_dir.name,
            "int8": self.int8,
            "int8_asked": self.opts.int8,
            "int8_check": self.int8_check,
            "speed_output": self.speed_output,
            "backend": self.backend_label,
            "backend_parity_max_abs_diff": self.backend_parity,
            "created_at": m.created_at if m else None,
            "memory_capacity": m.memory_capacity if m else None,
            "notes": list(self.notes),
        }


def expose_outputs(model_bytes: bytes, names) -> bytes:
    """The graph with the named intermediate tensors added to its outputs (``onnx``, imported here);
    ``BundleError`` names a tensor the graph does not have."""
    import onnx

    model = onnx.load_from_string(model_bytes)
    produced = {out for node in model.graph.node for out in node.output}
    present = {o.name for o in model.graph.output}
    for name in names:
        if name not in produced:
            raise BundleError(f"no tensor named {name!r} in the graph", where=graph_file(PERCEPTION))
        if name not in present:
            model.graph.output.append(onnx.helper.make_empty_tensor_value_info(name))
    return model.SerializeToString()


def _read_check_frames(bundle_dir: Path, spec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The int8 check frames (images uint8, speeds m/s, branch indices) from their sha256-checked bytes."""
    data = read_graph(bundle_dir, spec, where=spec.file)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            images, speeds, commands = z["images"], z["speeds"], z["commands"]
    except Exception as exc:  # noqa: BLE001 (numpy raises several types for a bad archive)
        raise BundleError(f"cannot read the int8 check frames: {_first_line(exc)}", where=spec.file) from None
    n = spec.frames
    if (
        images.shape != (n, *FRAME_SHAPE)
        or images.dtype != np.uint8
        or speeds.shape != (n,)
        or commands.shape != (n,)
        or not np.isin(commands, np.arange(N_COMMANDS)).all()
    ):
        raise BundleError(
            f"int8 check frames are {images.shape} {images.dtype}, speeds {speeds.shape}, commands "
            f"{commands.shape}; the manifest says {n} frames of {FRAME_SHAPE} uint8",
            where=spec.file,
        )
    return images, speeds.astype(np.float32), commands.astype(np.int64)


def write_check_frames(path: Path, images: np.ndarray, speeds: np.ndarray, commands: np.ndarray) -> None:
    """The int8 check frames as the runner reads them (``np.savez_compressed``, no pickles)."""
    np.savez_compressed(
        path,
        images=np.ascontiguousarray(images, np.uint8),
        speeds=np.asarray(speeds, np.float32).reshape(-1),
        commands=np.asarray(commands, np.int64).reshape(-1),
    )


def max_action_diff(
    runner: BundleRunner, reference: BundleRunner, images, speeds, commands, batch: int = 32
) -> tuple[float, float]:
    """Largest |difference| (steer, throttle/brake) between two runners on the same frames."""
    a = runner.act_batched(images, speeds, commands, batch)
    b = reference.act_batched(images, speeds, commands, batch)
    diff = np.abs(a - b)
    if not len(diff):
        return 0.0, 0.0
    return float(diff[:, 0].max()), float(diff[:, 1:].max())


def backend_parity(
    runner: BundleRunner, reference: BundleRunner, n: int = PARITY_FRAMES
) -> tuple[float, float]:
    """Largest |difference| (steer, throttle/brake) between two runners of one bundle over every
    branch on ``parity_frames``."""
    images, speeds = parity_frames(n)
    steer = pedals = 0.0
    for c in range(N_COMMANDS):
        commands = np.full(n, c)
        diff = np.abs(runner.act(images, speeds, commands) - reference.act(images, speeds, commands))
        steer, pedals = max(steer, float(diff[:, 0].max())), max(pedals, float(diff[:, 1:].max()))
    return steer, pedals
