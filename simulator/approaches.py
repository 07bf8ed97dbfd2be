"""Every way through every junction of a town: what a junction test drives.

``junction_approaches(town)`` lists, for each node with two or more roads, each lane arriving at it
and each way out: the connector pieces in order (one at a grid junction or a network junction,
several at a roundabout), the exit lane, the heading change from the end of the arriving lane to
the start of the exit lane [deg, > 0 = left] and the turn it makes (the grid's rule in the grid
towns, CARLA's angle rule in the network towns, as the planner's commands and the junction
tracker's exits). For the grid towns the (lane, connector, exit lane, turn) rows are those
``sncm.evaluation.junctions.approaches`` builds (tested).
"""

from __future__ import annotations

import math

from sncm.simulator.town import Town, load_town


def _grid_exits(lanes, lane: int) -> list[dict]:
    out = []
    for c in lanes.successors[lane]:
        p = lanes.pieces[c]
        out.append(
            {
                "pieces": (c,),
                "exit_lane": lanes.successors[c][0],
                "angle": math.degrees(p.curvature * p.length),
                "turn": p.turn,
            }
        )
    return out


def junction_approaches(town: str | Town) -> list[dict]:
    """One dict per (node, arriving lane, way out); see the module docstring."""
    town = load_town(town)
    lay, lanes = town.layout, town.lanes
    network = hasattr(lanes, "exits")
    out = []
    for n in range(len(lay.nodes)):
        if lay.degree(n) < 2:
            continue
        for r_in, _a_in in lay.arms(n):
            a, b = lay.roads[r_in]
            lane = lanes.lane_of[(r_in, b if a == n else a)]  # the lane driving towards n
            p = lanes.pieces[lane]
            heading = math.degrees(p.heading + p.curvature * p.length)
            for e in lanes.exits(lane) if network else _grid_exits(lanes, lane):
                out.append(
                    {
                        "node": n,
                        "node_name": lay.node_names[n],
                        "kind": lay.node_kind(n),
                        "approach_road": r_in,
                        "approach_heading_deg": round(math.remainder(heading, 360.0), 6),
                        "lane": lane,
                        "connector": e["pieces"][0],
                        "pieces": tuple(e["pieces"]),
                        "exit_lane": e["exit_lane"],
                        "exit_road": lanes.pieces[e["exit_lane"]].road,
                        "angle_deg": round(e["angle"], 6),
                        "turn": e["turn"],
                    }
                )
    return out
