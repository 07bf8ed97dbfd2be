"""``sncm-export``: checkpoint -> bundle, and ``sncm-export inspect BUNDLE_DIR``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sncm.cli import ArgumentParser
from sncm.errors import SNCMError


def _export_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="sncm-export",
        description="Export an sncm checkpoint to a bundle of per-branch ONNX graphs with a manifest, "
        "parity check and drift calibration. `sncm-export inspect BUNDLE_DIR` prints a bundle's manifest.",
    )
    p.add_argument("checkpoint", type=Path, help="checkpoint file (.pt) written by sncm-train")
    p.add_argument("--out", type=Path, required=True, help="bundle directory to create")
    p.add_argument(
        "--val",
        type=Path,
        default=None,
        help="CIL folder of validation frames (parity on real "
        "frames, drift calibration on the model's own outputs, int8 calibration)",
    )
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="CIL folder of expert demonstrations the monitor's passage reference is built from "
        "(default: --val; the training data holds more passages per command)",
    )
    p.add_argument(
        "--command-blind",
        action="store_true",
        help="give every branch the follow_lane branch's weights: a policy that ignores its command "
        "(the monitor evaluation's negative control)",
    )
    p.add_argument("--opset", type=int, default=None, help="ONNX opset (default 18)")
    p.add_argument("--name", default="sncm", help="model name in the manifest")
    p.add_argument(
        "--version", default=None, help="model version in the manifest (default step-<checkpoint step>)"
    )
    p.add_argument(
        "--int8",
        choices=("true", "false"),
        nargs="?",
        const="true",
        default="false",
        help="also write int8 graphs (static quantization; needs --val); a bare --int8 means true",
    )
    p.add_argument("--force", action="store_true", help="replace an existing bundle at --out")
    p.add_argument("--tolerance", type=float, default=1e-4, help="largest allowed |ONNX - PyTorch|")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads for parity and calibration")
    return p


def _export(argv: list[str]) -> int:
    from sncm.export.bundle import ExportConfig, export_bundle
    from sncm.export.graphs import DEFAULT_OPSET

    args = _export_parser().parse_args(argv)
    cfg = ExportConfig(
        val_dir=args.val,
        opset=args.opset or DEFAULT_OPSET,
        name=args.name,
        version=args.version or "",
        int8=args.int8 == "true",
        force=args.force,
        tolerance=args.tolerance,
        threads=args.threads,
        progress=True,
        reference_dir=args.reference,
        command_blind=args.command_blind,
    )
    out = export_bundle(args.checkpoint, args.out, cfg)
    print(f"wrote {out}")
    from sncm.export.inspect import describe

    print(describe(out))
    return 0


def _inspect(argv: list[str]) -> int:
    from sncm.export.inspect import describe

    p = ArgumentParser(
        prog="sncm-export inspect", description="Print a bundle's manifest and verify every graph's sha256."
    )
    p.add_argument("bundle", type=Path, help="bundle directory")
    args = p.parse_args(argv)
    print(describe(args.bundle))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 export or bundle error, 2 usage error)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "inspect":
            return _inspect(argv[1:])
        return _export(argv)
    except SNCMError as exc:
        print(f"sncm-export: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
