"""The junction test: command following measured at every junction approach of a town.

``sncm-bench junctions`` (module ``sncm.clients.junction_cli``) drives *probes*: for every junction
approach (each T from its stem and from each side, each X from each arm, each corner from both
roads), the car starts on its lane ``APPROACH_M`` before the junction at the speed the expert would
have there, is given each command the junction allows (left / right / straight; ``follow_lane`` at a
corner, where the road just bends) through the route's goal, and drives until it is ``EXIT_M`` past
the junction area, collides before leaving it, or runs out of its time budget. No traffic: the
probe isolates the one decision the command is about.

Scoring, per probe (``outcome``):

- ``followed``: the exit taken is the commanded one (at a corner: the only way on, on the road);
- ``wrong_exit``: another arm (the confusion table says which);
- ``off_road``: the car left the junction area onto sidewalk or grass, was off the road ``EXIT_M``
  later, or cut the corner over the kerb without entering the junction area at all (not counted
  as any arm: straight over the kerb at a T stem is not "right");
- ``no_exit``: it never left the junction area (stall, collision or time-out inside it), or never
  reached it and stayed on the road (a stall before it).

``lane_kept`` is True when the probe had no off-road and no opposite-lane infraction. The exit
rule is the simulator's ``JunctionTracker`` rule, so the CoRL benchmark's mismatch figure and this
test decide exits the same way.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import zlib
from dataclasses import asdict, dataclass

import numpy as np

from sncm.commands import Command
from sncm.corl import time_budget_s
from sncm.evaluation.harness import Scene
from sncm.evaluation.protocol import ALL_CONDITION_NAMES, CONDITIONS, condition
from sncm.evaluation.records import ProbeRecord
from sncm.simulator.approaches import junction_approaches
from sncm.simulator.expert import ExpertConfig, speed_profile
from sncm.simulator.lanes import SPAWN_MARGIN_START, Turn
from sncm.simulator.planner import plan_route
from sncm.simulator.roadmap import SIDEWALK
from sncm.simulator.town import Town, load_town
from sncm.simulator.world import StepInfo
from sncm.stats import wilson

APPROACH_M = 40.0  # [m] start this far before the junction area (along the lane)
EXIT_M = 25.0  # [m] a probe ends this far past the junction area
GOAL_PAST_M = 30.0  # [m] the route's goal on the exit lane (beyond EXIT_M, so it never ends a probe early)
KINDS = ("X", "T_stem", "T_side", "corner")  # the grid towns'
NETWORK_KINDS = ("Y", "5-way", "roundabout")  # the network towns add these (their T and X as the grid's)
ALL_KINDS = KINDS + NETWORK_KINDS
KIND_LABELS = {
    "X": "X junction",
    "T_stem": "T from its stem",
    "T_side": "T from a side",
    "corner": "corner (bend)",
    "Y": "Y junction",
    "5-way": "five-way",
    "roundabout": "roundabout",
}
# |heading change| from the entry lane to the exit lane [deg]; 35 is CARLA's straight/turn threshold
ANGLE_BUCKETS = (
    (0.0, 35.0, "<35°"),
    (35.0, 60.0, "35–60°"),
    (60.0, 120.0, "60–120°"),
    (120.0, 180.01, "≥120°"),
)
OUTCOMES = ("followed", "wrong_exit", "off_road", "no_exit")
EXIT_COLUMNS = ("left", "right", "straight", "u_turn", "off_road", "no_exit")
PROBE_COMMANDS = ("left", "right", "straight", "follow_lane")
DEFAULT_CONDITIONS = tuple(c.name for c in CONDITIONS)


def _compass(d: np.ndarray) -> str:
    """Where a unit direction points: north, south, east or west (roads are axis-aligned)."""
    if abs(d[0]) > abs(d[1]):
        return "east" if d[0] > 0 else "west"
    return "north" if d[1] > 0 else "south"


@dataclass(frozen=True)
class JunctionProbe:
    """One junction approach with one command, in one weather: everything needed to replay it."""

    id: str
    condition: str
    town: str
    weather: int
    node: int
    node_name: str
    kind: str  # one of KINDS
    approach: str  # the arm the car comes from: north, south, east, west (grid); r<road> (network towns)
    command: str  # left, right, straight, follow_lane
    expected_exit: str  # the exit the command names (at a corner: the bend's turn)
    start_piece: int
    start_s: float
    goal_piece: int
    goal_s: float
    start_speed: float  # [m/s]
    seed: int
    time_budget_s: float
    # network towns only (None in the grid, whose probes keep their fingerprints): the heading change
    # [deg, > 0 left] from the entry lane to the exit lane, and the roads in and out
    angle_deg: float | None = None
    exit_road: int | None = None
    # the ego and its control rate when not the default car at 10 Hz (as EpisodeSpec's)
    vehicle: str | None = None
    dt: float | None = None
    dt_jitter: float | None = None

    def fingerprint(self) -> str:
        doc = {k: v for k, v in asdict(self).items() if v is not None}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        return asdict(self)


def approaches(town: Town) -> list[dict]:
    """Every (junction, approach lane, connector) of a town, with its kind and the exit it makes."""
    lay, lanes = town.layout, town.lanes
    out = []
    for n in range(len(lay.nodes)):
        degree = lay.degree(n)
        if degree < 2:
            continue
        for r_in, a_in in lay.arms(n):
            a, b = lay.roads[r_in]
            lane = lanes.lane_of[(r_in, b if a == n else a)]  # the lane driving towards n
            connectors = lanes.successors[lane]
            turns = {lanes.pieces[c].turn for c in connectors}
            if degree == 2:
                kind = "corner"
            elif degree == 4:
                kind = "X"
            else:
                kind = "T_side" if Turn.STRAIGHT in turns else "T_stem"
            for c in connectors:
                out.append(
                    {
                        "node": n,
                        "node_name": lay.node_names[n],
                        "kind": kind,
                        "approach": _compass(a_in),
                        "lane": lane,
                        "connector": c,
                        "exit_lane": lanes.successors[c][0],
                        "turn": lanes.pieces[c].turn,
                    }
                )
    return out


def _stable(*parts: object) -> int:
    return zlib.crc32("/".join(str(p) for p in parts).encode()) % (2**31)


def _network_approaches(town: Town) -> list[dict]:
    """The network towns' ways through each junction (``junction_approaches``) as ``approaches`` rows:
    a T's kind from its stem or a side as in the grid, the arm named by its road."""
    rows = junction_approaches(town)
    through = {(o["node"], o["lane"]) for o in rows if o["turn"] is Turn.STRAIGHT}
    out = []
    for ap in rows:
        kind = ap["kind"]
        if kind == "T":
            kind = "T_side" if (ap["node"], ap["lane"]) in through else "T_stem"
        out.append({**ap, "kind": kind, "approach": f"r{ap['approach_road']}"})
    return out


def _angle_bucket(angle: float) -> str:
    return next(label for lo, hi, label in ANGLE_BUCKETS if lo <= abs(angle) < hi)


def town_probes(town_name: str, weathers: tuple[int, ...], condition_name: str) -> list[JunctionProbe]:
    town = load_town(town_name)
    lanes = town.lanes
    network = hasattr(lanes, "exits")
    cruise = ExpertConfig()
    out = []
    for ap in _network_approaches(town) if network else approaches(town):
        lane, exit_lane = lanes.pieces[ap["lane"]], lanes.pieces[ap["exit_lane"]]
        start_s = max(lane.length - APPROACH_M, min(SPAWN_MARGIN_START, lane.length / 2))
        goal_s = min(GOAL_PAST_M, exit_lane.length)
        start, goal = lanes.lane_pose(lane.index, start_s), lanes.lane_pose(exit_lane.index, goal_s)
        route = plan_route(lanes, start, goal)
        speed = float(speed_profile(route, cruise)[0])
        length = route.length
        budget = round(time_budget_s(length), 3)
        turn: Turn = ap["turn"]
        command = "follow_lane" if ap["kind"] == "corner" else turn.command.label
        arm = f"from_{ap['approach']}" + (f"/to_r{ap['exit_road']}" if network else "")
        for w in weathers:
            pid = f"{condition_name}/{town_name}/w{w:02d}/{ap['node_name']}/{arm}/{command}"
            out.append(
                JunctionProbe(
                    id=pid,
                    condition=condition_name,
                    town=town_name,
                    weather=w,
                    node=ap["node"],
                    node_name=ap["node_name"],
                    kind=ap["kind"],
                    approach=ap["approach"],
                    command=command,
                    expected_exit=turn.value,
                    start_piece=lane.index,
                    start_s=round(start.s, 6),
                    goal_piece=exit_lane.index,
                    goal_s=round(goal.s, 6),
                    start_speed=round(speed, 4),
                    seed=_stable(town_name, ap["node_name"], ap["approach"], command)
                    if not network
                    else _stable(town_name, ap["node_name"], arm, command),
                    time_budget_s=budget,
                    angle_deg=round(float(ap["angle_deg"]), 3) if network else None,
                    exit_road=int(ap["exit_road"]) if network else None,
                )
            )
    return out


def build_probes(
    conditions: tuple[str, ...] = DEFAULT_CONDITIONS,
    weathers: tuple[int, ...] | None = None,
    kinds: tuple[str, ...] = ALL_KINDS,
) -> list[JunctionProbe]:
    """Every probe of the conditions (their towns and weathers; ``weathers`` narrows them)."""
    out = []
    for name in conditions:
        cond = condition(name)
        ws = tuple(w for w in cond.weathers if weathers is None or w in weathers)
        if ws:
            out += [p for p in town_probes(cond.town, ws, name) if p.kind in kinds]
    return out


# -- driving one probe -------------------------------------------------------------------------
def _last_event(info: StepInfo, node: int):
    for e in reversed(info.junctions):
        if e.node == node:
            return e
    return None


def _exit_and_outcome(sim, info: StepInfo, event, entered: bool, expected: str) -> tuple[str, str]:
    """The exit the car took (a ``Turn`` value) and the probe's outcome: followed, wrong_exit,
    off_road or no_exit."""
    x, y = info.position
    on_road_at_end = int(sim.town.roadmap.label_at(np.array([x]), np.array([y]))[0]) > SIDEWALK
    off_road_before = int(info.infractions.get("off_road", 0)) > 0
    if event is None:
        # never entered and off the road on the way: a corner cut over the kerb, not a stall
        exit_taken = Turn.OFF_ROAD.value if (not entered and off_road_before) else Turn.NO_EXIT.value
    elif event.exit is Turn.OFF_ROAD or not on_road_at_end:
        exit_taken = Turn.OFF_ROAD.value
    else:
        exit_taken = event.exit.value
    if exit_taken == Turn.NO_EXIT.value:
        return exit_taken, "no_exit"
    if exit_taken == Turn.OFF_ROAD.value:
        return exit_taken, "off_road"
    return exit_taken, "followed" if exit_taken == expected else "wrong_exit"


def run_probe(probe: JunctionProbe, driver, scene: Scene, *, nocrash: bool = False) -> ProbeRecord:
    """Drive one probe with ``driver`` (a harness ``Driver``); returns its record.

    ``nocrash`` is accepted for the runner's interface; a collision before the exit always ends a probe."""
    t0 = time.perf_counter()
    sim = scene.simulator(probe.town, probe.vehicle, probe.dt, probe.dt_jitter)
    lanes = sim.town.lanes
    obs = sim.reset(
        seed=probe.seed,
        start=lanes.lane_pose(probe.start_piece, probe.start_s),
        goal=lanes.lane_pose(probe.goal_piece, probe.goal_s),
        weather=probe.weather,
    )
    world = sim.world
    world.ego.speed = probe.start_speed
    obs = obs._replace(speed=world.ego.speed)
    driver.begin(sim)
    commands_seen: set[str] = set()
    max_steps = int(math.ceil(probe.time_budget_s / world.cfg.dt))
    event, exit_distance, ended, entered = None, None, "timeout", False
    roadmap = sim.town.roadmap
    bypass_m = (
        float(world.route.length) + 10.0
    )  # further than this without a passage: it went round the junction
    for _ in range(max_steps):
        if driver.needs_frames:
            obs = obs._replace(frame=sim.render())
        commands_seen.add(Command(obs.command).label)
        obs = sim.step(driver.control(obs))
        info = obs.info
        if event is None:
            entered = entered or roadmap.junction_at(world.ego.x, world.ego.y) == probe.node
            event = _last_event(info, probe.node)
            if event is not None:
                exit_distance = float(info.distance_travelled)
            elif info.collided:
                ended = "collision"
                break
            elif not entered and float(info.distance_travelled) > bypass_m:
                ended = "bypassed"
                break
        if event is not None and float(info.distance_travelled) - exit_distance >= EXIT_M:
            ended = "past_exit"
            break
    info = obs.info
    expected = probe.expected_exit
    exit_taken, outcome = _exit_and_outcome(sim, info, event, entered, expected)
    inf = info.infractions
    return ProbeRecord(
        id=probe.id,
        fingerprint=probe.fingerprint(),
        policy=driver.name,
        condition=probe.condition,
        town=probe.town,
        weather=probe.weather,
        node=probe.node_name,
        kind=probe.kind,
        approach=probe.approach,
        command=probe.command,
        expected_exit=expected,
        exit=exit_taken,
        outcome=outcome,
        followed=outcome == "followed",
        lane_kept=int(inf.get("off_road", 0)) == 0 and int(inf.get("opposite_lane", 0)) == 0,
        ended=ended,
        entered_junction=entered or event is not None,
        infractions={k: int(v) for k, v in inf.items()},
        commands_given=sorted(commands_seen),
        collisions={k: int(v) for k, v in info.collisions.items()},
        time_s=round(float(info.time), 3),
        steps=int(info.step),
        wall_s=round(time.perf_counter() - t0, 3),
        seed=probe.seed,
        start=[probe.start_piece, probe.start_s],
        goal=[probe.goal_piece, probe.goal_s],
        angle_deg=probe.angle_deg,
    )


# -- metrics -------------------------------------------------------------------------------------
def group_metrics(records: list[dict]) -> dict:
    n = len(records)
    k = sum(bool(r["followed"]) for r in records)
    outcomes = {o: sum(r["outcome"] == o for r in records) for o in OUTCOMES}
    return {
        "probes": n,
        "followed": k,
        "follow_rate": k / n if n else None,
        "follow_ci95": wilson(k, n),
        "outcomes": outcomes,
        "lane_kept_rate": sum(bool(r["lane_kept"]) for r in records) / n if n else None,
    }


def confusion(records: list[dict]) -> dict[str, dict[str, int]]:
    table = {c: dict.fromkeys(EXIT_COLUMNS, 0) for c in PROBE_COMMANDS}
    for r in records:
        table[r["command"]][r["exit"]] += 1
    return {c: row for c, row in table.items() if sum(row.values())}


def by_angle(records: list[dict]) -> dict:
    """Following per command and |turn angle| bucket (``ANGLE_BUCKETS``), roundabouts apart (their
    exits are under ``roundabout/<command>``): the network towns' probes carry ``angle_deg``."""
    out = {}
    for c in PROBE_COMMANDS:
        for ring in (False, True):
            for _lo, _hi, label in ANGLE_BUCKETS:
                g = [
                    r
                    for r in records
                    if r["command"] == c
                    and r.get("angle_deg") is not None
                    and (r["kind"] == "roundabout") == ring
                    and _angle_bucket(r["angle_deg"]) == label
                ]
                if g:
                    out[f"{'roundabout/' if ring else ''}{c}/{label}"] = group_metrics(g)
    return out


def summarise_probes(records: list[dict]) -> dict:
    """Overall, per command, per kind, per command x kind, per condition (each with the same metrics);
    records in id order, so any order of the same records gives the same summary."""
    records = sorted(records, key=lambda r: r["id"])
    conds = [c for c in ALL_CONDITION_NAMES if any(r["condition"] == c for r in records)]

    def block(rs: list[dict]) -> dict:
        return {
            "overall": group_metrics(rs),
            "turns": group_metrics([r for r in rs if r["command"] != "follow_lane"]),
            "by_command": {
                c: group_metrics(g) for c in PROBE_COMMANDS if (g := [r for r in rs if r["command"] == c])
            },
            "by_kind": {k: group_metrics(g) for k in ALL_KINDS if (g := [r for r in rs if r["kind"] == k])},
            "by_command_kind": {
                f"{c}/{k}": group_metrics(g)
                for c in PROBE_COMMANDS
                for k in ALL_KINDS
                if (g := [r for r in rs if r["command"] == c and r["kind"] == k])
            },
            "confusion": confusion(rs),
            **({"by_command_angle": by_angle(rs)} if any(r.get("angle_deg") is not None for r in rs) else {}),
        }

    return {
        "all": block(records),
        "by_condition": {c: block([r for r in records if r["condition"] == c]) for c in conds},
    }
