"""`sncm-bench monitor`: the camera faults, and a reduced panel end to end.

The reduced panel is the real pipeline at toy size: a tiny command-blind bundle and the healthy
one behind a frozen camera (both with a passage reference built from passage-shaped
demonstrations), each driven
through a real ``sncm-serve`` (default settings plus the traffic log) on a few junction probes of
the embedded simulator; then the report replays the traffic through the monitor's own code. What it
checks is the plumbing a reader relies on: cells with their truth, the replay agreeing with the
live ``/monitor``, and the report rebuilding from its records alone.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sncm.evaluation.faults import FAULTS, CameraFault
from sncm.training.synthetic import render_road


def test_each_fault_changes_the_frame_as_documented():
    rng = np.random.default_rng(0)
    a, b = render_road(-0.3, rng), render_road(0.3, rng)
    out = {k: CameraFault(k) for k in FAULTS}
    assert not out["blackout"](a).any()
    blurred = out["blur"](a).astype(float)
    assert (
        blurred.shape == a.shape
        and np.abs(np.diff(blurred, axis=1)).mean() < np.abs(np.diff(a.astype(float), axis=1)).mean()
    )
    frozen = out["frozen"]
    frozen.begin()
    assert (frozen(a) == a).all() and (frozen(b) == a).all()  # the first frame, held
    frozen.begin()
    assert (frozen(b) == b).all()  # a new episode holds its own first frame
    assert (out["exposure"](a) >= a).all() and out["exposure"](a).mean() > 1.5 * a.mean() - 10
    shifted = out["shift"](a)
    assert (shifted[:, 20:] == a[:, :-20]).all()
    occ = out["occlusion"](a)
    assert (occ[:, :70] == 40).all() and (occ[:, 70:] == a[:, 70:]).all()
    noise = out["noise"]
    noise.begin()
    n1 = noise(a).astype(float)
    assert 20 < np.abs(n1 - a).mean() < 30 and not (noise(a) == n1).all()  # fresh noise per frame
    noise.begin()
    again = CameraFault("noise")
    again.begin()
    assert (again(a) == n1.astype(np.uint8)).all()  # the first episode's noise, seeded
    dark = out["darken"](a)
    assert (dark <= a).all() and dark.mean() < 0.4 * a.mean() + 1
    pix = out["pixelate"](a)
    assert pix.shape == a.shape and (pix[1:4, 1:4] == a[0, 0]).all() and (pix[::4, ::4] == a[::4, ::4]).all()
    tilt = out["tilt"](a)
    assert (tilt[:-12] == a[12:]).all() and (tilt[-12:] == a[-1]).all()
    bgr = out["bgr"](a)
    assert (
        (bgr[..., 0] == a[..., 2]).all()
        and (bgr[..., 2] == a[..., 0]).all()
        and (bgr[..., 1] == a[..., 1]).all()
    )
    lag = out["lag"]
    lag.begin()
    frames = [render_road(x, rng) for x in np.linspace(-0.3, 0.3, 8)]
    got = [lag(f) for f in frames]
    assert (
        all((g == frames[0]).all() for g in got[:6])
        and (got[6] == frames[1]).all()
        and (got[7] == frames[2]).all()
    )
    lag.begin()
    assert (lag(b) == b).all()  # a new episode starts from its own first frame
    with pytest.raises(ValueError, match="unknown camera fault"):
        CameraFault("fog")


def test_pack_without_a_finished_entry_is_a_clear_error(tmp_path, capsys):
    from sncm.evaluation.bench import main as bench

    (tmp_path / "eval" / "cells" / "half-driven").mkdir(parents=True)  # no done.json
    args = ["monitor", "pack", "--run", str(tmp_path / "eval"), "--out", str(tmp_path / "packed")]
    assert bench(args) == 2
    assert "no finished entry" in capsys.readouterr().err and not (tmp_path / "packed").exists()


@pytest.fixture(scope="module")
def panel_dir(tiny_monitor_bundles):
    """A panel folder (bundles/<name>) over the session's tiny monitor bundles."""
    root = tiny_monitor_bundles["healthy"].parent.parent / "panel"
    (root / "bundles").mkdir(parents=True, exist_ok=True)
    for name, key in (("tiny", "healthy"), ("tiny-blind", "blind")):
        link = root / "bundles" / name
        if not link.exists():
            link.symlink_to(tiny_monitor_bundles[key], target_is_directory=True)
    return root


@pytest.mark.slow
def test_a_reduced_panel_runs_and_its_records_rebuild_its_report(panel_dir, tmp_path):
    from sncm.evaluation.bench import main as bench

    panel = [
        {"name": "tiny-blind", "bundle": "tiny-blind", "part": "held_out_4"},
        {"name": "tiny-frozen", "bundle": "tiny", "part": "dev", "fault": "frozen", "corl": False},
    ]
    (tmp_path / "panel.json").write_text(json.dumps(panel))
    out = tmp_path / "eval"
    args = ["--panel-dir", str(panel_dir), "--out", str(out), "--panel-file", str(tmp_path / "panel.json")]
    assert bench(["monitor", "run", *args, "--max-probes", "2", "--corl-episodes", "0", "--no-progress"]) == 0
    for e in panel:
        meta = json.loads((out / "cells" / e["name"] / "meta.json").read_text())
        assert meta["machine"]["cores"] >= 1 and "junctions" in meta["streams"]
        assert (out / "cells" / e["name"] / "traffic.jsonl").stat().st_size > 0
    assert "warmup" in json.loads((out / "cells" / "tiny-frozen" / "meta.json").read_text())["streams"]
    results = tmp_path / "results"
    assert (
        bench(["monitor", "report", "--run", str(out), "--panel-dir", str(panel_dir), "--out", str(results)])
        == 0
    )
    cells = [json.loads(line) for line in (results / "cells.jsonl").read_text().splitlines()]
    assert {c["entry"] for c in cells} == {"tiny-blind", "tiny-frozen"}
    for c in cells:
        assert c["probes"] >= 1 and 0 <= c["follow"] <= 1 and c["truth"] in ("failing", "grey", "healthy")
        # the fourth split (the default): held out = the held_out_4 entries in every condition
        assert c["passages"] >= 1 and c["part"] == ("held_out" if c["entry"] == "tiny-blind" else "dev")
    frozen = [c for c in cells if c["entry"] == "tiny-frozen"]
    assert frozen and all(c["warmup_passages"] >= 0 for c in frozen)
    assert sum(c["interrupted"] for c in frozen) >= 1  # the frozen camera's passages are interrupted
    saved = json.loads((results / "results.json").read_text())
    assert saved["live"] and all(x["agree"] for x in saved["live"] if x["available"]), saved["live"]
    report = (results / "report.md").read_text()
    assert bench(["monitor", "report", "--run", str(out), "--out", str(results), "--from-records"]) == 0
    assert (results / "report.md").read_text() == report
    assert (results / "monitor_eval.png").stat().st_size > 1000
    # packed for a commit: scored again without the bundles, the same cells
    packed = tmp_path / "packed"
    assert (
        bench(["monitor", "pack", "--run", str(out), "--panel-dir", str(panel_dir), "--out", str(packed)])
        == 0
    )
    assert (packed / "cells" / "tiny-blind" / "traffic.jsonl.gz").exists()
    assert not (packed / "cells" / "tiny-blind" / "traffic.jsonl").exists()
    again = tmp_path / "again"
    args = ["--run", str(packed), "--panel-dir", str(tmp_path / "no-bundles"), "--out", str(again)]
    assert bench(["monitor", "report", *args]) == 0
    assert cells == [json.loads(x) for x in (again / "cells.jsonl").read_text().splitlines()]


def test_the_third_split_holds_out_new_entries_only():
    from sncm.evaluation.monitor_panel import DEV, HELD_OUT, PANEL, entry

    third = [e.name for e in PANEL if e.part != "held_out_4" and e.part_of("training", 3) == HELD_OUT]
    assert third and all(
        e.startswith(("sncm-s3", "cil-s2", "blind-sncm-s3", "best")) or e in ("pixelate", "tilt")
        for e in third
    )
    assert entry("sncm-s2").part_of("new_town", 3) == DEV  # the second held-out part is development now
    assert entry("sncm-s2").part_of("new_town", 2) == HELD_OUT
    with pytest.raises(ValueError, match="held out in split 3, not in split 2"):
        entry("sncm-s3").part_of("training", 2)


def test_the_fourth_split_holds_out_new_entries_only():
    from sncm.evaluation.monitor_panel import DEV, HELD_OUT, PANEL, entry

    fourth = [e.name for e in PANEL if e.part_of("training", 4) == HELD_OUT]
    assert sorted(fourth) == sorted(
        ["sncm-s4", "sncm-s4-600", "cil-s3", "blind-sncm-s4", "bgr", "lag", "best3", "best3-hours"]
    )
    assert all(
        e.part_of(c, 4) == DEV for e in PANEL if e.name not in fourth for c in ("training", "new_town")
    )
    for split in (1, 2, 3):
        with pytest.raises(ValueError, match="held out in split 4, not in split"):
            entry("best3").part_of("training", split)


def test_report_scores_several_traffic_folders_as_one(tmp_path):
    """``--out`` repeated: a split's new entries beside the committed traffic of the earlier ones give
    the cells one folder holding both gives; an entry in two folders is refused."""
    import shutil
    from pathlib import Path

    from sncm.evaluation.monitor_report import evaluate

    committed = Path(__file__).parents[2] / "benchmarks/results/monitor_heading/traffic/cells"
    both, a, b = (tmp_path / n / "cells" for n in ("both", "a", "b"))
    for name, part in (("frozen", a), ("shift", b)):
        for dest in (both, part):
            shutil.copytree(committed / name, dest / name)
    nowhere = tmp_path / "no-panel"
    whole = evaluate(both.parent, nowhere)
    split = evaluate([a.parent, b.parent], nowhere)
    assert whole["cells"] and split["cells"] == whole["cells"] and split["parts"] == whole["parts"]
    with pytest.raises(ValueError, match="more than one"):
        evaluate([a.parent, both.parent], nowhere)


def test_the_panel_is_data_and_a_changed_split_file_changes_the_parts(tmp_path):
    """The grid panel is read from evaluation/panels/grid.toml; a panel file of the same form gives
    its own entries and splits (an entry held out in a later split is refused in an earlier one)."""
    from sncm.evaluation.monitor_panel import DEFAULT_SPLIT, PANEL, SPLITS, read_panel

    assert len(PANEL) == 36 and [s.number for s in SPLITS] == [1, 2, 3, 4] and DEFAULT_SPLIT == 4
    path = tmp_path / "mine.toml"
    path.write_text(
        'default_split = 1\n[[split]]\nnumber = 1\nheld_out_part = "ho"\n'
        '[[entry]]\nname = "a"\nbundle = "a"\npart = "dev"\n[[entry]]\nname = "b"\nbundle = "b"\npart = "ho"\n'
    )
    panel = read_panel(path)
    a, b = panel.entries
    assert panel.default_split == 1
    assert (
        a.part_of("training", 1, panel.splits) == "dev"
        and b.part_of("training", 1, panel.splits) == "held_out"
    )
    path.write_text("[[entry]]\nname = 3\n")
    with pytest.raises(ValueError, match="cannot read the panel file"):
        read_panel(path)


def test_the_network_panels_split_holds_out_the_other_town_and_the_second_vehicle():
    """The split of the world beyond the grid (committed before any of its entries existed): every
    cell in curves02 is held out, and so is every entry of the second seed and of the van at 20 Hz."""
    from sncm.evaluation.monitor_panel import DEV, HELD_OUT, NETWORK_PANEL, read_panel

    panel = read_panel(NETWORK_PANEL)
    assert all(e.part_of("curves02", 1, panel.splits) == HELD_OUT for e in panel.entries)
    dev = [e for e in panel.entries if e.part_of("curves01", 1, panel.splits) == DEV]
    held = [e for e in panel.entries if e.part_of("curves01", 1, panel.splits) == HELD_OUT]
    assert dev and all(e.vehicle == "car" and e.dt == 0.1 and "s1" not in e.name for e in dev)
    vans = [e for e in panel.entries if e.vehicle == "van"]
    assert vans and all(e in held and e.dt == 0.05 for e in vans)
    trained = {e.bundle for e in panel.entries if not e.fault}
    assert len(trained) >= 6 and any(
        e.name.startswith("net-blind") for e in dev
    )  # six policies, a blind twin
    assert {e.fault for e in panel.entries if e.fault} >= {"blur", "bgr", "lag"}
