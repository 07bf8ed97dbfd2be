"""The panel driver beyond the grid: a panel file's ``[drive]`` table sets the streams' conditions
(the network towns'), an entry of the second vehicle is driven at 20 Hz with uneven steps and sends
each frame's simulation time and (``route_hints``) each junction frame's route hint, and a split that
names a town holds out every condition in it."""

from __future__ import annotations

import json

import pytest

from sncm.evaluation.monitor_drive import StreamPlan, _probes, _world
from sncm.evaluation.monitor_panel import DEV, HELD_OUT, read_panel
from sncm.monitor.traffic import read_traffic

PANEL = """
default_split = 1
[[split]]
number = 1
held_out_part = "held_out"
held_out_conditions = ["curves02"]
[drive]
junctions = [["curves_training", [1]], ["curves_new_town", [1]]]
timed_jitter = 0.2
route_hints = true
[[entry]]
name = "van-tiny"
bundle = "tiny"
part = "dev"
vehicle = "van"
dt = 0.05
corl = false
"""


def test_the_network_panel_file_drives_its_own_conditions_and_vehicle():
    panel = read_panel("panels/network.toml")
    plan = StreamPlan.from_drive(panel.drive)
    assert {c for c, _ in plan.junctions} == {"curves_training", "curves_new_town"}
    van = next(e for e in panel.entries if e.vehicle == "van")
    probes = _probes(plan.junctions, 3, _world(van, plan))
    assert {p.town for p in probes} == {"curves01", "curves02"}
    assert all((p.vehicle, p.dt, p.dt_jitter) == ("van", 0.05, plan.timed_jitter) for p in probes)
    car = next(e for e in panel.entries if e.vehicle == "car")
    assert _world(car, plan) == {} and all(p.vehicle is None for p in _probes(plan.junctions, 3, {}))
    assert car.part_of("curves_new_town", 1, panel.splits) == HELD_OUT  # the held-out town
    assert car.part_of("curves_training", 1, panel.splits) == DEV
    with pytest.raises(ValueError, match="unknown fields"):
        StreamPlan.from_drive({"junction": []})


@pytest.mark.slow
def test_a_van_entry_is_driven_at_20_hz_with_timestamps(tiny_monitor_bundles, tmp_path):
    from sncm.evaluation.bench import main as bench

    panel_dir = tmp_path / "panel"
    (panel_dir / "bundles").mkdir(parents=True)
    (panel_dir / "bundles" / "tiny").symlink_to(tiny_monitor_bundles["healthy"], target_is_directory=True)
    (tmp_path / "net.toml").write_text(PANEL)
    out = tmp_path / "eval"
    args = ["--panel-dir", str(panel_dir), "--out", str(out), "--panel-file", str(tmp_path / "net.toml")]
    assert bench(["monitor", "run", *args, "--max-probes", "1", "--corl-episodes", "0", "--no-progress"]) == 0
    cell = out / "cells" / "van-tiny"
    probes = [json.loads(x) for x in (cell / "junctions.jsonl").read_text().splitlines()]
    assert {p["town"] for p in probes} == {"curves01", "curves02"}
    rows = read_traffic(cell / "traffic.jsonl")
    stamps = [r.timestamp for r in rows if r.agent == probes[0]["agent"]]
    assert stamps and all(t is not None for t in stamps)
    steps = [b - a for a, b in zip(stamps, stamps[1:], strict=False) if b > a]
    assert (
        0.04 - 1e-9 <= min(steps) and max(steps) <= 0.06 + 1e-9 and max(steps) - min(steps) > 0.005
    )  # 20 Hz, uneven
    assert any(r.hint is not None for r in rows)  # the route hint on the junction frames
    assert all((r.hint is None) == (r.command == 0) for r in rows)  # and only there
    live = json.loads((cell / "monitor_junctions.json").read_text())
    timing = live["passages"]["timing"]
    assert timing["untimed"] == 0 and timing["timestamped"] >= len(stamps), timing
    results = tmp_path / "results"
    report = [
        "monitor",
        "report",
        "--run",
        str(out),
        "--panel-dir",
        str(panel_dir),
        "--out",
        str(results),
    ]
    assert bench([*report, "--panel-file", str(tmp_path / "net.toml"), "--split", "1"]) == 0
    assert json.loads((results / "results.json").read_text())["route_hints"] is True
    plain = tmp_path / "results_plain"
    plain_report = [*report[:-1], str(plain), "--panel-file", str(tmp_path / "net.toml"), "--no-route-hints"]
    assert bench(plain_report) == 0
    assert json.loads((plain / "results.json").read_text())["route_hints"] is False
    cells = [json.loads(x) for x in (results / "cells.jsonl").read_text().splitlines()]
    assert {(c["condition"], c["part"]) for c in cells} <= {
        ("curves_training", DEV),
        ("curves_new_town", HELD_OUT),
    }
    assert any(c["part"] == HELD_OUT for c in cells) or not any(
        c["condition"] == "curves_new_town" for c in cells
    )
