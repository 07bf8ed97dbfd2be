"""``sncm results``: the files that left the tree, and how to bring them back.

The repository keeps records (per-episode and per-probe rows, reports, PNGs), the traffic the current
claims rebuild from, and one released bundle (``RELEASED``). Other models and superseded traffic logs
are listed in ``benchmarks/results/MANIFEST.json`` (path, sha256, size, the commit that last held the
file, what it is) and fetched on demand:

    sncm results check                          # which listed files are here, and intact
    sncm results fetch [--store DIR|URL] [--only PREFIX]

``--store`` is a folder laid out like the repository, or an fsspec URL (``s3://bucket/sncm``, with
fsspec and its filesystem installed); without one, each file comes out of git history at its recorded
commit (a clone with history). Every fetched file is checked against its sha256 before it is written.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

from sncm.cli import ArgumentParser

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = Path("benchmarks/results/MANIFEST.json")
RELEASED = "benchmarks/results/nocrash/policy_v3/bundle"  # the one bundle kept in the tree


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def entries(root: Path = ROOT) -> list[dict]:
    return json.loads((root / MANIFEST).read_text())["files"]


def state(entry: dict, root: Path = ROOT) -> str:
    """Whether the listed file is here: present (its bytes match), absent, or changed."""
    path = root / entry["path"]
    if not path.exists():
        return "absent"
    return "present" if sha256(path.read_bytes()) == entry["sha256"] else "changed"


def _from_store(store: str, rel: str) -> bytes:
    if "://" in store:
        import fsspec  # optional: only a URL store needs it

        with fsspec.open(f"{store.rstrip('/')}/{rel}", "rb") as f:
            return f.read()
    return (Path(store) / rel).read_bytes()


def _from_git(root: Path, commit: str, rel: str) -> bytes:
    run = subprocess.run(["git", "show", f"{commit}:{rel}"], cwd=root, capture_output=True, timeout=120)
    if run.returncode != 0:
        raise FileNotFoundError(f"{rel} at {commit}: {run.stderr.decode(errors='replace').strip()[:200]}")
    return run.stdout


def fetch(store: str | None = None, only: str = "", root: Path = ROOT, dest: Path | None = None) -> list[str]:
    """Every file of ``root``'s manifest under ``only`` that is absent or changed in ``dest`` (default
    ``root``), from ``store`` or ``root``'s git history; returns the paths written. ``ValueError`` when
    what came does not match its sha256."""
    into = dest or root
    written = []
    for e in entries(root):
        if not e["path"].startswith(only) or state(e, into) == "present":
            continue
        data = _from_store(store, e["path"]) if store else _from_git(root, e["commit"], e["path"])
        if sha256(data) != e["sha256"]:
            raise ValueError(
                f"{e['path']}: the store's bytes are not the listed ones (sha256 {sha256(data)[:12]})"
            )
        dest = into / e["path"]
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".part")
        tmp.write_bytes(data)
        shutil.move(tmp, dest)
        written.append(e["path"])
    return written


def main(argv: list[str]) -> int:
    p = ArgumentParser(
        prog="sncm results",
        description="The results' files that left the tree (benchmarks/results/MANIFEST.json).",
    )
    sub = p.add_subparsers(dest="action", required=True)
    sub.add_parser("check", help="which listed files are here, and whether their bytes match")
    f = sub.add_parser("fetch", help="bring the absent or changed ones back, checked against their sha256")
    f.add_argument(
        "--store",
        default=None,
        help="a folder or fsspec URL laid out like the repository (default: git history)",
    )
    f.add_argument("--only", default="", help="only paths starting with this")
    args = p.parse_args(argv)
    if args.action == "check":
        for e in entries():
            print(f"{state(e):8} {e['size']:>10}  {e['path']}")
        return 0
    try:
        done = fetch(args.store, args.only)
    except (OSError, ValueError) as exc:
        print(f"sncm results: error: {exc}", file=sys.stderr)
        return 2
    print(f"fetched {len(done)} file(s)" + "".join(f"\n  {d}" for d in done))
    return 0
