"""Committed results and docs: no absolute path of the machine that wrote them, and every row of
the results index (docs/results.md) links a file that exists."""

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
    """The table rows of a page's "Measured here" section."""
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


# Tracked files over 1 MB, each kept on purpose: the released bundle's perception graph, the traffic
# the fourth split's claims rebuild from (tests/evaluation/test_monitor_rebuild.py) and the demonstration
# targets its development report was rebuilt from (monitor_stops_dev/README.md), one figure.
LARGE_OK = {
    "benchmarks/results/nocrash/policy_v3/bundle/perception.onnx",
    "benchmarks/results/monitor_holes/traffic/demonstrations.npz",
    "benchmarks/results/monitor_stops/traffic/cells/best3-hours/traffic.jsonl.gz",
    "benchmarks/results/study_converged/fig6_reverse.png",
}


def _tracked() -> list[str]:
    run = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if run.returncode != 0:
        pytest.skip("not a git checkout (a source tarball): the tracked-file checks need git")
    return run.stdout.split()


def test_no_new_large_file_and_onnx_only_in_the_released_bundle():
    from sncm.workflows.results_store import RELEASED

    files = _tracked()
    large = {f for f in files if (ROOT / f).exists() and (ROOT / f).stat().st_size > 1_000_000}
    assert large <= LARGE_OK, f"tracked files over 1 MB outside the allow-list: {sorted(large - LARGE_OK)}"
    onnx = [f for f in files if f.endswith(".onnx")]
    assert onnx and all(f.startswith(RELEASED + "/") for f in onnx), [
        f for f in onnx if not f.startswith(RELEASED)
    ]


def test_the_manifest_lists_what_left_the_tree():
    from sncm.workflows.results_store import entries

    listed = entries()
    tracked = set(_tracked())
    assert len(listed) >= 20 and not {e["path"] for e in listed} & tracked
    for e in listed:
        assert re.fullmatch(r"[0-9a-f]{64}", e["sha256"]) and e["size"] > 0 and e["commit"] and e["what"]


def test_fetch_from_a_store_checks_every_file(tmp_path):
    import hashlib
    import json

    from sncm.workflows.results_store import MANIFEST, fetch, state

    data = b"a model's bytes"
    entry = {"path": "benchmarks/results/x/model.onnx", "sha256": hashlib.sha256(data).hexdigest()}
    entry |= {"size": len(data), "commit": "0" * 12, "what": "a test"}
    root, store = tmp_path / "repo", tmp_path / "store"
    (root / MANIFEST).parent.mkdir(parents=True)
    (root / MANIFEST).write_text(json.dumps({"files": [entry]}))
    (store / entry["path"]).parent.mkdir(parents=True)
    (store / entry["path"]).write_bytes(b"other bytes")
    with pytest.raises(ValueError, match="not the listed ones"):
        fetch(str(store), root=root)
    assert state(entry, root) == "absent"  # nothing written from a bad store
    (store / entry["path"]).write_bytes(data)
    assert fetch(str(store), root=root) == [entry["path"]]
    assert state(entry, root) == "present" and fetch(str(store), root=root) == []  # nothing to do twice


def test_fetch_from_git_history_brings_a_listed_graph_back(tmp_path):
    from sncm.workflows.results_store import entries, fetch, state

    _tracked()
    small = min((e for e in entries() if e["path"].endswith(".onnx")), key=lambda e: e["size"])
    has = subprocess.run(["git", "cat-file", "-e", small["commit"]], cwd=ROOT, capture_output=True)
    if has.returncode != 0:
        pytest.skip(
            f"commit {small['commit']} is not in this clone (a shallow one): git history is the store"
        )
    assert fetch(only=small["path"], dest=tmp_path) == [small["path"]]
    assert state(small, tmp_path) == "present"
