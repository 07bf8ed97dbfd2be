"""A loaded town: layout, lane graph, surface map, walking network and roadside objects."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

from sncm.simulator.decor import Decor, build_decor
from sncm.simulator.lanes import LaneGraph, LanePose
from sncm.simulator.layout import Layout, available_towns, layout_from_dict, load_layout
from sncm.simulator.pedestrians import WalkGraph
from sncm.simulator.roadmap import RoadMap

__all__ = ["Town", "available_towns", "load_town", "town_from_dict"]


@dataclass(frozen=True)
class Town:
    """Everything the simulation core needs to know about a town (nothing about drawing it)."""

    layout: Layout
    lanes: LaneGraph
    roadmap: RoadMap
    walk: WalkGraph
    decor: Decor

    @property
    def name(self) -> str:
        return self.layout.name

    def spawn_points(self, spacing: float = 10.0) -> list[LanePose]:
        """Start/goal candidates: poses on lane centre lines every ``spacing`` m, away from junctions."""
        return self.lanes.spawn_points(spacing)


def _assemble(layout: Layout) -> Town:
    if getattr(layout, "paths", None):  # a network town (sncm.simulator.network)
        from sncm.simulator.network_lanes import NetworkLaneGraph
        from sncm.simulator.network_surface import NetworkRoadMap, network_decor, network_walk

        lanes = NetworkLaneGraph(layout)
        roadmap = NetworkRoadMap(layout, lanes)
        return Town(layout, lanes, roadmap, network_walk(layout, lanes), network_decor(layout, roadmap))
    roadmap = RoadMap(layout)
    return Town(layout, LaneGraph(layout), roadmap, WalkGraph(layout), build_decor(layout, roadmap))


@functools.lru_cache(maxsize=8)
def _load_cached(key: str) -> Town:
    return _assemble(load_layout(key))


def load_town(town: str | Path | Town) -> Town:
    """A town by shipped name (``"town01"``, ``"town02"``, ``"curves01"``, ``"curves02"``) or JSON path; cached per process."""
    if isinstance(town, Town):
        return town
    key = str(Path(town).resolve()) if str(town).endswith(".json") else str(town)
    return _load_cached(key)


def town_from_dict(raw: dict, where: str = "layout") -> Town:
    """A town from an in-memory layout (for tests and hand-made networks); not cached."""
    return _assemble(layout_from_dict(raw, where))
