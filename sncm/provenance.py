"""Where a result came from: the code, the command, the packages, the inputs and the machine.

Every results JSON (``sncm-bench``, the junction test, the monitor's evaluation, ``sncm study``)
and every training run folder carries ``describe()``'s block:

- ``commit`` and ``dirty``: the git commit of the checkout this package runs from and whether its
  tracked files differ from it (``None`` when it is not a git checkout, e.g. an installed wheel);
- ``command``: the command line, its program reduced to its name and every path in it made
  relative to the run folder (``base``), so no machine's folder names end up in a committed file;
- ``packages``: the versions that change numbers (torch, onnxruntime, openvino, numpy, sncm);
- ``inputs``: per named input (bundle, checkpoint) its relative path and sha256 (a bundle folder's
  digest covers every file's name and bytes, in name order);
- ``machine``: ``sncm.machine.describe()`` (CPU model, class, flags); ``wall_s`` when given.

Evaluations take the block as they start (a commit made while a run goes on does not claim it)
and add the wall time at the end.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

from sncm import machine

PACKAGES = ("torch", "onnxruntime", "openvino", "numpy", "sncm")
# a path into a home, temp or mount folder (not a URL, not a relative path that merely contains one):
# what a committed record must not name (tests/test_results_files.py, ``sncm study pack``)
MACHINE_PATH = re.compile(
    r"(?<![\w.:/~-])/(?:root|home|tmp|mnt|media|work|Users|var/folders|private/var)/[^\s\"'`),;\]]+"
)
SOURCE_ROOT = Path(__file__).resolve().parent.parent  # the checkout (sncm/ is one of its folders)


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(SOURCE_ROOT), *args], capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


FROZEN_COMMIT_FILE = "COMMIT"  # beside the package in a frozen install: the commit it was installed from
# an experiment's Ray job sets this to the commit its wheel was built from ("<sha>" or "<sha>+dirty"):
# the wheel Ray unpacks has neither git nor a COMMIT file
WHEEL_COMMIT_ENV = "SNCM_WHEEL_COMMIT"


def source_commit() -> tuple[str | None, bool | None]:
    """(commit, dirty) of the code that runs: a frozen install (a ``pip install
    --target DIR`` of a clean checkout) names its commit in ``DIR/COMMIT`` (dirty False), read first
    because DIR may lie inside some other git checkout; else the git checkout the package runs from;
    else the commit an experiment's Ray job names for its wheel (``SNCM_WHEEL_COMMIT``); else (None, None)."""
    frozen = SOURCE_ROOT / FROZEN_COMMIT_FILE
    try:
        named = frozen.read_text().split()[0] if frozen.is_file() else ""
    except (OSError, IndexError):
        named = ""
    if named:
        return named, False
    commit = _git("rev-parse", "HEAD")
    if not commit:
        wheel = os.environ.get(WHEEL_COMMIT_ENV, "")
        if wheel and wheel != "unknown":  # a Ray stage of an experiment, running the run's wheel
            return wheel.removesuffix("+dirty"), wheel.endswith("+dirty")
        return None, None
    status = _git("status", "--porcelain", "--untracked-files=no")
    return commit, (bool(status) if status is not None else None)


@functools.cache
def packages() -> dict[str, str | None]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sha256_tree(folder: str | Path) -> str:
    """One digest over every file of ``folder`` (relative name and bytes, in name order)."""
    folder = Path(folder)
    h = hashlib.sha256()
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        h.update(p.relative_to(folder).as_posix().encode() + b"\0")
        h.update(sha256_file(p).encode())
    return h.hexdigest()


def sha256_of(path: str | Path) -> str | None:
    p = Path(path)
    if p.is_dir():
        return sha256_tree(p)
    if p.is_file():
        return sha256_file(p)
    return None


def relative(path: str | Path, base: str | Path | None) -> str:
    """``path`` relative to ``base`` (or to the working directory), POSIX form."""
    start = Path(base).resolve() if base is not None else Path.cwd()
    return Path(os.path.relpath(Path(path).resolve(), start)).as_posix()


def local_path(path: str | Path | None, base: str | Path | None) -> str | None:
    """A path reported by another process (a server's bundle) for a results file: relative to
    ``base`` when it exists here, else only its last part (never a machine's absolute path)."""
    if not path:
        return None
    p = Path(path)
    return relative(p, base) if p.exists() else p.name


def _looks_like_path(token: str) -> bool:
    return os.path.isabs(token) or (os.sep in token and os.path.exists(token))


def clean_command(argv: list[str], base: str | Path | None = None) -> list[str]:
    """``argv`` with the program as its name and each path relative to ``base``; ``--opt=PATH`` too."""
    if not argv:
        return []
    out = [Path(argv[0]).name]
    for token in argv[1:]:
        key, eq, value = token.partition("=")
        if eq and key.startswith("--") and _looks_like_path(value):
            out.append(f"{key}={relative(value, base)}")
        elif _looks_like_path(token):
            out.append(relative(token, base))
        else:
            out.append(token)
    return out


def describe(
    *,
    base: str | Path | None = None,
    command: list[str] | None = None,
    inputs: dict[str, str | Path | None] | None = None,
    wall_s: float | None = None,
) -> dict:
    """The provenance block (module docstring). ``base``: the folder the result is written to."""
    commit, dirty = source_commit()
    doc = {
        "commit": commit,
        "dirty": dirty,
        "command": clean_command(list(sys.argv if command is None else command), base),
        "packages": packages(),
        "inputs": {
            name: {"path": relative(p, base), "sha256": sha256_of(p)}
            for name, p in (inputs or {}).items()
            if p is not None
        },
        "machine": machine.describe(),
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if wall_s is not None:
        doc["wall_s"] = round(float(wall_s), 2)
    return doc


__all__ = [
    "describe",
    "clean_command",
    "local_path",
    "packages",
    "relative",
    "sha256_file",
    "sha256_of",
    "sha256_tree",
    "source_commit",
]
