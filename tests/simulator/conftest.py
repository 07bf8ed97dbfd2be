"""Hand-made layouts and shared towns for the simulator tests."""

from __future__ import annotations

import pytest

from sncm.simulator.town import town_from_dict


def theta_layout(**decor) -> dict:
    """A 200 m x 80 m rectangle split by one north-south road: T junctions B (south) and E (north),
    corners A, C, D, F.

        D(0,80) ---- E(100,80) ---- F(200,80)
        |            |              |
        A(0,0)  ---- B(100,0)  ---- C(200,0)
    """
    return {
        "name": "theta",
        "nodes": {"A": [0, 0], "B": [100, 0], "C": [200, 0], "D": [0, 80], "E": [100, 80], "F": [200, 80]},
        "roads": [["A", "B"], ["B", "C"], ["D", "E"], ["E", "F"], ["A", "D"], ["B", "E"], ["C", "F"]],
        "decor": {"seed": 1, **decor},
    }


def grid_layout(**decor) -> dict:
    """A 3 x 3 grid, 100 m blocks: an X junction at B1 (100, 100)."""
    cols = "ABC"
    nodes = {f"{c}{j}": [100 * i, 100 * j] for i, c in enumerate(cols) for j in range(3)}
    roads = [[f"{cols[i]}{j}", f"{cols[i + 1]}{j}"] for j in range(3) for i in range(2)]
    roads += [[f"{c}{j}", f"{c}{j + 1}"] for c in cols for j in range(2)]
    return {"name": "grid", "nodes": nodes, "roads": roads, "decor": {"seed": 2, **decor}}


BARE = {"trees": False, "poles": False, "buildings": False}


@pytest.fixture(scope="session")
def theta():
    return town_from_dict(theta_layout())


@pytest.fixture(scope="session")
def bare_theta():
    """The theta town with nothing standing by the roads (clean camera tests)."""
    return town_from_dict(theta_layout(**BARE))


@pytest.fixture(scope="session")
def grid():
    return town_from_dict(grid_layout())
