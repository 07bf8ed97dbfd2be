"""A gymnasium ``Env`` around the simulator, for RL or any gym-speaking client.

Observation: ``{"image": (88, 200, 3) uint8, "speed": (1,) float32 m/s, "command": int (branch
index, 0 follow_lane .. 3 straight)}``. Action: ``[steer, throttle, brake]`` in
``[-1, 1] x [0, 1] x [0, 1]``. Reward: how many metres nearer the goal (along the lanes) the car
got this step, minus ``collision_penalty`` per new collision; a wrong exit costs its detour. The episode terminates at the goal (or at a collision
when ``end_on_collision``) and is truncated at CoRL2017's time budget (route at 10 km/h + 10 s).
``reset(options=...)`` passes ``start``, ``goal``, ``n_vehicles``, ``n_pedestrians`` and ``weather``
on to ``Simulator.reset``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sncm.commands import N_COMMANDS
from sncm.frame import ACTION_HIGH, ACTION_LOW, FRAME_SHAPE, MAX_SPEED_MS
from sncm.simulator.routes import time_budget
from sncm.simulator.simulator import Observation, Simulator

RESET_OPTIONS = ("start", "goal", "n_vehicles", "n_pedestrians", "weather")


class DrivingEnv(gym.Env):
    """The ego car's camera, speed and command as observations; its controls as actions."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        town: str = "town01",
        weather: int = 1,
        n_vehicles: int = 0,
        n_pedestrians: int = 0,
        collision_penalty: float = 50.0,
        end_on_collision: bool = True,
        render_mode: str | None = None,
    ):
        self.sim = Simulator(town, weather=weather)
        self.defaults = {"n_vehicles": n_vehicles, "n_pedestrians": n_pedestrians}
        self.collision_penalty, self.end_on_collision = collision_penalty, end_on_collision
        self.render_mode = render_mode
        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, FRAME_SHAPE, dtype=np.uint8),
                "speed": spaces.Box(0.0, MAX_SPEED_MS, (1,), dtype=np.float32),
                "command": spaces.Discrete(N_COMMANDS),
            }
        )
        self.action_space = spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        self._last: Observation | None = None

    def _obs(self, o: Observation) -> dict:
        speed = np.array([min(o.speed, MAX_SPEED_MS)], dtype=np.float32)
        return {"image": o.frame, "speed": speed, "command": int(o.command)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; known: {', '.join(RESET_OPTIONS)}")
        kwargs = {**self.defaults, **options}
        episode_seed = int(self.np_random.integers(2**31 - 1)) if seed is None else int(seed)
        self._last = self.sim.reset(seed=episode_seed, **kwargs)
        self._budget = time_budget(self._last.info.route_length)
        self._collisions = sum(self._last.info.collisions.values())
        return self._obs(self._last), self._last.info.to_dict()

    def step(self, action):
        before = self._last.info.route_remaining
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), ACTION_LOW, ACTION_HIGH)
        o = self.sim.step(a)
        self._last = o
        hits = sum(o.info.collisions.values())
        reward = before - o.info.route_remaining  # a wrong exit costs its detour when the route is re-planned
        reward -= self.collision_penalty * (hits - self._collisions)
        self._collisions = hits
        terminated = bool(o.info.goal_reached or (self.end_on_collision and o.info.collided))
        truncated = bool(o.info.time >= self._budget and not terminated)
        return self._obs(o), float(reward), terminated, truncated, o.info.to_dict()

    def render(self):
        return None if self._last is None else self._last.frame
