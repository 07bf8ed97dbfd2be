"""``sncm-carla``: drive a served policy in CARLA 0.9 (synchronous mode, the CIL camera rig).

    pip install '.[clients,carla]'        # the carla wheel must match your CARLA server's version
    sncm-carla --host 127.0.0.1 --port 2000 --url http://127.0.0.1:8000 --episodes 5

NOT RUN AGAINST A CARLA SERVER HERE: the build machines have no CARLA server (no binary, no GPU).
The pure parts (frame conversion, the command mapping and its stretching, the control mapping,
route tracking) are tested; the code that talks to CARLA follows the 0.9 Python API as
documented and is untested.

The loop per tick: the RGB camera's BGRA image -> RGB, crop rows as CIL did, resize to 88x200;
the route's ``RoadOption`` at the car's position -> command (``sncm.commands.from_road_option``),
with turn commands stretched before and after each junction; ``POST /act``; CIL's
post-processing (``sncm.clients.agent``); ``VehicleControl``; ``world.tick()``.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sncm.cli import ArgumentParser
from sncm.clients.agent import Action, DrivingAgent, PostProcessConfig, ServedPolicy
from sncm.commands import Command, from_road_option
from sncm.corl import goal_reached, time_budget_s  # noqa: F401 (time_budget_s: part of this module's API)
from sncm.frame import (
    FRAME_HEIGHT,
    FRAME_WIDTH,
    RIG_CROP_ROWS,
    RIG_FORWARD_M,
    RIG_FOV_DEG,
    RIG_HEIGHT_M,
    RIG_PITCH_DEG,
    RIG_SOURCE_HEIGHT,
    RIG_SOURCE_WIDTH,
)

# The CIL rig of CoRL2017 (CARLA 0.8), kept for 0.9 (sncm.frame, the same rig the embedded simulator renders).
CAMERA_WIDTH, CAMERA_HEIGHT = RIG_SOURCE_WIDTH, RIG_SOURCE_HEIGHT  # [px]
CAMERA_FOV = RIG_FOV_DEG  # [deg]
CAMERA_X, CAMERA_Z = RIG_FORWARD_M, RIG_HEIGHT_M  # [m] ahead of the car's centre, above the ground
CAMERA_PITCH = RIG_PITCH_DEG  # [deg]
CIL_CROP_ROWS = RIG_CROP_ROWS  # rows of the 600-row image CIL kept (image_cut) before resizing
STRETCH_BEFORE_M = 20.0  # [m] a turn command starts this far before the junction's first waypoint
STRETCH_AFTER_M = 5.0  # [m] and lasts this far past its last one
FIXED_DELTA_S = 0.1  # [s] 10 Hz, as the embedded simulator and CIL's data
ROUTE_RESOLUTION_M = 2.0  # [m] between route waypoints


# -- pure parts (tested) ------------------------------------------------------------------------
def bgra_to_rgb(raw: bytes | np.ndarray, height: int, width: int) -> np.ndarray:
    """CARLA's camera buffer (BGRA, row-major) as an (height, width, 3) uint8 RGB array."""
    buf = (
        np.frombuffer(raw, dtype=np.uint8)
        if isinstance(raw, bytes | bytearray | memoryview)
        else np.asarray(raw)
    )
    if buf.size != height * width * 4:
        raise ValueError(f"a {width}x{height} BGRA image has {height * width * 4} bytes, got {buf.size}")
    bgra = buf.reshape(height, width, 4)
    return np.ascontiguousarray(bgra[:, :, 2::-1])  # B, G, R -> R, G, B; alpha dropped


def cil_frame(rgb: np.ndarray, crop_rows: tuple[int, int] | None = CIL_CROP_ROWS) -> np.ndarray:
    """Crop rows ``[top, bottom)`` (CIL's image_cut; None keeps all) and resize to 88x200 (bilinear)."""
    from PIL import Image

    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {img.dtype} {img.shape}")
    if crop_rows is not None:
        top, bottom = crop_rows
        if not 0 <= top < bottom <= img.shape[0]:
            raise ValueError(f"crop rows {crop_rows} do not fit an image of {img.shape[0]} rows")
        img = img[top:bottom]
    out = Image.fromarray(np.ascontiguousarray(img), "RGB").resize(
        (FRAME_WIDTH, FRAME_HEIGHT), Image.BILINEAR
    )
    return np.asarray(out, dtype=np.uint8)


def frame_from_bgra(
    raw: bytes | np.ndarray,
    height: int = CAMERA_HEIGHT,
    width: int = CAMERA_WIDTH,
    crop_rows: tuple[int, int] | None = CIL_CROP_ROWS,
) -> np.ndarray:
    """A CARLA camera buffer to the policy's (88, 200, 3) RGB frame."""
    return cil_frame(bgra_to_rgb(raw, height, width), crop_rows)


def commands_from_road_options(options: Sequence[object]) -> list[Command]:
    """Each route waypoint's ``RoadOption`` (member, name or value) as a ``Command``."""
    return [from_road_option(o) for o in options]


def stretch_turn_commands(
    commands: Sequence[Command],
    distances: Sequence[float] | None = None,
    *,
    before_m: float = STRETCH_BEFORE_M,
    after_m: float = STRETCH_AFTER_M,
    spacing_m: float = ROUTE_RESOLUTION_M,
) -> list[Command]:
    """Stretch every run of a turn command over ``before_m`` metres before it and ``after_m`` after.

    CARLA 0.9's route planner marks only the waypoints *inside* a junction LEFT/RIGHT/STRAIGHT;
    CIL's policies were trained with the command on well before the junction (COiLTRAiNE extends
    it the same way). ``distances`` are the waypoints' cumulative route distances [m] (default:
    ``spacing_m`` apart). Only ``follow_lane`` waypoints of the planner's trace are overwritten, so
    two junctions close together keep their own commands; where a junction's lead-in meets the
    previous one's tail, the lead-in wins (the car must be told about the junction ahead).
    """
    cmds = list(commands)
    n = len(cmds)
    s = np.arange(n) * spacing_m if distances is None else np.asarray(distances, dtype=float)
    if len(s) != n:
        raise ValueError(f"{n} commands need {n} distances, got {len(s)}")
    if n and np.any(np.diff(s) < 0):
        raise ValueError("distances must not decrease along the route")
    out = list(cmds)
    i = 0
    while i < n:
        if cmds[i] is Command.FOLLOW_LANE:
            i += 1
            continue
        j = i
        while j + 1 < n and cmds[j + 1] is cmds[i]:
            j += 1
        for k in range(i - 1, -1, -1):  # back from the run's start
            if s[i] - s[k] > before_m or cmds[k] is not Command.FOLLOW_LANE:
                break
            out[k] = cmds[i]
        for k in range(j + 1, n):  # on past its end
            if s[k] - s[j] > after_m or cmds[k] is not Command.FOLLOW_LANE:
                break
            out[k] = cmds[i]
        i = j + 1
    return out


def control_fields(action: Action) -> dict:
    """The ``carla.VehicleControl`` fields for a post-processed action (forward gear, no hand brake)."""
    a = Action.clipped(*action.as_tuple())
    return {
        "steer": a.steer,
        "throttle": a.throttle,
        "brake": a.brake,
        "hand_brake": False,
        "reverse": False,
        "manual_gear_shift": False,
    }


def vehicle_control(action: Action, carla_module=None):
    """``carla.VehicleControl`` for ``action`` (``carla_module`` defaults to ``import carla``)."""
    carla = carla_module or _import_carla()
    return carla.VehicleControl(**control_fields(action))


@dataclass
class RouteTracker:
    """Which route waypoint the car is at: the nearest within a window ahead, never going back.

    ``xy`` (N, 2) [m] waypoint positions, ``commands`` their (stretched) commands.
    """

    xy: np.ndarray
    commands: list[Command]
    window: int = 20  # waypoints searched ahead of the current one
    index: int = 0

    def __post_init__(self) -> None:
        self.xy = np.asarray(self.xy, dtype=float).reshape(-1, 2)
        if len(self.xy) == 0 or len(self.xy) != len(self.commands):
            raise ValueError(
                f"need as many commands as waypoints (>= 1), got {len(self.commands)} and {len(self.xy)}"
            )

    def update(self, x: float, y: float) -> Command:
        """Advance to the nearest waypoint ahead of ``(x, y)`` [m] and return its command."""
        hi = min(len(self.xy), self.index + self.window + 1)
        d = np.hypot(self.xy[self.index : hi, 0] - x, self.xy[self.index : hi, 1] - y)
        self.index += int(np.argmin(d))
        return self.commands[self.index]

    def remaining_m(self) -> float:
        seg = (
            np.hypot(*np.diff(self.xy[self.index :], axis=0).T)
            if self.index < len(self.xy) - 1
            else np.zeros(0)
        )
        return float(seg.sum())


# -- CARLA (untested here: no server) -----------------------------------------------------------
def _import_carla():
    try:
        import carla
    except ImportError as exc:
        raise SystemExit(
            "sncm-carla needs the CARLA Python API: pip install 'sncm[carla]' (matching your server's version)"
        ) from exc
    return carla


def _route_planner(carla, world_map):
    """CARLA's GlobalRoutePlanner (the ``agents`` package of the CARLA PythonAPI), old or new API."""
    try:
        from agents.navigation.global_route_planner import GlobalRoutePlanner
    except ImportError as exc:
        raise SystemExit("sncm-carla needs CARLA's 'agents' package (PythonAPI/carla) on PYTHONPATH") from exc
    try:
        return GlobalRoutePlanner(world_map, ROUTE_RESOLUTION_M)  # 0.9.10+
    except TypeError:
        from agents.navigation.global_route_planner_dao import GlobalRoutePlannerDAO

        grp = GlobalRoutePlanner(GlobalRoutePlannerDAO(world_map, ROUTE_RESOLUTION_M))
        grp.setup()
        return grp


class CarlaEpisode:
    """One start/goal episode: spawn the car with its camera and collision sensor, drive, clean up."""

    def __init__(self, world, carla, agent: DrivingAgent, start, goal, planner) -> None:
        self.world, self.carla, self.agent = world, carla, agent
        trace = planner.trace_route(start.location, goal.location)
        xy = np.array([[wp.transform.location.x, wp.transform.location.y] for wp, _ in trace])
        seg = np.hypot(*np.diff(xy, axis=0).T)
        dist = np.concatenate([[0.0], np.cumsum(seg)])
        cmds = stretch_turn_commands(commands_from_road_options([opt for _, opt in trace]), dist)
        self.tracker = RouteTracker(xy, cmds)
        self.goal = goal.location
        self.length_m = float(dist[-1])
        self.collisions: list[str] = []
        self._frame: np.ndarray | None = None
        lib = world.get_blueprint_library()
        self.vehicle = world.spawn_actor(lib.filter("vehicle.*")[0], start)
        cam_bp = lib.find("sensor.camera.rgb")
        for k, v in (("image_size_x", CAMERA_WIDTH), ("image_size_y", CAMERA_HEIGHT), ("fov", CAMERA_FOV)):
            cam_bp.set_attribute(k, str(v))
        rig = carla.Transform(carla.Location(x=CAMERA_X, z=CAMERA_Z), carla.Rotation(pitch=CAMERA_PITCH))
        self.camera = world.spawn_actor(cam_bp, rig, attach_to=self.vehicle)
        self.camera.listen(self._on_image)
        self.collision = world.spawn_actor(
            lib.find("sensor.other.collision"), carla.Transform(), attach_to=self.vehicle
        )
        self.collision.listen(lambda e: self.collisions.append(e.other_actor.type_id))

    def _on_image(self, image) -> None:
        self._frame = frame_from_bgra(bytes(image.raw_data), image.height, image.width)

    def speed(self) -> float:
        v = self.vehicle.get_velocity()
        return math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)

    def run(self) -> dict:
        budget = time_budget_s(self.length_m)
        steps = int(budget / FIXED_DELTA_S)
        for step in range(steps):
            self.world.tick()
            loc = self.vehicle.get_location()
            if goal_reached(loc.distance(self.goal)):
                return self._result(True, step)
            if self._frame is None:
                continue
            command = self.tracker.update(loc.x, loc.y)
            action = self.agent.act(self._frame, self.speed(), command)
            self.vehicle.apply_control(vehicle_control(action, self.carla))
        return self._result(False, steps)

    def _result(self, success: bool, steps: int) -> dict:
        return {
            "success": success,
            "steps": steps,
            "route_m": self.length_m,
            "remaining_m": self.tracker.remaining_m(),
            "collisions": list(self.collisions),
        }

    def destroy(self) -> None:
        for actor in (self.collision, self.camera, self.vehicle):
            if actor.type_id.startswith("sensor"):
                actor.stop()
            actor.destroy()


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="sncm-carla",
        description="Drive an sncm policy served over HTTP in CARLA 0.9 "
        "(synchronous mode; not tested against a CARLA server on the build machines).",
    )
    p.add_argument("--host", default="127.0.0.1", help="CARLA server host")
    p.add_argument("--port", type=int, default=2000, help="CARLA server port")
    p.add_argument("--url", default="http://127.0.0.1:8000", help="sncm-serve base URL")
    p.add_argument("--town", default=None, help="load this map first (e.g. Town01); default: the current one")
    p.add_argument("--episodes", type=int, default=1, help="random start/goal pairs to drive")
    p.add_argument("--seed", type=int, default=0, help="seed of the start/goal choice")
    p.add_argument("--timeout", type=float, default=10.0, help="CARLA client timeout [s]")
    p.add_argument(
        "--no-post-process", action="store_true", help="send the raw network output (no CIL rules)"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    carla = _import_carla()
    client = carla.Client(args.host, args.port)
    client.set_timeout(args.timeout)
    world = client.load_world(args.town) if args.town else client.get_world()
    original = world.get_settings()
    settings = world.get_settings()
    settings.synchronous_mode = True
    settings.fixed_delta_seconds = FIXED_DELTA_S
    world.apply_settings(settings)
    post = PostProcessConfig.none() if args.no_post_process else PostProcessConfig()
    agent = DrivingAgent(ServedPolicy.connect(args.url), post)
    planner = _route_planner(carla, world.get_map())
    spawns = world.get_map().get_spawn_points()
    rng = random.Random(args.seed)
    try:
        for k in range(args.episodes):
            start, goal = rng.sample(spawns, 2)
            episode = CarlaEpisode(world, carla, agent, start, goal, planner)
            try:
                print(json.dumps({"episode": k, **episode.run()}), flush=True)
            finally:
                episode.destroy()
    finally:
        world.apply_settings(original)
        agent.policy.close()  # type: ignore[attr-defined]
    return 0


if __name__ == "__main__":
    sys.exit(main())
