"""A reduced NoCrash end to end: the CLI serves a bundle over /act, drives two repetitions of one
route in regular traffic, and the report (shares of the expert's success) rebuilds from the records."""

from __future__ import annotations

import json

import pytest

from sncm.evaluation import nocrash as nc
from sncm.evaluation import nocrash_cli as cli

pytestmark = pytest.mark.slow

REDUCED = [
    "--routes-per-town",
    "1",
    "--tasks",
    "regular",
    "--conditions",
    "new_town",
    "--weathers",
    "1",
    "--repetitions",
    "2",
    "--workers",
    "1",
    "--no-progress",
]


def test_reduced_nocrash_over_act(tmp_path, tiny_bundle):
    expert, served = tmp_path / "expert", tmp_path / "served"
    assert cli.main(["--policy", "expert", "--out", str(expert), *REDUCED]) == 0
    assert (
        cli.main(["--bundle", str(tiny_bundle), "--out", str(served), "--expert", str(expert), *REDUCED]) == 0
    )
    rows = [json.loads(x) for x in (served / "episodes.jsonl").read_text().splitlines()]
    assert sorted(r["repetition"] for r in rows) == [0, 1]
    assert rows[0]["seed"] != rows[1]["seed"] and abs(rows[0]["seed"] - rows[1]["seed"]) == 1
    assert all(r["n_vehicles"] == nc.nocrash_traffic("town02", "regular")[0] for r in rows)
    for r in rows:  # NoCrash's rule: a failure is a time-out or a collision that ended it
        assert r["ended"] in ("goal", "timeout", "collision")
        assert (r["ended"] == "collision") == (r["impact"] is not None)
    doc = json.loads((served / "results.json").read_text())
    assert doc["provenance"]["inputs"]["bundle"]["sha256"] and doc["policy"]["kind"] == "served"
    assert doc["expert"]["source"] and doc["ratio_to_expert"]["regular"]["new_town"] is not None
    assert (served / "success.png").stat().st_size > 1000
    # run again: everything resumes, nothing is driven twice
    assert cli.main(["--bundle", str(tiny_bundle), "--out", str(served), *REDUCED]) == 0
    assert len((served / "episodes.jsonl").read_text().splitlines()) == 2
    assert cli.report_main([str(served), "--expert", str(expert)]) == 0
    assert json.loads((served / "results.json").read_text())["summary"] == doc["summary"]
    # an expert result on other episodes is refused, not silently compared
    other = tmp_path / "expert_val"
    assert cli.main(["--policy", "expert", "--out", str(other), "--routes", "validation", *REDUCED]) == 0
    assert cli.report_main([str(served), "--expert", str(other)]) == 2
