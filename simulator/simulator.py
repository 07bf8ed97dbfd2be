"""The public simulator: the simulation core (``World``) plus the front camera (``Renderer``).

    sim = Simulator("town01", weather=1)
    obs = sim.reset(seed=0, n_vehicles=20, n_pedestrians=50)
    expert = sim.expert()
    while not obs.info.goal_reached:
        obs = sim.step(expert(obs))        # obs.frame (88, 200, 3) uint8, obs.speed [m/s], obs.command

Same seed, same arguments: the same episode, frame for frame.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sncm.commands import Command
from sncm.simulator.camera import CameraRig
from sncm.simulator.expert import Expert, ExpertConfig
from sncm.simulator.kinematics import VehicleParams, vehicle_params
from sncm.simulator.renderer import Renderer
from sncm.simulator.town import Town, load_town
from sncm.simulator.weather import Weather, get_weather
from sncm.simulator.world import PoseLike, StepInfo, World, WorldConfig


class Observation(NamedTuple):
    """What one step returns. ``frame`` is None when the simulator was built with ``render=False``."""

    frame: np.ndarray | None  # (88, 200, 3) uint8 RGB
    speed: float  # [m/s]
    command: Command
    info: StepInfo  # see ``World.info``


@dataclass(frozen=True)
class SimulatorConfig:
    """Everything that stays fixed across the episodes of one simulator."""

    town: str = "town01"
    weather: int = 1
    render: bool = True
    rig: CameraRig = field(default_factory=CameraRig)
    world: WorldConfig = field(default_factory=WorldConfig)

    def __post_init__(self) -> None:
        get_weather(self.weather)  # raises on an unknown id


class Simulator:
    """A town, an ego car with a front camera, traffic, pedestrians and a weather."""

    def __init__(
        self,
        town: str | Town = "town01",
        *,
        weather: int | str | Weather = 1,
        render: bool = True,
        rig: CameraRig | None = None,
        world: WorldConfig | None = None,
        vehicle: str | VehicleParams | None = None,
        dt: float | None = None,
    ) -> None:
        """``vehicle`` (a name in ``kinematics.VEHICLES`` or ``VehicleParams``) and ``dt`` (the
        control period [s], e.g. 0.05 for 20 Hz) override those of ``world``."""
        self.town = load_town(town)
        world = world or WorldConfig()
        if vehicle is not None:
            world = dataclasses.replace(world, vehicle=vehicle_params(vehicle))
        if dt is not None:
            world = dataclasses.replace(world, dt=float(dt))
        self.world = World(self.town, world)
        self.rig = rig or CameraRig()
        self.weather = get_weather(weather)
        self.renderer = Renderer(self.town, self.rig, self.weather) if render else None

    @classmethod
    def from_config(cls, config: SimulatorConfig) -> Simulator:
        return cls(
            config.town, weather=config.weather, render=config.render, rig=config.rig, world=config.world
        )

    def reset(
        self,
        seed: int = 0,
        start: PoseLike = None,
        goal: PoseLike = None,
        n_vehicles: int = 0,
        n_pedestrians: int = 0,
        weather: int | str | Weather | None = None,
    ) -> Observation:
        """Start an episode (see ``World.reset`` for ``start`` and ``goal``); ``weather`` switches preset."""
        if weather is not None:
            self.weather = get_weather(weather)
            if self.renderer is not None:
                self.renderer.set_weather(self.weather)
        info = self.world.reset(seed, start, goal, n_vehicles, n_pedestrians)
        return self._observe(info)

    def step(self, control: object) -> Observation:
        """Apply a control (``Control``, dict or [steer, throttle, brake]) for one step (``WorldConfig.dt``)."""
        return self._observe(self.world.step(control))

    def _observe(self, info: StepInfo) -> Observation:
        info = dataclasses.replace(info, weather=self.weather.id)
        frame = self.renderer.render(self.world) if self.renderer is not None else None
        return Observation(frame, self.world.ego.speed, self.world.command, info)

    def render(self) -> np.ndarray:
        """A frame of the current state (also when built with ``render=False``)."""
        if self.renderer is None:
            self.renderer = Renderer(self.town, self.rig, self.weather)
        return self.renderer.render(self.world)

    def expert(self, config: ExpertConfig | None = None) -> Expert:
        """The privileged expert as a policy: ``expert(observation) -> Control``."""
        return Expert(self.world, config)
