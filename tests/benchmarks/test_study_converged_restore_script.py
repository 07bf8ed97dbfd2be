"""benchmarks/study_converged_restore.sh: the converged study's working folders made again from what
is committed. Its two long steps have their own tests (benchmarks/freeze.sh in test_freeze_script.py,
``sncm-sim collect`` in tests/simulator); here they are found finished (a frozen install's COMMIT, each
recording's ``done``) so the rest runs for real: the count check against the study's recordings (real
HDF5 files with the study's file and frame counts, one-byte frames), the settings check, the copy of
every finished job and nothing else, a second run that changes nothing, and the stops."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest

# folder -> (files, frames) as the script checks them: the study's recordings
COUNTS = {"data/expert/corl": (304, 60662), "data/expert/dense": (425, 84959), "val": (55, 10962)}
SHA = "0123456789abcdef0123456789abcdef01234567"


def _recording(d: Path, files: int, frames: int) -> None:
    d.mkdir(parents=True)
    sizes = np.full(files, frames // files)
    sizes[: frames % files] += 1
    for i, n in enumerate(sizes):
        with h5py.File(d / f"episode_{i:05d}.h5", "w") as h:
            h.create_dataset("rgb", data=np.zeros((int(n), 1), np.uint8))
    (d / "done").touch()


@pytest.fixture
def layout(tmp_path: Path) -> dict[str, Path]:
    results = tmp_path / "results"
    for job in ("runs/cil-s0", "runs/sncm-s0", "curve_runs/cil-s3"):
        (results / job / "junctions").mkdir(parents=True)
        (results / job / "junctions" / "junctions.json").write_text(json.dumps({"job": job}))
        (results / job / "done.json").write_text("{}")
    (results / "runs" / "cil-s1").mkdir()  # committed part-way (no done.json): not a finished job
    (results / "study.json").write_text(json.dumps({"commit": SHA, "arms": ["cil", "sncm"]}))
    (results / "protocol.json").write_text(json.dumps({"primary": "nocrash regular"}))
    frozen = tmp_path / "frozen"
    frozen.mkdir()
    (frozen / "COMMIT").write_text(SHA + "\n")
    demos = tmp_path / "demos"
    for sub, (files, frames) in COUNTS.items():
        _recording(demos / sub, files, frames)
    return {"RESULTS": results, "OUT": tmp_path / "out", "FROZEN": frozen, "DEMOS_DIR": demos}


def _env(layout: dict[str, Path]) -> dict[str, str]:
    return {k: str(v) for k, v in layout.items()}


def _restore(bench: Path, layout: dict[str, Path]) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(bench / "study_converged_restore.sh")],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **_env(layout)},
    )


def test_restore_copies_the_finished_jobs_and_prints_the_resume_command(run_script, bench, layout) -> None:
    out = run_script(["bash", str(bench / "study_converged_restore.sh")], timeout=300, env=_env(layout))
    for sub, (files, frames) in COUNTS.items():
        assert f"{layout['DEMOS_DIR'] / sub}: {files} files, {frames} frames, as the study's" in out
    assert "restored 3 finished jobs" in out and "curve_runs/cil-s3" in out
    dest = layout["OUT"]
    for job in ("runs/cil-s0", "runs/sncm-s0", "curve_runs/cil-s3"):
        assert (dest / job / "junctions" / "junctions.json").read_text() == json.dumps({"job": job})
        assert (dest / job / "done.json").exists()
    assert not (dest / "runs" / "cil-s1").exists()  # unfinished: the study script runs it
    for f in ("study.json", "protocol.json"):
        assert (dest / f).read_bytes() == (layout["RESULTS"] / f).read_bytes()
    assert (
        "study_converged.sh >> runs/study_converged.log" in out and f"DEMOS_DIR={layout['DEMOS_DIR']}" in out
    )

    # a job the study script is running (no done.json in OUT yet) is not touched; a second run copies none
    (dest / "runs" / "cil-s1").mkdir()
    (dest / "runs" / "cil-s1" / "recipe.log").write_text("step 500")
    again = run_script(["bash", str(bench / "study_converged_restore.sh")], timeout=300, env=_env(layout))
    assert "restored 0 finished jobs" in again
    assert (dest / "runs" / "cil-s1" / "recipe.log").read_text() == "step 500"


def test_restore_stops_on_recordings_that_are_not_the_studys(bench, layout) -> None:
    val = layout["DEMOS_DIR"] / "val"
    victim = sorted(val.glob("*.h5"))[0]
    with h5py.File(victim, "r") as h:
        n = len(h["rgb"])
    with h5py.File(victim, "w") as h:  # one frame fewer
        h.create_dataset("rgb", data=np.zeros((n - 1, 1), np.uint8))
    proc = _restore(bench, layout)
    assert proc.returncode != 0
    assert f"{val}: 55 files, 10961 frames; the study's recordings have 55, 10962" in proc.stderr
    assert not (layout["OUT"] / "runs").exists()  # nothing copied from a study it cannot go on with


def test_restore_stops_on_a_frozen_install_or_settings_of_another_commit(bench, layout) -> None:
    (layout["FROZEN"] / "COMMIT").write_text("f" * 40 + "\n")
    proc = _restore(bench, layout)
    assert proc.returncode == 2 and "frozen install of another commit" in proc.stderr

    (layout["FROZEN"] / "COMMIT").write_text(SHA + "\n")
    layout["OUT"].mkdir()
    (layout["OUT"] / "study.json").write_text(json.dumps({"commit": SHA, "arms": ["cil"]}))
    proc = _restore(bench, layout)
    assert proc.returncode == 2 and "study.json differs" in proc.stderr
