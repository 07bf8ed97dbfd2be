"""The guides: docs/ builds as a site with ``mkdocs build --strict`` (every page in the nav, every link
between pages and anchor resolving), and every relative link in docs/, README.md and CHANGELOG.md
that leaves the site (a part's README, a results folder, the example client) resolves on disk;
README.md stays a front page (~150 lines)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_the_docs_site_builds_strict(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert (tmp_path / "site" / "connect" / "index.html").exists()
    assert (tmp_path / "site" / "monitor-runbook" / "index.html").exists()


def test_every_relative_link_resolves():
    pages = [*sorted((ROOT / "docs").glob("*.md")), ROOT / "README.md", ROOT / "CHANGELOG.md"]
    bad = []
    for page in pages:
        for target in LINK.findall(page.read_text()):
            if target.startswith(("http://", "https://", "mailto:")):
                continue
            if not (page.parent / target).exists():
                bad.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not bad, bad


def test_the_readme_is_a_front_page():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 150, len(lines)
    assert max(len(x) for x in lines) <= 400  # no table cell of a thousand characters
