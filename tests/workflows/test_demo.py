"""``sncm demo --quick`` end to end from a clean folder: collect, train, export, serve, drive, report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sncm import machine


@pytest.mark.slow
def test_quick_demo_from_a_clean_folder(tmp_path):
    exe = Path(sys.executable).with_name("sncm")
    out = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [str(exe), "demo", "--quick", "--out", str(out), "--no-progress"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = proc.stdout
    stages = ("collect", "train", "export", "serve and drive", "released policy", "report")
    for k, stage in enumerate(stages, 1):
        assert f"[{k}/{len(stages)}] {stage}" in text
    assert "| Method | New town & weather T1 |" in text and "| expert | 100 |" in text
    assert "Drift verdicts" in text and "follow_lane" in text

    assert list((out / "data" / "train" / "expert").glob("data_*.h5")) and list(
        (out / "data" / "val").rglob("data_*.h5")
    )
    assert list((out / "train" / "checkpoints").glob("*.pt")) and (out / "train" / "priors.png").exists()
    manifest = json.loads((out / "bundle" / "manifest.json").read_text())
    assert manifest["model_name"] == "sncm-demo"
    # the monitor's reference comes from the expert's training recordings, not the few validation ones
    assert manifest["monitor"]["source"]["folder"] == "expert", manifest["monitor"]["source"]
    for who in ("policy", "expert"):
        res = json.loads((out / "bench" / who / "results.json").read_text())
        assert res["finished"] == res["episodes_total"] == 2
        for f in ("episodes.jsonl", "report.md", "success.png", "confusion.png"):
            assert (out / "bench" / who / f).stat().st_size > 0
    served = json.loads((out / "bench" / "policy" / "results.json").read_text())
    assert served["policy"]["model_name"] == "sncm-demo"
    monitor = json.loads((out / "monitor.json").read_text())
    # every served frame entered a window or was left out of it for a reason the monitor counts
    entered = sum(c["served"] for c in monitor["commands"].values())
    assert entered + sum(monitor["left_out"].values()) >= sum(
        r["steps"]
        for r in map(json.loads, (out / "bench" / "policy" / "episodes.jsonl").read_text().splitlines())
    )
    summary = json.loads((out / "demo.json").read_text())
    # one DAgger round: the first training's policy drove new episodes, the expert labelled them,
    # and training went on over both (the exported checkpoint is the last one, past the round)
    (round1,) = summary["dagger"]
    assert 0 < round1["policy_frames"] <= round1["frames"]
    assert list((out / "data" / "train" / "dagger_1").glob("data_*.h5"))
    assert (out / "dagger_1" / "bundle" / "manifest.json").exists()
    assert manifest["training"]["step"] == 12 and "step_0000006" in round1["checkpoint"]
    assert set(summary["stages_s"]) == set(stages)
    assert summary["success_pct"]["expert"] == 100.0 and (out / "compare.md").exists()
    # the figures name their machine, training precision and steps (summary and report)
    assert summary["machine"]["cpu_class"] in machine.CLASSES and summary["machine"]["cores"] >= 1
    assert summary["trained"]["steps"] == 12 and summary["trained"]["precision"] in ("fp32", "bf16")
    assert summary["trained"]["served_backend"] and summary["trained"]["served_int8"] is False
    # no host path in the summary: every path is relative to the run folder
    assert all(not os.path.isabs(v) and (out / v).exists() for v in summary["paths"].values())
    assert not os.path.isabs(round1["checkpoint"])
    report = (out / "compare.md").read_text()
    assert report.startswith("Machine: ") and "Trained 12 steps" in report
    # the NoCrash-regular line: the policy and the expert on the same episodes, from their records
    assert "NoCrash-regular" in report and summary["nocrash"]["expert"]["success"] == 1
    for who in ("policy", "expert"):
        rows = (out / "bench" / f"nocrash_{who}" / "episodes.jsonl").read_text().splitlines()
        assert len(rows) == summary["nocrash"][who]["episodes"] == 1

    # the released best policy, served beside it, drove the same junction test; its monitor was read
    released = summary["released"]
    assert (
        released["bundle"] == summary["config"]["released"] == "benchmarks/results/nocrash/policy_v3/bundle"
    )
    assert released["junction_turns"]["probes"] >= 1 and set(released["verdicts"]) == set(summary["verdicts"])
    assert (out / released["junctions"]).exists() and (out / released["monitor"]).exists()
    assert (
        "The monitor on the released policy" in report and "The monitor on the policy trained here" in report
    )

    again = subprocess.run(
        [str(exe), "demo", "--quick", "--out", str(out)], env=env, capture_output=True, text=True
    )
    assert again.returncode == 2 and "--force" in again.stderr  # an earlier run is never overwritten silently


def test_a_missing_released_bundle_is_refused_before_any_stage(tmp_path, capsys):
    from sncm.workflows.cli import main

    out = tmp_path / "run"
    assert main(["demo", "--quick", "--out", str(out), "--released", str(tmp_path / "nothing")]) == 2
    assert "the released bundle is not at" in capsys.readouterr().err
    assert not out.exists()  # nothing recorded, nothing trained
