"""One benchmark episode: set up the world, let a driver drive it, score it by the protocol.

A ``Driver`` sees what a policy would see (the simulator's ``Observation``: the camera frame when
it asks for one, the speed [m/s], the command) and returns a ``Control``; the harness steps the
``sncm.simulator.Simulator`` at 10 Hz until the car is within 2 m of the goal (success), the
time budget has passed, or, in NoCrash mode, it collides. The expert is a driver too (it reads the world's privileged state and needs no frames), so the
upper reference runs through the same loop as every served policy.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Protocol

import numpy as np

from sncm.clients.agent import DrivingAgent
from sncm.corl import goal_reached
from sncm.evaluation.protocol import EpisodeSpec
from sncm.evaluation.records import EpisodeRecord
from sncm.simulator.kinematics import Control
from sncm.simulator.simulator import Observation, Simulator
from sncm.simulator.town import Town
from sncm.simulator.world import StepInfo, WorldConfig

GOAL, TIMEOUT, COLLISION = "goal", "timeout", "collision"


class Driver(Protocol):
    """Drives one episode at a time; gets the simulator's ``Observation`` each step."""

    name: str
    needs_frames: bool  # False: the harness does not render (the expert reads the world itself)

    def begin(self, sim: Simulator) -> None: ...

    def control(self, obs: Observation) -> Control: ...


class ExpertDriver:
    """The simulator's privileged expert (pure pursuit, speed plan, obstacle stops)."""

    name = "expert"
    needs_frames = False

    def __init__(self) -> None:
        self._expert = None

    def begin(self, sim: Simulator) -> None:
        self._expert = sim.expert()

    def control(self, obs: Observation) -> Control:
        return self._expert(obs)


class AgentDriver:
    """A ``DrivingAgent`` (a policy, e.g. over ``/act``, plus CIL's post-processing)."""

    needs_frames = True

    def __init__(self, agent: DrivingAgent, name: str = "policy") -> None:
        self.agent = agent
        self.name = name

    def begin(self, sim: Simulator) -> None:
        pass

    def control(self, obs: Observation) -> Control:
        a = self.agent.act(obs.frame, obs.speed, obs.command)
        return Control(a.steer, a.throttle, a.brake)


class Scene:
    """One ``Simulator`` per town, built once per process and reused across episodes and weathers.

    They are built with ``render=False``: frames are drawn (``Simulator.render``) only for
    drivers that need them, so the expert runs at the simulation core's speed.
    """

    def __init__(self, towns: dict[str, Town] | None = None, world_config: WorldConfig | None = None) -> None:
        self._towns = dict(towns or {})
        self._sims: dict[str, Simulator] = {}
        self.world_config = world_config

    def simulator(
        self, town: str, vehicle: str | None = None, dt: float | None = None, dt_jitter: float | None = None
    ) -> Simulator:
        """The town's simulator; ``vehicle`` / ``dt`` / ``dt_jitter`` (an episode's or probe's own,
        None = the world config's) give one of its own."""
        key = (town, vehicle, dt, dt_jitter)
        if key not in self._sims:
            world = self.world_config
            changes = {
                k: v for k, v in (("vehicle", vehicle), ("dt", dt), ("dt_jitter", dt_jitter)) if v is not None
            }
            if changes:
                world = dataclasses.replace(world or WorldConfig(), **changes)
            self._sims[key] = Simulator(self._towns.get(town) or town, render=False, world=world)
        return self._sims[key]


def _world_of(spec) -> tuple:
    """(town, vehicle, dt, dt_jitter) of an episode or probe spec (specs without these: the defaults)."""
    return (
        spec.town,
        getattr(spec, "vehicle", None),
        getattr(spec, "dt", None),
        getattr(spec, "dt_jitter", None),
    )


def completion(route_remaining_m: float, route_length_m: float, success: bool) -> float:
    """Share of the route done: 1 on success, else 1 - remaining / initial, clipped to [0, 1]."""
    if success:
        return 1.0
    if route_length_m <= 0:
        return 0.0
    return float(np.clip(1.0 - route_remaining_m / route_length_m, 0.0, 1.0))


def run_episode(
    spec: EpisodeSpec,
    driver: Driver,
    scene: Scene,
    *,
    nocrash: bool = False,
    thresholds: dict[str, float] | None = None,
) -> EpisodeRecord:
    """Drive one episode and return its record (what the results file stores).

    ``nocrash``: a collision ends the episode as a failure -- any new contact, or with
    ``thresholds`` ({kind: intensity [kg m/s]}) only a step whose collision intensity of a kind rose
    by more than that kind's bound (NoCrash's rule, ``sncm.evaluation.nocrash``). The record's
    ``impact`` then names the kind, the ego's speed just before the impact [m/s] and the intensity."""
    t0 = time.perf_counter()
    sim = scene.simulator(*_world_of(spec))
    obs = sim.reset(
        seed=spec.seed,
        start=spec.start,
        goal=spec.goal,
        n_vehicles=spec.n_vehicles,
        n_pedestrians=spec.n_pedestrians,
        weather=spec.weather,
    )
    planned = sum(j.at_junction for j in sim.world.route.junctions)  # T/X junctions of the planned route
    driver.begin(sim)
    max_steps = int(np.ceil(spec.time_budget_s / sim.world.cfg.dt))
    ended, impact = TIMEOUT, None
    for _ in range(max_steps):
        if goal_reached(obs.info.distance_to_goal):
            ended = GOAL
            break
        if driver.needs_frames:
            obs = obs._replace(frame=sim.render())
        before = obs
        obs = sim.step(driver.control(obs))
        if nocrash and obs.info.collided:
            impact = collision_impact(before, obs, thresholds)
            if impact is not None:
                ended = COLLISION
                break
    else:
        if goal_reached(obs.info.distance_to_goal):  # reached on the very last step within the budget
            ended = GOAL
    pending = sim.world.junctions.pending(
        sim.world.time
    )  # ended inside a junction area: a passage with no exit
    return episode_record(
        spec,
        driver.name,
        obs.info,
        ended,
        time.perf_counter() - t0,
        planned_junctions=planned,
        pending=pending,
        impact=impact,
    )


def collision_impact(before, after, thresholds: dict[str, float] | None = None) -> dict | None:
    """The collision of the step from observation ``before`` to ``after``, if it counts: the kind
    whose intensity rose most, the ego's speed before the step [m/s] and that rise [kg m/s]. With
    ``thresholds``, only a rise above its kind's bound counts (None otherwise)."""
    rise = {
        k: float(after.info.collision_intensity[k]) - float(before.info.collision_intensity.get(k, 0.0))
        for k in after.info.collision_intensity
    }
    if thresholds is None:  # any new contact counts
        if not after.info.collided:
            return None
        over = rise
    else:
        over = {k: v for k, v in rise.items() if v > thresholds.get(k, float("inf"))}
        if not over:
            return None
    kind = max(over, key=over.get)
    return {"kind": kind, "speed_ms": round(float(before.speed), 3), "intensity": round(over[kind], 1)}


def episode_record(
    spec: EpisodeSpec,
    policy: str,
    info: StepInfo,
    ended: str,
    wall_s: float,
    *,
    planned_junctions: int | None = None,
    pending=None,
    impact: dict | None = None,
) -> EpisodeRecord:
    """The stored result of one finished episode.

    ``junctions`` lists every passage (an episode that ends inside a junction area adds one with exit
    ``no_exit``); ``planned_junctions`` counts the T/X junctions of the route planned at the start
    (the coverage denominator)."""
    success = ended == GOAL
    passages = [*info.junctions, *([pending] if pending is not None else [])]
    return EpisodeRecord(
        id=spec.id,
        fingerprint=spec.fingerprint(),
        policy=policy,
        condition=spec.condition,
        task=spec.task,
        town=spec.town,
        weather=spec.weather,
        index=spec.index,
        success=success,
        ended=ended,
        completion=completion(float(info.route_remaining), spec.route_length_m, success),
        time_s=round(float(info.time), 3),
        steps=int(info.step),
        time_budget_s=spec.time_budget_s,
        route_length_m=spec.route_length_m,
        distance_m=round(float(info.distance_travelled), 3),
        distance_to_goal_m=round(float(info.distance_to_goal), 3),
        collisions={k: int(v) for k, v in info.collisions.items()},
        infractions={k: int(v) for k, v in info.infractions.items()},
        junctions=[
            {"node": j.node_name, "kind": j.kind, "command": j.command.label, "exit": j.exit.value}
            for j in passages
        ],
        planned_junctions=planned_junctions,
        replans=int(info.replans),
        wall_s=round(wall_s, 3),
        seed=spec.seed,
        start=spec.start,
        goal=spec.goal,
        n_vehicles=spec.n_vehicles,
        n_pedestrians=spec.n_pedestrians,
        impact=impact,
        repetition=getattr(spec, "repetition", None),
    )
