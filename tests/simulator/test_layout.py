"""Town layouts are data: the shipped towns load, and bad files fail with messages that say where."""

from __future__ import annotations

import json

import pytest

from sncm.simulator.layout import LayoutError, available_towns, layout_from_dict, load_layout
from sncm.simulator.town import load_town

from .conftest import theta_layout


def test_shipped_towns_load_with_t_and_x_junctions():
    assert {"town01", "town02"} <= set(available_towns())
    kinds = {}
    for name in ("town01", "town02"):
        lay = load_layout(name)
        kinds[name] = sorted(lay.degree(n) for n in range(len(lay.nodes)))
    assert kinds["town01"].count(4) == 2 and kinds["town01"].count(3) == 10
    assert kinds["town02"].count(4) == 1 and kinds["town02"].count(3) == 4
    assert len(load_layout("town02").nodes) < len(load_layout("town01").nodes)  # the new town is smaller


def test_load_by_path(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(theta_layout()))
    assert load_layout(path).name == "theta"
    assert load_town(str(path)).lanes.pieces


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["roads"].append(["A", "Z"]), "names a node that is not in nodes"),
        (
            lambda d: d["nodes"].update(G=[300, 40]) or d["roads"].extend([["C", "G"], ["G", "F"]]),
            "not axis-aligned",
        ),
        (lambda d: d["roads"].remove(["C", "F"]), "dead end"),
        (lambda d: d["roads"].append(["A", "B"]), "listed twice"),
        (lambda d: d["nodes"].update(B=[30, 0]) or d["nodes"].update(E=[30, 80]), "must be at least"),
        (lambda d: d["nodes"].update(A=[0, "x"]), "position must be [x, y]"),
        (lambda d: d.update(decor={"colour": 1}), "unknown keys"),
        (lambda d: d.update(curb_radius_m=2.0), "must exceed sidewalk_width_m"),
    ],
)
def test_bad_layouts_fail_clearly(change, message):
    raw = theta_layout()
    change(raw)
    with pytest.raises(LayoutError) as info:
        layout_from_dict(raw, where="test.json")
    assert message in str(info.value)
    assert str(info.value).startswith("test.json")


def test_collinear_two_road_node_and_crossing_roads_are_refused():
    collinear = theta_layout()
    collinear["roads"].remove(["B", "E"])  # B and E are left with two roads in a line
    with pytest.raises(LayoutError, match="node 'B': joins two collinear roads"):
        layout_from_dict(collinear)
    crossing = theta_layout()
    crossing["nodes"].update(P=[50, -40], Q=[50, 40])
    crossing["roads"].append(["P", "Q"])
    with pytest.raises(LayoutError, match="road A-B: crosses road P-Q away from a node"):
        layout_from_dict(crossing)


def test_unknown_town_lists_the_shipped_ones():
    with pytest.raises(LayoutError, match="town01"):
        load_layout("town99")
