"""Records and provenance: typed rows that refuse wrong fields, and reports that rebuild from the
records alone (a small expert run: delete the summary, rebuild, compare)."""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import pytest

from sncm.evaluation import records
from sncm.evaluation.bench import main as bench_main
from sncm.evaluation.records import EpisodeRecord, ProbeRecord, RecordError
from sncm.evaluation.report import markdown_report


def _episode(**over) -> EpisodeRecord:
    base = dict(
        id="training/straight/w01/e000",
        fingerprint="f" * 16,
        policy="expert",
        condition="training",
        task="straight",
        town="town01",
        weather=1,
        index=0,
        success=True,
        ended="goal",
        completion=1.0,
        time_s=20.0,
        steps=200,
        time_budget_s=40.0,
        route_length_m=100.0,
        distance_m=99.0,
        distance_to_goal_m=1.5,
        collisions={"vehicle": 0, "pedestrian": 0, "other": 0},
        infractions={"opposite_lane": 0, "off_road": 0},
        junctions=[],
        planned_junctions=0,
        replans=0,
        wall_s=0.5,
    )
    return EpisodeRecord(**{**base, **over})


def test_rows_round_trip_and_refuse_wrong_fields(tmp_path: Path) -> None:
    recs = [_episode(), _episode(id="training/straight/w01/e001", index=1, seed=7, start=3, goal=9)]
    path = records.write_records(tmp_path / "episodes.jsonl.gz", recs)
    assert gzip.open(path, "rt").read().count("\n") == 2
    assert records.read_records(tmp_path / "episodes.jsonl", EpisodeRecord) == recs  # the .gz twin is found
    row = recs[0].to_row()
    assert row["record"] == "episode" and row["seed"] is None
    # a renamed field fails where it is read, naming the file and line
    bad = tmp_path / "bad.jsonl"
    renamed = dict(row)
    renamed["successful"] = renamed.pop("success")
    bad.write_text(json.dumps(recs[1].to_row()) + "\n" + json.dumps(renamed) + "\n")
    with pytest.raises(
        RecordError, match=r"bad.jsonl:2.*unknown fields \['successful'\].*missing fields \['success'\]"
    ):
        records.read_records(bad, EpisodeRecord)
    # a probe file read as episodes is refused by kind
    probe_row = {"record": "probe", **{k: 0 for k in ("id",)}}
    (tmp_path / "p.jsonl").write_text(json.dumps(probe_row) + "\n")
    with pytest.raises(RecordError, match="'probe' record where 'episode'"):
        records.read_records(tmp_path / "p.jsonl", EpisodeRecord)
    # rows written before the records issue (no ``record``, no seed/start/goal) still load
    old = {k: v for k, v in recs[0].to_row().items() if k not in ("record", "seed", "start", "goal", "agent")}
    (tmp_path / "old.jsonl").write_text(json.dumps(old) + "\n" + '{"torn')
    [loaded] = records.read_records(tmp_path / "old.jsonl", EpisodeRecord)
    assert loaded.seed is None and loaded.success is True


def _strip_run_lines(text: str) -> str:
    """The report without the lines that describe the run (wall time, seed), which records do not hold."""
    return "\n".join(x for x in text.splitlines() if not x.startswith(("Episodes:", "Probes:", "Protocol:")))


def test_bench_report_rebuilds_from_records_alone(tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench"
    args = ["--policy", "expert", "--out", str(out), "--episodes", "1", "--workers", "1", "--no-progress"]
    assert bench_main([*args, "--tasks", "straight,one_turn", "--conditions", "training,new_town"]) == 0
    original = json.loads((out / "results.json").read_text())
    # provenance: the commit, the command without machine paths, the packages, the machine
    prov = original["provenance"]
    assert prov["command"][0] and not any(str(tmp_path) in t for t in prov["command"])
    assert prov["command"][prov["command"].index("--out") + 1] == "."
    assert set(prov["packages"]) >= {"torch", "onnxruntime", "openvino", "numpy"}
    assert prov["machine"]["cpu_class"] and prov["wall_s"] >= 0
    assert original["summary"]["cell_average"]["cells"] == 4
    # 1) the summary kept: rebuilding from the records gives the same summary
    assert bench_main(["report", str(out)]) == 0
    kept = json.loads((out / "results.json").read_text())
    assert kept["summary"] == original["summary"] and kept["provenance"] == original["provenance"]
    # 2) the records alone (compressed, as committed): delete every summary file and rebuild
    alone = tmp_path / "alone"
    alone.mkdir()
    with (out / "episodes.jsonl").open("rb") as src, gzip.open(alone / "episodes.jsonl.gz", "wb") as dst:
        shutil.copyfileobj(src, dst)
    assert bench_main(["report", str(alone)]) == 0
    rebuilt = json.loads((alone / "results.json").read_text())
    assert rebuilt["summary"] == original["summary"]
    assert rebuilt["protocol"]["tasks"] == ["straight", "one_turn"] and rebuilt["protocol"]["episodes"] == 1
    assert _strip_run_lines((alone / "report.md").read_text()) == _strip_run_lines(markdown_report(original))
    assert (alone / "success.png").stat().st_size > 0
    # a records file with a wrong row is a clear error, not a silent default
    (alone / "episodes.jsonl.gz").unlink()
    (alone / "episodes.jsonl").write_text('{"record": "episode", "id": "x"}\n')
    assert bench_main(["report", str(alone)]) == 2
    assert "missing fields" in capsys.readouterr().err


def test_junction_report_rebuilds_from_records_alone(tmp_path: Path, capsys) -> None:
    out = tmp_path / "j"
    args = ["junctions", "--policy", "straight", "--out", str(out), "--conditions", "new_town"]
    assert bench_main([*args, "--weathers", "1", "--workers", "1", "--no-progress"]) == 0
    original = json.loads((out / "junctions.json").read_text())
    assert original["provenance"]["commit"] is None or len(original["provenance"]["commit"]) == 40
    rows = records.read_records(out / "probes.jsonl", ProbeRecord)
    assert len(rows) == original["finished"] and all(r.seed is not None and r.start for r in rows)
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(out / "probes.jsonl", alone / "probes.jsonl")
    assert bench_main(["junctions", "report", str(alone)]) == 0
    rebuilt = json.loads((alone / "junctions.json").read_text())
    assert rebuilt["summary"] == original["summary"]
    strip = _strip_run_lines
    assert strip((alone / "junctions.md").read_text()) == strip((out / "junctions.md").read_text())
    capsys.readouterr()
