"""Driving the monitor evaluation's panel: real traffic through ``/act`` of a real ``sncm-serve``.

For each panel entry (``sncm.evaluation.monitor_panel``) one service is started with the entry's
bundle, **default service settings** plus the traffic log (one JSON line per served frame: time,
agent, command, steer, speed, frame digest) and an admin token (to start a fresh monitor between
streams). Streams, each from a fresh monitor:

- ``junctions``: the junction test's probes (``JUNCTIONS``: conditions and weathers); their
  records are the truth per (condition, command) cell;
- ``corl``: CoRL2017 ``navigation_dynamic`` episodes (with traffic) of the same policy, the
  deployment-like stream;
- ``hours``: long healthy traffic for the time between false alarms (CoRL2017 with traffic, every
  task, until a number of simulated seconds).

A fault entry first drives a healthy warm-up (the first ``WARMUP_PROBES`` junction probes of
``WARMUP``, no fault) that fills the monitor, then the junction probes of ``FAULT_JUNCTIONS`` with the
fault between the simulator and the service, without a reset: delays count from the onset.
Each episode or probe is driven as a new agent id, as a CARLA client spawns a new vehicle per
episode. What the live ``/monitor`` says at the end of each stream is kept (``monitor_<stream>.json``)
so the offline replay (``monitor_report``) can be checked against the service itself.
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sncm import machine, provenance
from sncm.clients.client import ActClient
from sncm.clients.serve import ServeProcess
from sncm.commands import Command
from sncm.driving import DrivingAgent, PostProcessConfig
from sncm.evaluation.bench import BENCH_SERVE_ARGS
from sncm.evaluation.faults import CameraFault
from sncm.evaluation.harness import run_episode
from sncm.evaluation.junctions import build_probes, run_probe
from sncm.evaluation.monitor_replay import TRAFFIC_FILE  # noqa: E402  (the one name of the log file)
from sncm.evaluation.protocol import Protocol, build_episodes
from sncm.evaluation.records import EpisodeRecord, ProbeRecord
from sncm.evaluation.runner import run_episodes
from sncm.simulator.kinematics import Control

META_FILE = "meta.json"
DONE_FILE = "done.json"
# The junction probes every policy entry drives: the training town and the new town (held out from
# the design for every policy), weather 1 (92 and 44 probes); an hours entry drives the new weather
# (4) instead, the truth for its new-weather hours. (Sized for 2 cores: a probe takes 2-4 s.)
JUNCTIONS: tuple[tuple[str, tuple[int, ...]], ...] = (("training", (1,)), ("new_town", (1,)))
HOURS_JUNCTIONS: tuple[tuple[str, tuple[int, ...]], ...] = (("new_weather", (4,)),)
WARMUP: tuple[tuple[str, tuple[int, ...]], ...] = (("training", (6,)),)  # a fault's healthy warm-up
FAULT_JUNCTIONS: tuple[tuple[str, tuple[int, ...]], ...] = (("training", (1,)),)  # a fault's probes
WARMUP_PROBES = 40  # the first probes of WARMUP: enough passages of each turn command for a verdict
FAULT_PROBES = 60  # the first probes of FAULT_JUNCTIONS a fault is driven on


@dataclass(frozen=True)
class StreamPlan:
    """What one entry drives; the defaults are the grid panel's (a panel file's ``[drive]`` table
    changes them: ``StreamPlan.from_drive``)."""

    junctions: tuple[tuple[str, tuple[int, ...]], ...] = JUNCTIONS
    corl_episodes: int = 1  # navigation_dynamic episodes per weather of each corl condition
    corl_conditions: tuple[str, ...] = ("training",)
    hours_s: float = 0.0  # simulated seconds of healthy traffic per hours condition (0 = none)
    hours_conditions: tuple[str, ...] = ("training", "new_weather")
    warmup: tuple[tuple[str, tuple[int, ...]], ...] = WARMUP
    max_probes: int | None = None  # at most this many probes per (condition, weathers) set (reduced panels)
    hours_junctions: tuple[tuple[str, tuple[int, ...]], ...] = HOURS_JUNCTIONS
    fault_junctions: tuple[tuple[str, tuple[int, ...]], ...] = FAULT_JUNCTIONS
    timed_jitter: float = (
        0.0  # entries at another control rate than 10 Hz: each step dt * (1 + u), |u| <= this
    )
    # every entry's client sends the route hint on junction frames (route_heading_deg: the heading
    # change its route plans over the command's stretch); the report judges the same traffic with and
    # without it (`sncm-bench monitor report --no-route-hints`)
    route_hints: bool = False

    @classmethod
    def from_drive(cls, drive: dict, **overrides) -> StreamPlan:
        """A panel file's ``[drive]`` table: ``junctions = [["curves_training", [1]], ...]`` and the
        other fields by name (conditions as lists)."""
        sets = ("junctions", "hours_junctions", "fault_junctions", "warmup")
        fields = {
            k: tuple((str(c), tuple(int(w) for w in ws)) for c, ws in v)
            if k in sets
            else tuple(v)
            if isinstance(v, list)
            else v
            for k, v in drive.items()
        }
        unknown = set(fields) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"[drive]: unknown fields {sorted(unknown)}")
        return cls(**{**fields, **overrides})


class _AgentPolicy:
    """``Policy`` over ``/act`` that sends the current episode's agent id (and, timed, the frame's
    simulation time), through a camera fault."""

    def __init__(self, client: ActClient, fault: CameraFault | None) -> None:
        self.client = client
        self.fault = fault
        self.agent_id = "unset"
        self.timestamp: float | None = None
        self.hint: float | None = None
        self.predicted_speed = None

    def act(self, frame: np.ndarray, speed: float, command: Command) -> tuple[float, float, float]:
        if self.fault is not None:
            frame = self.fault(frame)
        r = self.client.act(
            frame,
            speed,
            command,
            agent_id=self.agent_id,
            timestamp=self.timestamp,
            route_heading_deg=self.hint,
        )
        self.predicted_speed = r.predicted_speed
        return (r.steer, r.throttle, r.brake)


class MonitoredDriver:
    """A served policy driven as a new agent id per episode, optionally through a camera fault."""

    needs_frames = True

    def __init__(self, spec: MonitoredSpec) -> None:
        self.name = spec.name
        self.prefix = spec.prefix
        client = ActClient(spec.url, binary=True, image_format="raw", timeout=60.0)
        self.policy = _AgentPolicy(client, CameraFault(spec.fault) if spec.fault else None)
        self.agent = DrivingAgent(self.policy, spec.post)
        self.timestamps = spec.timestamps
        self.hints = spec.route_hints
        self._sim = None
        self._n = 0

    @property
    def agent_id(self) -> str:
        return self.policy.agent_id

    def begin(self, sim) -> None:
        self._n += 1
        self.policy.agent_id = f"{self.prefix}-{os.getpid()}-{self._n}"
        self._sim = sim
        if self.policy.fault is not None:
            self.policy.fault.begin()

    def control(self, obs) -> Control:
        if self.timestamps:  # the frame's simulation time: the monitor's clock at another control rate
            self.policy.timestamp = float(obs.info.time)
        if self.hints:  # what a client that knows its route sends: the plan over this command's stretch
            world = self._sim.world
            junction = obs.command is not Command.FOLLOW_LANE
            self.policy.hint = world.route.stretch_heading_deg(world.route_index) if junction else None
        a = self.agent.act(obs.frame, obs.speed, obs.command)
        return Control(a.steer, a.throttle, a.brake)


@dataclass(frozen=True)
class MonitoredSpec:
    """A picklable recipe for a ``MonitoredDriver`` (built once per worker process)."""

    url: str
    name: str
    prefix: str
    fault: str | None = None
    post: PostProcessConfig = field(default_factory=PostProcessConfig)
    timestamps: bool = False  # send each frame's simulation time (entries at another control rate)
    route_hints: bool = False  # send each junction frame's route hint (route_heading_deg)

    def __call__(self) -> MonitoredDriver:
        return MonitoredDriver(self)


def probe_with_agent(spec, driver, scene, *, nocrash: bool = False) -> ProbeRecord:
    return run_probe(spec, driver, scene).with_agent(driver.agent_id)


def episode_with_agent(spec, driver, scene, *, nocrash: bool = False) -> EpisodeRecord:
    return run_episode(spec, driver, scene, nocrash=nocrash).with_agent(driver.agent_id)


def _world(entry, plan: StreamPlan) -> dict:
    """The spec fields that put an entry's own vehicle and control rate in the simulator (none for
    the car at 10 Hz, whose specs stay the grid panel's)."""
    if entry.vehicle == "car" and entry.dt == 0.1:
        return {}
    return {"vehicle": entry.vehicle, "dt": entry.dt, "dt_jitter": plan.timed_jitter or None}


def _probes(
    sets: tuple[tuple[str, tuple[int, ...]], ...], limit: int | None = None, world: dict | None = None
) -> list:
    out = [p for cond, ws in sets for p in build_probes((cond,), ws)[:limit]]
    return [dataclasses.replace(p, **world) for p in out] if world else out


def _hours_episodes(condition: str, seconds: float) -> list:
    """CoRL2017 episodes of ``condition`` (every task, traffic where the task has it), round-robin
    over tasks and weathers, until their time budgets sum to ``seconds`` (what is driven is less:
    episodes end at their goal)."""
    per = Protocol(conditions=(condition,), episodes=25, seed=7)
    eps = sorted(build_episodes(per), key=lambda e: (e.index, e.weather, e.task))
    out, total = [], 0.0
    for e in eps:
        if total >= seconds:
            break
        out.append(e)
        total += e.time_budget_s
    return out


def _drive_streams(entry, plan: StreamPlan, stream) -> None:
    """The entry's streams in order: a fault's warm-up, the junction probes, CoRL, the hours."""
    fault, world = entry.fault, _world(entry, plan)

    def episodes(specs: list) -> list:
        return [dataclasses.replace(e, **world) for e in specs] if world else specs

    if fault:
        limit = min(WARMUP_PROBES, plan.max_probes or WARMUP_PROBES)
        stream("warmup", _probes(plan.warmup, limit, world), probe_with_agent, None)
    probes, limit = plan.junctions, plan.max_probes
    if fault:
        probes, limit = plan.fault_junctions, min(FAULT_PROBES, plan.max_probes or FAULT_PROBES)
    elif entry.hours:  # its truth: the new weather (the training town's is the same bundle's entry)
        probes = plan.hours_junctions
    stream("junctions", _probes(probes, limit, world), probe_with_agent, fault, reset=not fault)
    if plan.corl_episodes and entry.corl:
        proto = Protocol(
            tasks=("navigation_dynamic",),
            conditions=plan.corl_conditions,
            episodes=plan.corl_episodes,
            seed=3,
        )
        stream("corl", episodes(build_episodes(proto)), episode_with_agent, fault, reset=not fault)
    if plan.hours_s and entry.hours:
        for cond in plan.hours_conditions:
            stream(f"hours_{cond}", episodes(_hours_episodes(cond, plan.hours_s)), episode_with_agent, None)


def drive_entry(
    entry, bundle: Path, out: Path, plan: StreamPlan, *, workers: int = 2, progress: bool = True
) -> dict:
    """Drive one panel entry's streams into ``out`` (resumable per stream); returns its meta."""
    out.mkdir(parents=True, exist_ok=True)
    if (out / DONE_FILE).exists():
        return json.loads((out / META_FILE).read_text())
    token = secrets.token_hex(16)
    meta: dict = {
        "entry": entry.to_dict(),
        "bundle": bundle.name,
        "machine": machine.describe(),
        "provenance": provenance.describe(base=out, inputs={"bundle": bundle}),
        "plan": {k: v for k, v in plan.__dict__.items()},
        "streams": {},
        "service_settings": "defaults, plus SNCM_TRAFFIC_LOG and SNCM_ADMIN_TOKEN; --max-wait-ms 0",
    }
    env = {
        "SNCM_TRAFFIC_LOG": str(out / TRAFFIC_FILE),
        "SNCM_ADMIN_TOKEN": token,
        **({"SNCM_INT8": "true"} if entry.int8 else {}),
    }
    with ServeProcess(bundle, log_path=out / "serve.log", extra_args=BENCH_SERVE_ARGS, env=env) as srv:
        client = ActClient(srv.url, timeout=30.0, admin_token=token)
        meta["served"] = client.monitor()["model"]  # backend, int8 and its check, as served

        def stream(name: str, specs: list, fn, fault: str | None, reset: bool = True) -> None:
            if reset:
                client.reset_monitor()
            t0 = time.time()
            spec = MonitoredSpec(
                srv.url,
                entry.name,
                name,
                fault,
                timestamps=bool(_world(entry, plan)),
                route_hints=plan.route_hints,
            )
            recs, stats = run_episodes(
                specs,
                spec,
                policy=entry.name,
                results_path=out / f"{name}.jsonl",
                workers=workers,
                progress=progress,
                episode_fn=fn,
                kind=ProbeRecord if fn is probe_with_agent else EpisodeRecord,
                desc=f"monitor {name}",
            )
            time.sleep(0.2)
            view = client.monitor()
            view["_fetched_at"] = time.time()
            (out / f"monitor_{name}.json").write_text(json.dumps(view))
            meta["streams"][name] = {
                "start": t0,
                "end": time.time(),
                "records": len(recs),
                "fault": fault,
                "reset_before": reset,
                "steps": stats.steps,
                "wall_s": round(stats.wall_s, 1),
            }
            (out / META_FILE).write_text(json.dumps(meta, indent=1))

        _drive_streams(entry, plan, stream)
        client.close()
    (out / DONE_FILE).write_text(json.dumps({"done": time.time()}))
    return meta
