"""The junction test in the towns beyond the grid: every way through every junction (oblique, Y,
five-way, roundabout) with the command CARLA's angle rule gives it, the turn angle reported by
bucket with roundabout exits apart, and the grid's probes unchanged."""

from __future__ import annotations

from collections import Counter

import pytest

from sncm.evaluation.harness import ExpertDriver, Scene
from sncm.evaluation.junction_bench import markdown
from sncm.evaluation.junctions import build_probes, run_probe, summarise_probes
from sncm.simulator.approaches import junction_approaches
from sncm.simulator.network import turn_of_angle


@pytest.fixture(scope="module")
def probes():
    return build_probes(("curves_training",), weathers=(1,))  # curves01, one weather


def test_every_way_through_every_junction_once(probes):
    ways = junction_approaches("curves01")
    assert len(probes) == len(ways) and len({p.id for p in probes}) == len(probes)
    kinds = Counter(p.kind for p in probes)
    assert {"roundabout", "Y", "T_stem", "T_side"} <= set(kinds)  # oblique kinds, not only the grid's
    for p in probes:
        assert p.command == ("follow_lane" if p.kind == "corner" else turn_of_angle(p.angle_deg))
        assert p.expected_exit == p.command or p.kind == "corner"
    angles = [abs(p.angle_deg) for p in probes if p.command in ("left", "right")]
    assert min(angles) < 60 and max(angles) > 100  # turns well away from 90 degrees both ways


def test_the_grid_keeps_its_probes():
    grid = build_probes(("training",), weathers=(1,))
    assert all(p.angle_deg is None and p.exit_road is None for p in grid)
    # the fingerprint of the first probe, as every committed grid record holds it
    assert (grid[0].id, grid[0].fingerprint()) == (
        "training/town01/w01/A0/from_east/follow_lane",
        "67efc307c21b0bd0",
    )


@pytest.mark.slow
def test_the_expert_follows_every_probe_and_the_report_splits_angles(probes):
    scene = Scene()
    rows = [run_probe(p, ExpertDriver(), scene).to_row() for p in probes]
    bad = [(r["id"], r["outcome"], r["exit"]) for r in rows if not r["followed"]]
    assert not bad
    s = summarise_probes(rows)
    angle = s["all"]["by_command_angle"]
    assert any(k.startswith("roundabout/") for k in angle) and any(k.startswith("left/") for k in angle)
    assert sum(m["probes"] for m in angle.values()) == len(rows)
    text = markdown(
        {
            "summary": s,
            "policy": {"name": "expert"},
            "conditions": ["curves_training"],
            "finished": len(rows),
            "probes_total": len(rows),
            "wall_s": None,
        }
    )
    assert "## Per command and turn angle" in text and "| roundabout | left |" in text
    assert "roundabout" in text.split("## Per command and junction kind")[1].split("##")[0].lower()
