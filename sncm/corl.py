"""The CoRL2017 benchmark's rules, written once (Dosovitskiy et al. 2017, as the seed uses them):
the simulator, ``sncm-bench``, the junction test and the CARLA agent all import them from here.
"""

from __future__ import annotations

from dataclasses import dataclass

TASKS: tuple[str, ...] = ("straight", "one_turn", "navigation", "navigation_dynamic")
TASK_LABELS = {
    "straight": "T1 straight",
    "one_turn": "T2 one turn",
    "navigation": "T3 navigation",
    "navigation_dynamic": "T4 nav. dynamic",
}
TRAIN_WEATHERS: tuple[int, ...] = (
    1,
    3,
    6,
    8,
)  # CARLA ids: clear noon, wet noon, hard rain noon, clear sunset
TEST_WEATHERS: tuple[int, ...] = (4, 14)  # wet cloudy noon, soft rain sunset
TRAIN_TOWN, TEST_TOWN = "town01", "town02"
GOAL_RADIUS_M = 2.0  # [m] success: within this distance of the goal (inclusive)
TARGET_SPEED_KMH = 10.0  # the time budget: the shortest route at this speed ...
BUDGET_EXTRA_S = 10.0  # [s] ... plus this
KMH_PER_MS = 3.6


@dataclass(frozen=True)
class Condition:
    """A town and the weathers (CARLA ids) it is driven in."""

    name: str
    town: str
    weathers: tuple[int, ...]
    label: str


CONDITIONS: tuple[Condition, ...] = (
    Condition("training", TRAIN_TOWN, TRAIN_WEATHERS, "Training conditions"),
    Condition("new_weather", TRAIN_TOWN, TEST_WEATHERS, "New weather"),
    Condition("new_town", TEST_TOWN, TRAIN_WEATHERS, "New town"),
    Condition("new_town_weather", TEST_TOWN, TEST_WEATHERS, "New town & weather"),
)
CONDITION_NAMES = tuple(c.name for c in CONDITIONS)
# The same four conditions in the towns beyond the grid (curves01 trains, curves02 is held out): named
# apart so no default run changes; CoRL2017, the junction test and NoCrash take them.
NETWORK_TRAIN_TOWN, NETWORK_TEST_TOWN = "curves01", "curves02"
NETWORK_CONDITIONS: tuple[Condition, ...] = (
    Condition("curves_training", NETWORK_TRAIN_TOWN, TRAIN_WEATHERS, "Curves: training conditions"),
    Condition("curves_new_weather", NETWORK_TRAIN_TOWN, TEST_WEATHERS, "Curves: new weather"),
    Condition("curves_new_town", NETWORK_TEST_TOWN, TRAIN_WEATHERS, "Curves: new town"),
    Condition("curves_new_town_weather", NETWORK_TEST_TOWN, TEST_WEATHERS, "Curves: new town & weather"),
)
ALL_CONDITIONS = CONDITIONS + NETWORK_CONDITIONS
ALL_CONDITION_NAMES = tuple(c.name for c in ALL_CONDITIONS)


def time_budget_s(
    route_length_m: float, speed_kmh: float = TARGET_SPEED_KMH, extra_s: float = BUDGET_EXTRA_S
) -> float:
    """CoRL2017's time budget [s]: the route at 10 km/h, plus 10 s."""
    return route_length_m / (speed_kmh / KMH_PER_MS) + extra_s


def goal_reached(distance_m: float, radius_m: float = GOAL_RADIUS_M) -> bool:
    """Within the goal radius (inclusive): the one success rule."""
    return distance_m <= radius_m
