"""Provenance: the command without machine paths, digests of inputs, and a study pinned to the
commit its settings were fixed at."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sncm import provenance
from sncm.workflows.study import StudySettings, check_commit, init_study, load_settings


def test_command_paths_become_relative_to_the_run_folder(tmp_path: Path) -> None:
    out = tmp_path / "runs" / "bench"
    bundle = tmp_path / "runs" / "bundle"
    bundle.mkdir(parents=True)
    (bundle / "manifest.json").write_text("{}")
    argv = [
        str(tmp_path / ".venv/bin/sncm-bench"),
        "--bundle",
        str(bundle),
        f"--out={out}",
        "--episodes",
        "2",
    ]
    cmd = provenance.clean_command(argv, out)
    assert cmd == ["sncm-bench", "--bundle", "../bundle", "--out=.", "--episodes", "2"]
    doc = provenance.describe(base=out, command=argv, inputs={"bundle": bundle, "none": None})
    assert str(tmp_path) not in json.dumps(doc)
    assert doc["inputs"]["bundle"]["path"] == "../bundle" and len(doc["inputs"]["bundle"]["sha256"]) == 64
    # a bundle's digest covers its files' names and bytes
    before = provenance.sha256_tree(bundle)
    (bundle / "manifest.json").write_text('{"x": 1}')
    assert provenance.sha256_tree(bundle) != before
    # a server's path that does not exist here keeps only its name
    assert provenance.local_path("/srv/elsewhere/bundle_r2", out) == "bundle_r2"


def test_a_study_refuses_to_run_from_another_commit(tmp_path: Path) -> None:
    commit, _ = provenance.source_commit()
    if commit is None:
        pytest.skip("not a git checkout: no commit to pin a study to")
    st = StudySettings(seeds=1, steps=1, train_minutes=0)
    init_study(tmp_path, st)
    raw = json.loads((tmp_path / "study.json").read_text())
    assert raw["commit"] == commit and isinstance(raw["dirty"], bool)
    assert load_settings(tmp_path) == st  # the pin is not a setting: a rerun with the same flags agrees
    assert check_commit(tmp_path) == commit
    raw["commit"] = "0" * 40
    (tmp_path / "study.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="fixed at commit 000000000000.*--allow-other-commit"):
        check_commit(tmp_path)
    assert check_commit(tmp_path, allow_other=True) == "0" * 40


def test_a_frozen_install_names_the_commit_in_its_commit_file(tmp_path, monkeypatch):
    """Outside a git checkout (``pip install --target``) the commit comes from the install's COMMIT file."""
    from sncm import provenance

    monkeypatch.setattr(provenance, "SOURCE_ROOT", tmp_path)  # not a git checkout
    assert provenance.source_commit() == (None, None)
    (tmp_path / "COMMIT").write_text("e1988fa0123\n")
    assert provenance.source_commit() == ("e1988fa0123", False)
    assert provenance.describe()["commit"] == "e1988fa0123"
    # inside another checkout (a frozen install under runs/), the COMMIT file still wins
    import subprocess

    repo = tmp_path / "checkout"
    (repo / "frozen").mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    subprocess.run(
        [
            "git",
            "-C",
            str(repo),
            "-c",
            "user.name=t",
            "-c",
            "user.email=t@t",
            "commit",
            "-q",
            "--allow-empty",
            "-m",
            "x",
        ],
        check=True,
    )
    monkeypatch.setattr(provenance, "SOURCE_ROOT", repo / "frozen")
    assert provenance.source_commit()[0] not in (None, "abc123")  # the checkout's HEAD
    (repo / "frozen" / "COMMIT").write_text("abc123\n")
    assert provenance.source_commit() == ("abc123", False)
