"""``sncm study pack SRC DEST``: the records of a study's finished jobs, ready to commit.

A study's run folders hold what a job needs to run (recordings, checkpoints, bundles, TensorBoard
events: gigabytes) beside what its figures come from (per-episode and per-probe rows, training and
validation curves, settings, machine, commit: a few megabytes). ``pack`` copies the second kind of
every finished job (``runs/*/done.json``, ``curve_runs/*/done.json``) into DEST with the same layout,
so ``sncm study report DEST --no-figures`` rebuilds the report's tables from DEST alone:

- JSON Lines records are written gzip-compressed (``.jsonl.gz``, no timestamp in the header, so an
  unchanged job packs to the same bytes and commits nothing new);
- folders of data and models are left out: recordings (``data/``, ``val/``), ``checkpoints/``,
  ``tb/``, every bundle (a folder with a ``manifest.json``), ``.h5`` / ``.pt`` / ``.onnx`` files,
  the servers' logs; a symlinked run (an adopted recipe run) is packed as its target's records;
- absolute paths under the checkout become relative to it (``runs/...``); a text that still names a
  path of the machine (``/tmp/...``, a home folder) is refused, naming the file.

``study.json`` and ``protocol.json`` are copied too, and refused if DEST already holds other ones.
Jobs not finished are not packed (listed in the output); a job packed earlier is packed again.

``--bundles``: each finished end-point job's served bundle (``bundle/`` or ``recipe/bundle/``, ~14 MB)
goes with its records, as ``DEST/runs/<job>/bundle/``, so the report's Fig. 6 strips (which re-drive
probes) can be drawn from DEST even after the machine that trained the job is gone. A bundle packed
earlier is kept when a job is packed again, with or without ``--bundles``.
"""

from __future__ import annotations

import gzip
import json
import shutil
import subprocess
import sys
from pathlib import Path

from sncm.cli import ArgumentParser
from sncm.provenance import MACHINE_PATH
from sncm.workflows.study import DONE_FILE, SETTINGS_FILE
from sncm.workflows.study_report import bundle_of

SKIP_DIRS = {"data", "val", "checkpoints", "tb", "__pycache__"}
SKIP_SUFFIXES = {".h5", ".pt", ".onnx", ".npz", ".npy", ".tmp", ".lock"}
SKIP_NAMES = {"serve.log", "export.log", "server.log"}
TEXT_SUFFIXES = {".json", ".jsonl", ".csv", ".md", ".txt", ".log", ".yaml"}
MAX_PNG_BYTES = 1_500_000
PROTOCOL_FILE = "protocol.json"


class PackError(ValueError):
    pass


def checkout_root(path: Path) -> Path:
    """The git checkout ``path`` lies in (absolute paths under it are written relative to it), else
    the folder above the study's ``runs/`` (or above the study folder)."""
    try:
        out = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "--show-toplevel"],
            capture_output=True,
            text=True,
            check=True,
        )
        return Path(out.stdout.strip()).resolve()
    except (OSError, subprocess.CalledProcessError):
        here = path.resolve()
        return here.parent.parent if here.parent.name == "runs" else here.parent


def _relative_text(text: str, roots: list[Path], where: Path) -> str:
    for root in roots:
        text = text.replace(f"{root}/", "").replace(str(root), ".")
    left = sorted({m.group(0) for m in MACHINE_PATH.finditer(text)})
    if left:
        raise PackError(f"{where}: names a path of this machine outside the checkout ({', '.join(left[:3])})")
    return text


def _wanted(path: Path) -> bool:
    if path.suffix in SKIP_SUFFIXES or path.name in SKIP_NAMES:
        return False
    if path.suffix == ".png" and path.stat().st_size > MAX_PNG_BYTES:
        return False
    return path.suffix in TEXT_SUFFIXES or path.suffix in {".png", ".gz"}


def _walk(folder: Path):
    """Files under ``folder`` (following a symlinked run), leaving out bundles and data folders."""
    for child in sorted(folder.iterdir()):
        if child.is_dir():
            if child.name in SKIP_DIRS or (child / "manifest.json").exists():
                continue
            yield from _walk(child)
        elif child.is_file():
            yield child


def _write_gz(dest: Path, text: str) -> None:
    """gzip without a timestamp or name in its header: the same text packs to the same bytes."""
    with open(dest, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as gz:
        gz.write(text.encode())


def pack_file(src: Path, dest: Path, roots: list[Path]) -> Path:
    """One file into ``dest`` (a ``.jsonl`` one as ``.jsonl.gz``), its paths made relative."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    if src.suffix in TEXT_SUFFIXES:
        text = _relative_text(src.read_text(errors="replace"), roots, src)
        if src.suffix == ".jsonl":
            dest = dest.with_name(dest.name + ".gz")
            _write_gz(dest, text)
        else:
            dest.write_text(text)
    elif src.name.endswith(".jsonl.gz"):
        _write_gz(dest, _relative_text(gzip.decompress(src.read_bytes()).decode(), roots, src))
    else:
        shutil.copyfile(src, dest)
    return dest


def pack_bundle(bundle: Path, dest: Path, roots: list[Path]) -> int:
    """A served bundle's files into ``dest`` (its manifest's paths made relative); returns the count."""
    if dest.exists():
        shutil.rmtree(dest)
    n = 0
    for f in sorted(bundle.iterdir()):
        if f.is_file():
            dest.mkdir(parents=True, exist_ok=True)
            if f.suffix in TEXT_SUFFIXES:
                (dest / f.name).write_text(_relative_text(f.read_text(errors="replace"), roots, f))
            else:
                shutil.copyfile(f, dest / f.name)
            n += 1
    return n


def pack(src: Path, dest: Path, bundles: bool = False) -> dict:
    """Pack every finished job of study folder ``src`` into ``dest``; returns what was packed and left.
    ``bundles``: end-point jobs' served bundles too (``runs/<job>/bundle/``)."""
    src, dest = Path(src), Path(dest)
    if not (src / SETTINGS_FILE).exists():
        raise PackError(f"{src}: not a study folder (no {SETTINGS_FILE})")
    roots = [checkout_root(src)]
    dest.mkdir(parents=True, exist_ok=True)
    for name in (SETTINGS_FILE, PROTOCOL_FILE):
        if not (src / name).exists():
            continue
        here = json.loads(_relative_text((src / name).read_text(), roots, src / name))
        there = dest / name
        if there.exists() and json.loads(there.read_text()) != here:
            raise PackError(f"{there} holds another study's settings: pack into another folder")
        if not there.exists():
            pack_file(src / name, there, roots)
    packed, unfinished, files = [], [], 0
    for group in ("runs", "curve_runs"):
        for job in sorted(p for p in (src / group).glob("*") if p.is_dir()):
            if not (job / DONE_FILE).exists():
                unfinished.append(f"{group}/{job.name}")
                continue
            target = dest / group / job.name
            kept = None
            if (target / "bundle" / "manifest.json").exists() and target.resolve() != job.resolve():
                kept = dest / f".{job.name}.bundle"  # a bundle packed earlier outlives the repack
                shutil.rmtree(kept, ignore_errors=True)
                (target / "bundle").rename(kept)
            if target.exists():
                shutil.rmtree(target)  # packed again whole: nothing stale from an earlier pack
            for f in _walk(job):
                rel = f.relative_to(job)
                if _wanted(f):
                    pack_file(f, target / rel, roots)
                    files += 1
            served = bundle_of(job) if bundles and group == "runs" else None
            if served is not None:
                files += pack_bundle(served, target / "bundle", roots)
                if kept is not None:
                    shutil.rmtree(kept)
            elif kept is not None:
                target.mkdir(parents=True, exist_ok=True)
                kept.rename(target / "bundle")
            packed.append(f"{group}/{job.name}")
    return {"packed": packed, "unfinished": unfinished, "files": files}


def main(argv: list[str]) -> int:
    p = ArgumentParser(
        prog="sncm study pack",
        description="Copy the records of a study's finished jobs (no data or checkpoints; bundles with --bundles) into a "
        "folder to commit; `sncm study report DEST --no-figures` rebuilds the tables from it.",
    )
    p.add_argument("src", type=Path, help="the study folder the jobs run in")
    p.add_argument("dest", type=Path, help="where the records go (e.g. benchmarks/results/study_converged)")
    p.add_argument(
        "--bundles",
        action="store_true",
        help="the end-point jobs' served bundles too (~14 MB each), for the report's re-driven Fig. 6 strips",
    )
    a = p.parse_args(argv)
    try:
        got = pack(a.src, a.dest, bundles=a.bundles)
    except (PackError, OSError) as exc:
        print(f"sncm study pack: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"packed {len(got['packed'])} finished jobs ({got['files']} files) into {a.dest}: {', '.join(got['packed'])}"
    )
    if got["unfinished"]:
        print(f"not finished, not packed: {', '.join(got['unfinished'])}")
    return 0
