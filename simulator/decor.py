"""Roadside objects: trees and lamp poles on the sidewalks, buildings behind them.

Positions follow from the layout's ``decor`` block and its seed, so a town always has the same
objects. They are solids: the camera draws them and the ego car collides with them
("collision other" in CARLA's terms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sncm.simulator.lanes import right_of
from sncm.simulator.layout import Layout
from sncm.simulator.pedestrians import CROSSWALK_START, CROSSWALK_WIDTH
from sncm.simulator.roadmap import GRASS, RoadMap

TREE_TRUNK_RADIUS = 0.25  # [m]
TREE_CROWN_RADIUS = 1.6  # [m]
TREE_HEIGHT = (5.0, 8.0)  # [m]
POLE_RADIUS = 0.12  # [m]
POLE_HEIGHT = 6.0  # [m]
BUILDING_DEPTH = (8.0, 14.0)  # [m] back from the street
BUILDING_WIDTH = (10.0, 24.0)  # [m] along the street
BUILDING_GAP = (1.5, 6.0)  # [m]


@dataclass(frozen=True)
class Decor:
    """Arrays of static objects. Trees and poles are vertical cylinders, buildings boxes."""

    trees: np.ndarray  # (T, 2) [m]
    tree_height: np.ndarray  # (T,) [m]
    poles: np.ndarray  # (P, 2) [m]
    buildings: np.ndarray  # (B, 4) x_min, y_min, x_max, y_max [m]
    building_height: np.ndarray  # (B,) [m]
    building_colour: np.ndarray  # (B, 3) uint8

    @property
    def n_objects(self) -> int:
        return len(self.trees) + len(self.poles) + len(self.buildings)


def _kept_along(length: float, reach: float, spacing: float, rng: np.random.Generator) -> np.ndarray:
    """Jittered distances along a road, clear of the junction areas and crosswalks at both ends."""
    clear = reach + CROSSWALK_START + CROSSWALK_WIDTH + 1.0
    s = np.arange(clear, length - clear, spacing) + rng.uniform(-0.25, 0.25) * spacing
    return s[(s > clear) & (s < length - clear)]


def _street_objects(layout: Layout, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    trees, poles = [], []
    reach, half = layout.junction_reach, layout.half_road
    for a, b in layout.roads:
        pa, pb = layout.nodes[a], layout.nodes[b]
        length = float(np.linalg.norm(pb - pa))
        d = (pb - pa) / length
        for side in (1.0, -1.0):
            r = side * right_of(d)
            for s in _kept_along(length, reach, layout.decor.tree_spacing, rng):
                trees.append(pa + s * d + (half + 0.8) * r)
            for s in _kept_along(length, reach, layout.decor.pole_spacing, rng) + 3.0:
                poles.append(pa + s * d + (half + 0.35) * r)
    return np.array(trees).reshape(-1, 2), np.array(poles).reshape(-1, 2)


def _buildings(
    layout: Layout, roadmap: RoadMap, rng: np.random.Generator
) -> list[tuple[np.ndarray, float, int]]:
    out: list[tuple[np.ndarray, float, int]] = []
    dec = layout.decor
    front = layout.half_road + layout.sidewalk_width + dec.building_setback
    for a, b in layout.roads:
        pa, pb = layout.nodes[a], layout.nodes[b]
        length = float(np.linalg.norm(pb - pa))
        d = (pb - pa) / length
        for side in (1.0, -1.0):
            r = side * right_of(d)
            s = front + BUILDING_DEPTH[1]
            while True:
                width = rng.uniform(*BUILDING_WIDTH)
                depth = rng.uniform(*BUILDING_DEPTH)
                if s + width > length - front - BUILDING_DEPTH[1]:
                    break
                corners = np.array([pa + s * d + front * r, pa + (s + width) * d + (front + depth) * r])
                box = np.concatenate([corners.min(axis=0), corners.max(axis=0)])
                if _free(box, roadmap, out):
                    out.append(
                        (box, rng.uniform(*dec.building_height), int(rng.integers(len(dec.building_palette))))
                    )
                s += width + rng.uniform(*BUILDING_GAP)
    return out


def _free(box: np.ndarray, roadmap: RoadMap, placed: list[tuple[np.ndarray, float, int]]) -> bool:
    xs = np.linspace(box[0], box[2], 6)
    ys = np.linspace(box[1], box[3], 6)
    gx, gy = np.meshgrid(xs, ys)
    if np.any(roadmap.label_at(gx.ravel(), gy.ravel()) != GRASS):
        return False
    return all(
        box[0] > o[2] + 1 or box[2] < o[0] - 1 or box[1] > o[3] + 1 or box[3] < o[1] - 1 for o, _, _ in placed
    )


def build_decor(layout: Layout, roadmap: RoadMap) -> Decor:
    """The town's roadside objects, placed from ``layout.decor.seed``."""
    rng = np.random.default_rng(layout.decor.seed)
    trees, poles = _street_objects(layout, rng)
    bld = _buildings(layout, roadmap, rng) if layout.decor.buildings else []
    trees = trees if layout.decor.trees else trees[:0]
    poles = poles if layout.decor.poles else poles[:0]
    palette = np.array(layout.decor.building_palette, dtype=np.uint8)
    return Decor(
        trees=trees,
        tree_height=rng.uniform(*TREE_HEIGHT, len(trees)),
        poles=poles,
        buildings=np.array([b for b, _, _ in bld]).reshape(-1, 4),
        building_height=np.array([h for _, h, _ in bld]),
        building_colour=palette[[c for _, _, c in bld]].reshape(-1, 3),
    )
