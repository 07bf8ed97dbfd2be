"""The CoRL2017 protocol on the embedded simulator: tasks, conditions and the fixed episode sets.

Tasks (Dosovitskiy et al., CoRL 2017; the seed's Table 3 calls them T1..T4), as the simulator's
``sncm.simulator.routes.TASKS`` defines their routes:

- ``straight``: no turn (straight through junctions is allowed), 50-250 m;
- ``one_turn``: exactly one left or right turn (a corner counts), 60-300 m;
- ``navigation``: at least two turns and 150 m;
- ``navigation_dynamic``: the ``navigation`` start/goal pairs with traffic (CoRL2017: 20 cars and
  50 pedestrians in Town01, 15 and 50 in Town02).

Conditions: ``training`` (town01, weathers 1, 3, 6, 8), ``new_weather`` (town01, 4, 14),
``new_town`` (town02, 1, 3, 6, 8), ``new_town_weather`` (town02, 4, 14).

As in CARLA's benchmark, the start/goal pairs depend only on (town, task, seed), so every weather
and every policy meets the same routes; each episode's traffic seed depends on (town, task,
index, seed) and not on the weather, so two weathers differ in what the camera sees and nothing
else. Success: within 2 m of the goal before the time budget, the shortest route at 10 km/h
plus 10 s. Collisions do not end an episode unless ``nocrash`` is set.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from dataclasses import asdict, dataclass

from sncm.corl import (  # noqa: F401 (re-exported: the protocol's public names)
    ALL_CONDITION_NAMES,
    ALL_CONDITIONS,
    BUDGET_EXTRA_S,
    CONDITION_NAMES,
    CONDITIONS,
    GOAL_RADIUS_M,
    TARGET_SPEED_KMH,
    TASK_LABELS,
    TASKS,
    Condition,
    time_budget_s,
)
from sncm.simulator.collect import DEFAULT_TRAFFIC
from sncm.simulator.routes import TASKS as ROUTE_TASKS
from sncm.simulator.routes import EpisodeRoute, episode_routes
from sncm.simulator.town import Town, load_town

DEFAULT_EPISODES = 25  # per task and weather
TRAFFIC = DEFAULT_TRAFFIC  # (vehicles, pedestrians) in navigation_dynamic, per town


_BY_NAME = {c.name: c for c in ALL_CONDITIONS}


def condition(name: str) -> Condition:
    if name not in _BY_NAME:
        raise ValueError(f"unknown condition {name!r}: expected one of {', '.join(ALL_CONDITION_NAMES)}")
    return _BY_NAME[name]


def route_task(task: str) -> str:
    """The simulator's route task behind a benchmark task (T4 drives T3's routes)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}: expected one of {', '.join(TASKS)}")
    return "navigation" if task == "navigation_dynamic" else task


def task_accepts(task: str, n_turns: int, length_m: float) -> bool:
    """Whether a route of ``n_turns`` turns and ``length_m`` metres fits ``task``."""
    spec = ROUTE_TASKS[route_task(task)]
    return spec.min_turns <= n_turns <= spec.max_turns and spec.min_length <= length_m <= spec.max_length


def _stable(*parts: object) -> int:
    """A seed component that is the same in every process and Python (unlike ``hash``)."""
    return zlib.crc32("/".join(str(p) for p in parts).encode())


def pose_pairs(town: Town, task: str, n: int, seed: int) -> list[EpisodeRoute]:
    """``n`` start/goal pairs for ``task``: the simulator's ``episode_routes``, deterministic in
    (town, task, seed), in the order drawn (so ``--episodes`` takes a prefix of the same list)."""
    return episode_routes(town, route_task(task), n, seed=seed)


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: everything the harness needs to replay it exactly."""

    id: str
    condition: str
    task: str
    town: str
    weather: int
    index: int
    start: int  # index into town.spawn_points()
    goal: int
    seed: int  # the world's seed (traffic, pedestrians)
    n_vehicles: int
    n_pedestrians: int
    route_length_m: float
    n_turns: int
    time_budget_s: float
    # the ego and its control rate when not the world's default (the car at 10 Hz): a van driven at
    # 20 Hz with uneven steps is another episode (None in every grid spec, whose fingerprints stay)
    vehicle: str | None = None
    dt: float | None = None
    dt_jitter: float | None = None

    def fingerprint(self) -> str:
        """A short hash of the spec: a resumed results file must hold the same episodes."""
        doc = {k: v for k, v in asdict(self).items() if v is not None}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        return asdict(self)


def episode_id(cond: str, task: str, weather: int, index: int) -> str:
    return f"{cond}/{task}/w{weather:02d}/e{index:03d}"


@dataclass(frozen=True)
class Protocol:
    """Which part of the benchmark to run. ``episodes`` per task and weather."""

    tasks: tuple[str, ...] = TASKS
    conditions: tuple[str, ...] = CONDITION_NAMES
    episodes: int = DEFAULT_EPISODES
    seed: int = 0
    # Kept so results stored before ``sncm-bench nocrash`` existed still load and rebuild; the CLI no
    # longer sets them (NoCrash is its own protocol, ``sncm.evaluation.nocrash``).
    nocrash: bool = False  # end an episode at its first collision
    traffic_scale: float = 1.0  # multiplies the CoRL2017 traffic counts of navigation_dynamic

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(self.tasks))
        object.__setattr__(self, "conditions", tuple(self.conditions))
        for t in self.tasks:
            if t not in TASKS:
                raise ValueError(f"unknown task {t!r}: expected some of {', '.join(TASKS)}")
        for c in self.conditions:
            condition(c)
        if not self.tasks or not self.conditions:
            raise ValueError("the protocol needs at least one task and one condition")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1 per task and weather, got {self.episodes}")
        if self.seed < 0 or self.traffic_scale < 0:
            raise ValueError(f"seed and traffic_scale must be >= 0, got {self.seed}, {self.traffic_scale}")

    def to_dict(self) -> dict:
        return {**asdict(self), "tasks": list(self.tasks), "conditions": list(self.conditions)}


def build_episodes(protocol: Protocol) -> list[EpisodeSpec]:
    """Every episode of ``protocol``, in the order condition, task, weather, index."""
    pairs: dict[tuple[str, str], list[EpisodeRoute]] = {}
    out = []
    for cname in protocol.conditions:
        cond = condition(cname)
        town = load_town(cond.town)
        for task in protocol.tasks:
            key = (cond.town, route_task(task))
            if key not in pairs:
                pairs[key] = pose_pairs(town, task, protocol.episodes, protocol.seed)
            cars, peds = TRAFFIC.get(cond.town, TRAFFIC["town01"]) if task == "navigation_dynamic" else (0, 0)
            cars, peds = round(cars * protocol.traffic_scale), round(peds * protocol.traffic_scale)
            for weather in cond.weathers:
                for i, r in enumerate(pairs[key]):
                    out.append(
                        EpisodeSpec(
                            id=episode_id(cname, task, weather, i),
                            condition=cname,
                            task=task,
                            town=cond.town,
                            weather=weather,
                            index=i,
                            start=r.start_index,
                            goal=r.goal_index,
                            seed=_stable(protocol.seed, cond.town, task, i) % (2**31),
                            n_vehicles=cars,
                            n_pedestrians=peds,
                            route_length_m=round(r.length, 3),
                            n_turns=r.n_turns,
                            time_budget_s=round(time_budget_s(r.length), 3),
                        )
                    )
    return out
