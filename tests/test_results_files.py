"""Committed results and docs: no absolute path of the machine that wrote them, and every row of
README.md's "Measured here" table links a file that exists."""

from __future__ import annotations

import gzip
import re
import subprocess
from pathlib import Path

import pytest

from sncm.provenance import MACHINE_PATH

ROOT = Path(__file__).resolve().parent.parent
# Pre-registered before the records issue and kept byte for byte (issue 24): its paths stay.
PATH_EXCEPTIONS = {"benchmarks/results/study/study.json"}
TEXT_SUFFIXES = (".md", ".txt", ".json", ".jsonl", ".csv", ".gz", ".yaml", ".yml")


def _tracked() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the committed files cannot be listed")
    return out.stdout.split()


def _text(path: Path) -> str:
    if path.suffix == ".gz":
        return gzip.open(path, "rt").read()
    return path.read_text(errors="replace")


def machine_paths(text: str, checkout: str) -> list[str]:
    found = [m.group(0) for m in MACHINE_PATH.finditer(text)]
    if checkout in text:
        found.append(checkout)
    return found


def test_the_pattern_finds_machine_paths_and_leaves_urls_and_routes() -> None:
    text = (
        "see /tmp/pytest-7/x and /home/ann/runs, /root/.cache; http://h/tmp/x, /v2/models, runs/tmp/x, /act"
    )
    assert machine_paths(text, "/nowhere/checkout") == ["/tmp/pytest-7/x", "/home/ann/runs", "/root/.cache"]
    assert machine_paths("bundle at /srv/me/sncm/runs/b", "/srv/me/sncm") == ["/srv/me/sncm"]


def test_no_machine_paths_in_committed_results_or_docs() -> None:
    files = [
        f
        for f in _tracked()
        if f not in PATH_EXCEPTIONS
        and f.endswith(TEXT_SUFFIXES)
        and (f.startswith("benchmarks/results/") or f.endswith(".md"))
    ]
    assert len(files) > 50  # the results folders and every README
    bad = {}
    for f in files:
        hits = machine_paths(_text(ROOT / f), str(ROOT))
        if hits:
            bad[f] = sorted(set(hits))[:3]
    assert not bad, f"absolute paths of a machine in committed files: {bad}"


def measured_rows(readme: str) -> list[str]:
    """The table rows of README.md's "Measured here" section."""
    section = readme.split("## Measured here", 1)[1].split("\n## ", 1)[0]
    return [
        line
        for line in section.splitlines()
        if line.startswith("| ") and not line.startswith(("| what ", "| ---"))
    ]


LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_every_measured_here_row_links_a_file_that_exists() -> None:
    """The results index (docs/results.md, where README.md's "Measured here" moved): every row
    links the files its figure comes from, relative to the page."""
    rows = measured_rows((ROOT / "docs" / "results.md").read_text())
    assert len(rows) >= 10
    for row in rows:
        links = [t for t in LINK.findall(row) if not t.startswith("http")]
        assert links, f"a 'Measured here' row links no file: {row[:100]}"
        for target in links:
            assert (ROOT / "docs" / target).exists(), f"{target} (linked from: {row[:80]}) does not exist"
