"""Collecting demonstrations: the noisy expert drives episodes and the frames go to CIL files.

Episode ``i`` uses seed ``config.seed + i`` and weather ``weathers[i % len(weathers)]``; its
start and goal are drawn from that seed with a route of at least ``min_route_length``. Episodes
run in worker processes (spawned, so nothing is shared) and come back in order, so the files
are the same for any number of workers. Every file holds 200 frames except the last.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sncm.corl import TRAIN_WEATHERS
from sncm.errors import InvalidInputError
from sncm.progress import bar as progress_bar
from sncm.simulator.expert import NoiseConfig, SteerNoise
from sncm.simulator.recorder import CILWriter, targets_row
from sncm.simulator.routes import time_budget
from sncm.simulator.simulator import Simulator
from sncm.simulator.weather import get_weather
from sncm.simulator.world import WorldConfig

# CoRL2017's traffic: 20 cars and 50 pedestrians in Town01, 15 and 50 in Town02.
DEFAULT_TRAFFIC = {"town01": (20, 50), "town02": (15, 50)}


@dataclass(frozen=True)
class CollectConfig:
    """What ``collect`` records. ``n_vehicles`` / ``n_pedestrians`` None: the town's CoRL2017 counts."""

    town: str = "town01"
    weathers: tuple[int, ...] = TRAIN_WEATHERS
    episodes: int = 4
    seed: int = 0
    n_vehicles: int | None = None
    n_pedestrians: int | None = None
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    min_route_length: float = 150.0  # [m]
    max_frames: int = 3000  # per episode (5 minutes at 10 Hz)
    workers: int = 1

    def __post_init__(self) -> None:
        if self.episodes <= 0:
            raise InvalidInputError(f"must be > 0, got {self.episodes}", where="episodes")
        if self.workers <= 0:
            raise InvalidInputError(f"must be > 0, got {self.workers}", where="workers")
        if not self.weathers:
            raise InvalidInputError("give at least one weather", where="weathers")
        for w in self.weathers:
            get_weather(w)
        for name in ("n_vehicles", "n_pedestrians"):
            v = getattr(self, name)
            if v is not None and v < 0:
                raise InvalidInputError(f"must be >= 0, got {v}", where=name)

    def traffic(self) -> tuple[int, int]:
        cars, peds = DEFAULT_TRAFFIC.get(self.town, (0, 0))
        return (
            cars if self.n_vehicles is None else self.n_vehicles,
            peds if self.n_pedestrians is None else self.n_pedestrians,
        )


@dataclass
class EpisodeResult:
    """One recorded episode: frames, targets and how it ended."""

    index: int
    weather: int
    rgb: np.ndarray  # (N, 88, 200, 3) uint8
    targets: np.ndarray  # (N, 28) float32
    goal_reached: bool
    collisions: dict
    route_length: float


_SIM: dict[str, Simulator] = {}  # one simulator per town in each worker


def run_episode(config: CollectConfig, index: int) -> EpisodeResult:
    """Drive episode ``index`` with the noisy expert and return what the camera saw."""
    sim = _SIM.get(config.town)
    if sim is None:
        sim = _SIM[config.town] = Simulator(
            config.town, world=WorldConfig(min_route_length=config.min_route_length)
        )
    weather = config.weathers[index % len(config.weathers)]
    cars, peds = config.traffic()
    obs = sim.reset(seed=config.seed + index, n_vehicles=cars, n_pedestrians=peds, weather=weather)
    expert = sim.expert()
    noise = SteerNoise(sim.world.rngs["noise"], config.noise, sim.world.cfg.dt)
    limit = min(config.max_frames, int(time_budget(obs.info["route_length"]) / sim.world.cfg.dt))
    rgb, targets = [], []
    for _ in range(limit):
        clean = expert(obs)
        applied = noise(clean, obs.speed)
        rgb.append(obs.frame)
        targets.append(targets_row(obs.info, sim.world, clean, applied, noise.active))
        obs = sim.step(applied)
        if obs.info["goal_reached"] or obs.info["collided"]:
            break
    return EpisodeResult(
        index,
        weather,
        np.stack(rgb),
        np.stack(targets),
        bool(obs.info["goal_reached"]),
        dict(obs.info["collisions"]),
        float(obs.info["route_length"]),
    )


def _worker(args: tuple[CollectConfig, int]) -> EpisodeResult:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return run_episode(*args)


@dataclass
class CollectSummary:
    files: list[Path]
    frames: int
    episodes: int
    goals_reached: int
    collisions: dict


def collect(config: CollectConfig, out_dir: str | Path, progress: bool = True) -> CollectSummary:
    """Record ``config.episodes`` episodes into ``out_dir`` (``data_00000.h5``, ...)."""

    writer = CILWriter(out_dir)
    jobs = [(config, i) for i in range(config.episodes)]
    bar = progress_bar(
        total=config.episodes, unit="episode", disable=not progress, desc=f"collect {config.town}"
    )
    goals, hits = 0, {"vehicle": 0, "pedestrian": 0, "other": 0}
    if config.workers == 1:
        results = map(_worker, jobs)
        pool = None
    else:
        pool = mp.get_context("spawn").Pool(config.workers)
        results = pool.imap(_worker, jobs)
    try:
        for res in results:
            writer.add(res.rgb, res.targets)
            goals += res.goal_reached
            for k, v in res.collisions.items():
                hits[k] += v
            bar.update(1)
            bar.set_postfix(frames=writer.frames, goals=f"{goals}/{bar.n}", refresh=False)
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    files = writer.close()
    return CollectSummary(files, writer.frames, config.episodes, goals, hits)
