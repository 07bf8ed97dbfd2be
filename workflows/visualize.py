"""``sncm-visualize``: first-conv-layer activation heatmaps over the frame (the seed's Fig. 7).

    sncm-visualize --bundle runs/demo/bundle --frames data/val/data_00003.h5 --out heat.png
    sncm-visualize --checkpoint RUN/checkpoints/best.pt --frames frames.npy --out heat.png --count 6
    sncm-visualize --bundle A/bundle --bundle B/bundle --frames f.h5 --out cmp.png     # one row per model

The heatmap of a frame is the mean over channels of the first conv block's activations (after its
ReLU; with a bundle, the first Relu of ``perception.onnx``, where BatchNorm is folded into the
conv), normalised per frame to [0, 1] and drawn over the frame. Frames: a CIL ``.h5`` file (evenly
spaced frames, or ``--indices``), a ``.npy`` array (N, 88, 200, 3) uint8, or PNG files.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from sncm.cli import ArgumentParser, RawHelpFormatter
from sncm.errors import SNCMError
from sncm.frame import FRAME_HEIGHT, FRAME_WIDTH


def load_frames(path: Path, count: int = 4, indices: list[int] | None = None) -> np.ndarray:
    """(N, 88, 200, 3) uint8 from a CIL file, a .npy array or a PNG file."""
    path = Path(path)
    if path.suffix in (".h5", ".hdf5"):
        import h5py

        from sncm import cil

        with h5py.File(path, "r") as f:
            rgb = f[cil.RGB_KEY]
            idx = indices if indices is not None else np.linspace(0, len(rgb) - 1, count).astype(int).tolist()
            frames = np.stack([rgb[i] for i in idx])
    elif path.suffix == ".npy":
        frames = np.load(path)
        if indices is not None:
            frames = frames[indices]
    else:
        from PIL import Image

        frames = np.asarray(Image.open(path).convert("RGB"))[None]
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[1:] != (FRAME_HEIGHT, FRAME_WIDTH, 3):
        raise ValueError(
            f"{path}: expected frames of shape (N, {FRAME_HEIGHT}, {FRAME_WIDTH}, 3), got {frames.shape}"
        )
    return frames.astype(np.uint8)


def bundle_activations(bundle: Path, frames: np.ndarray) -> np.ndarray:
    """(N, C, h, w) output of the first Relu of the bundle's perception graph, run by the bundle runner
    (the verified bundle, onnxruntime, the Relu's output exposed by name)."""
    import onnx

    from sncm.manifest import PERCEPTION, graph_file
    from sncm.runtime import BundleRunner, RuntimeOptions

    graph = onnx.load(str(Path(bundle) / graph_file(PERCEPTION)), load_external_data=False)
    relu = next((n for n in graph.graph.node if n.op_type == "Relu"), None)
    if relu is None:
        raise ValueError(f"{bundle}: the perception graph has no Relu node to read activations from")
    runner = BundleRunner.load(bundle, RuntimeOptions(extra_outputs=(relu.output[0],)))
    speed = np.zeros(len(frames), np.float32)
    return runner.perception_outputs(frames, speed, [relu.output[0]])[0]


def checkpoint_activations(checkpoint: Path, frames: np.ndarray) -> np.ndarray:
    """(N, C, h, w) after the first conv block's ReLU of a checkpoint's model (torch, eval mode)."""
    import torch

    from sncm.training.checkpoint import load_checkpoint, model_from_checkpoint

    model = model_from_checkpoint(load_checkpoint(checkpoint))
    block = model.perception.backbone[0]
    relu = next(m for m in block if isinstance(m, torch.nn.ReLU))
    got = {}
    handle = relu.register_forward_hook(lambda _m, _i, out: got.setdefault("a", out.detach().clone()))
    with torch.no_grad():
        model.perception(torch.from_numpy(frames), torch.zeros(len(frames), 1))
    handle.remove()
    return got["a"].numpy()


def heatmaps(acts: np.ndarray) -> np.ndarray:
    """(N, C, h, w) -> (N, 88, 200) in [0, 1]: channel mean, nearest-neighbour upsampled, per frame."""
    m = np.abs(acts).mean(axis=1)
    lo = m.min(axis=(1, 2), keepdims=True)
    hi = m.max(axis=(1, 2), keepdims=True)
    m = (m - lo) / np.maximum(hi - lo, 1e-9)
    rows = (np.arange(FRAME_HEIGHT) * m.shape[1] // FRAME_HEIGHT).clip(0, m.shape[1] - 1)
    cols = (np.arange(FRAME_WIDTH) * m.shape[2] // FRAME_WIDTH).clip(0, m.shape[2] - 1)
    return m[:, rows][:, :, cols]


def activations(source: Path, frames: np.ndarray) -> np.ndarray:
    source = Path(source)
    if source.is_dir():
        return bundle_activations(source, frames)
    return checkpoint_activations(source, frames)


def plot_grid(
    frames: np.ndarray, maps: dict[str, np.ndarray], path: Path, titles: list[str] | None = None
) -> Path:
    """Row 0: the frames; then one row of heatmaps over the frames per model (``maps``: label -> (N, 88, 200))."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, rows = len(frames), 1 + len(maps)
    fig, axes = plt.subplots(rows, n, figsize=(2.6 * n, 1.35 * rows + 0.4), squeeze=False)
    for j in range(n):
        axes[0, j].imshow(frames[j])
        if titles:
            axes[0, j].set_title(titles[j], fontsize=8)
        for i, (label, m) in enumerate(maps.items(), start=1):
            axes[i, j].imshow(frames[j])
            axes[i, j].imshow(m[j], cmap="jet", alpha=0.55, vmin=0, vmax=1)
            if j == 0:
                axes[i, j].set_ylabel(label, fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].set_ylabel("frame", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def main(argv: list[str] | None = None) -> int:
    p = ArgumentParser(prog="sncm-visualize", description=__doc__, formatter_class=RawHelpFormatter)
    p.add_argument(
        "--bundle", type=Path, action="append", default=[], help="bundle folder (repeat for more rows)"
    )
    p.add_argument(
        "--checkpoint", type=Path, action="append", default=[], help="checkpoint .pt (repeat for more rows)"
    )
    p.add_argument("--frames", type=Path, required=True, help="CIL .h5 file, .npy (N, 88, 200, 3) or a PNG")
    p.add_argument(
        "--indices", default=None, help="comma list of frame indices (default: --count evenly spaced)"
    )
    p.add_argument("--count", type=int, default=4, help="frames to show")
    p.add_argument(
        "--label", action="append", default=[], help="row label per model, in order (default: the path)"
    )
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = p.parse_args(argv)
    sources = [*args.bundle, *args.checkpoint]
    if not sources:
        print("sncm-visualize: error: give --bundle or --checkpoint (at least one)", file=sys.stderr)
        return 2
    try:
        idx = [int(i) for i in args.indices.split(",")] if args.indices else None
        frames = load_frames(args.frames, args.count, idx)
        labels = args.label + [str(s) for s in sources[len(args.label) :]]
        maps = {label: heatmaps(activations(s, frames)) for label, s in zip(labels, sources, strict=False)}
        plot_grid(frames, maps, args.out)
    except (ValueError, OSError, KeyError, IndexError, SNCMError) as exc:
        print(f"sncm-visualize: error: {exc}", file=sys.stderr)
        return 2
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
