"""Drive one episode of a simulator with a served policy: the loop a user writes around their own.

    sncm-serve --bundle BUNDLE &                       # or any running sncm-serve
    python clients/examples/drive_embedded.py --url http://127.0.0.1:8000 --town curves01

The embedded simulator stands in for yours: replace ``Simulator`` with your world and keep the loop.
Each frame goes to ``/act`` with what the monitor needs from a client:

- ``agent_id``: one per vehicle and episode (a passage is one agent's run of one command);
- ``timestamp``: the frame's simulation time [s], monotone per agent (your control rate, even uneven);
- ``route_heading_deg``, optional: the heading change your route plans over the current junction
  command's stretch [deg, > 0 = left] (a CARLA agent has it from its local planner's waypoints);
  here ``Route.stretch_heading_deg``.

The action comes back as steer / throttle / brake in [-1, 1] / [0, 1] / [0, 1] (steer < 0 = left);
``DrivingAgent`` applies CIL's post-processing (``sncm.driving``). At the end the script prints what
the episode did and the monitor's verdict per command (``/monitor``), as JSON.
"""

from __future__ import annotations

import argparse
import json
import uuid

from sncm.clients import ActClient
from sncm.commands import Command
from sncm.driving import DrivingAgent, PostProcessConfig
from sncm.simulator.routes import episode_routes, time_budget
from sncm.simulator.simulator import Simulator


class ServedPolicy:
    """A policy behind ``/act``: what ``DrivingAgent`` calls, sending the monitor's fields."""

    def __init__(self, client: ActClient, agent_id: str) -> None:
        self.client, self.agent_id = client, agent_id
        self.timestamp: float | None = None
        self.hint: float | None = None

    def act(self, frame, speed: float, command: Command) -> tuple[float, float, float]:
        r = self.client.act(
            frame,
            speed,
            command,
            agent_id=self.agent_id,
            timestamp=self.timestamp,
            route_heading_deg=self.hint,
        )
        return r.steer, r.throttle, r.brake


def drive(url: str, town: str, seed: int, route_hints: bool, max_seconds: float | None) -> dict:
    sim = Simulator(town)
    route = episode_routes(town, "navigation", 1, seed=seed)[0]
    obs = sim.reset(seed=seed, start=route.start, goal=route.goal)
    budget = time_budget(route.length) if max_seconds is None else max_seconds
    with ActClient(url, binary=True, image_format="raw", timeout=60.0) as client:
        policy = ServedPolicy(client, agent_id=f"example-{uuid.uuid4().hex[:8]}")
        agent = DrivingAgent(policy, PostProcessConfig())
        frames = hinted = 0
        while not obs.info.goal_reached and not obs.info.collided and obs.info.time < budget:
            policy.timestamp = float(obs.info.time)
            world = sim.world  # your simulator: the route your planner follows
            junction = obs.command is not Command.FOLLOW_LANE
            policy.hint = (
                world.route.stretch_heading_deg(world.route_index) if route_hints and junction else None
            )
            obs = sim.step(agent.sim_control(obs.frame, obs.speed, obs.command))
            frames += 1
            hinted += policy.hint is not None
        verdicts = {name: c["verdict"] for name, c in client.monitor()["commands"].items()}
    info = obs.info
    return {
        "town": town,
        "frames": frames,
        "hinted_frames": hinted,
        "simulated_s": round(float(info.time), 2),
        "goal_reached": bool(info.goal_reached),
        "collided": bool(info.collided),
        "route_done": round(1 - info.route_remaining / max(info.route_length, 1e-9), 3),
        "junctions": [
            {"command": e.command.label, "exit": e.exit.value, "followed": e.mismatch is not True}
            for e in info.junctions
        ],
        "monitor": verdicts,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description="Drive one simulator episode with a served sncm policy.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the sncm-serve to drive with")
    p.add_argument("--town", default="curves01", help="town01, town02 (grid) or curves01, curves02")
    p.add_argument("--seed", type=int, default=0, help="which navigation route and traffic")
    p.add_argument("--no-route-hints", action="store_true", help="do not send route_heading_deg")
    p.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="stop after this much simulated time (default: the route's budget)",
    )
    args = p.parse_args(argv)
    out = drive(args.url, args.town, args.seed, not args.no_route_hints, args.max_seconds)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
