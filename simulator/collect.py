"""Collecting demonstrations: the noisy expert drives episodes and the frames go to CIL files.

With ``CollectConfig.policy`` (a bundle folder) collection is DAgger-style (Ross et al. 2011): the
*policy* drives, through the same post-processing as the benchmark, and every frame is labelled
with what the clean expert would do there. So the data holds the states the policy itself gets
into (the drift before a left turn, a car stopped where it should go) with the expert's answer to
them -- the covariate shift that noise injection only samples. The expert takes over for
``TakeoverConfig.seconds`` when the car strays more than ``deviation`` metres from the route, runs
onto the sidewalk, or stands still for ``stall_seconds`` where the expert would drive, so an
episode keeps moving along its route instead of ending at the first mistake (labels are recorded
during take-overs too). A collision ends the episode, as for the expert.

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
from sncm.simulator.expert import EXPERT_PRESETS, NoiseConfig, SteerNoise
from sncm.simulator.kinematics import Control, vehicle_params
from sncm.simulator.recorder import CILWriter, recording_attrs, targets_row
from sncm.simulator.routes import time_budget
from sncm.simulator.simulator import Simulator
from sncm.simulator.weather import get_weather
from sncm.simulator.world import WorldConfig

# CoRL2017's traffic: 20 cars and 50 pedestrians in Town01, 15 and 50 in Town02; the network towns
# get town01's density per km of road (20 and 50 on its 1.88 km): 1.82 km and 2.00 km of road.
DEFAULT_TRAFFIC = {"town01": (20, 50), "town02": (15, 50), "curves01": (19, 48), "curves02": (21, 53)}


@dataclass(frozen=True)
class TakeoverConfig:
    """When the expert takes the wheel from the policy during DAgger collection, and for how long."""

    deviation: float = 1.0  # [m] from the route's centre line (a lane is ~4 m wide, the car 2 m)
    off_road: float = 0.2  # share of the car on the sidewalk or grass
    stall_seconds: float = 2.0  # [s] stopped (< 0.5 m/s) while the expert asks for throttle
    seconds: float = 3.0  # [s] the expert drives, then hands back
    # [s] time to collision with the car or pedestrian ahead on the route (free gap / own speed)
    # below which the expert takes over, so "about to hit something" states get the expert's braking
    # as labels instead of ending the episode; None: no such take-over (the recipe before NoCrash)
    ttc_seconds: float | None = None
    # the expert brakes at least this much harder than the policy (brake in [0, 1], the car above
    # 1 m/s): a junction it must yield at, a turn taken too fast, a car it brakes for too gently --
    # SafeDAgger's "the policy and the expert disagree" rule on the output the policy gets wrong in
    # traffic. None: no such take-over (the recipes before NoCrash's second)
    brake_gap: float | None = None

    def __post_init__(self) -> None:
        for name in ("deviation", "off_road", "stall_seconds", "seconds"):
            if not getattr(self, name) > 0:
                raise InvalidInputError(f"must be > 0, got {getattr(self, name)}", where=f"takeover.{name}")
        if self.ttc_seconds is not None and not self.ttc_seconds > 0:
            raise InvalidInputError(f"must be > 0, got {self.ttc_seconds}", where="takeover.ttc_seconds")
        if self.brake_gap is not None and not 0 < self.brake_gap <= 1:
            raise InvalidInputError(f"must be in (0, 1], got {self.brake_gap}", where="takeover.brake_gap")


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
    policy: Path | None = None  # a bundle folder: DAgger collection (the policy drives, the expert labels)
    takeover: TakeoverConfig = field(default_factory=TakeoverConfig)
    avoid_stopping: bool = True  # the policy's post-processing, as sncm-bench applies it
    expert: str = "default"  # the demonstrator and labeller (sncm.simulator.expert.EXPERT_PRESETS)
    vehicle: str = "car"  # the ego vehicle (sncm.simulator.kinematics.VEHICLES)
    dt: float = 0.1  # [s] control period: 0.1 is 10 Hz, 0.05 20 Hz
    dt_jitter: float = 0.0  # each step lasts dt * (1 +- up to this) (WorldConfig.dt_jitter)

    def __post_init__(self) -> None:
        if self.episodes <= 0:
            raise InvalidInputError(f"must be > 0, got {self.episodes}", where="episodes")
        if self.workers <= 0:
            raise InvalidInputError(f"must be > 0, got {self.workers}", where="workers")
        if self.policy is not None:
            object.__setattr__(self, "policy", Path(self.policy))
            if not (self.policy / "manifest.json").is_file():
                raise InvalidInputError(
                    "not a bundle folder (no manifest.json)", where=f"policy {self.policy.name}"
                )
        vehicle_params(self.vehicle)  # raises on an unknown name
        if not 0.0 < self.dt <= 0.5:
            raise InvalidInputError(f"must be in (0, 0.5] s, got {self.dt}", where="dt")
        if not 0.0 <= self.dt_jitter < 1.0:
            raise InvalidInputError(f"must be in [0, 1), got {self.dt_jitter}", where="dt_jitter")
        if self.expert not in EXPERT_PRESETS:
            raise InvalidInputError(
                f"unknown preset {self.expert!r}; presets: {', '.join(EXPERT_PRESETS)}", where="expert"
            )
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
    policy_frames: int = 0  # frames the policy drove (DAgger collection)
    takeovers: int = 0  # times the expert took the wheel


_SIM: dict[tuple, Simulator] = {}  # one simulator per town and world settings in each worker
_POLICY: dict[Path, object] = {}  # one loaded bundle per worker


class PolicyDriver:
    """The bundle's action for an observation, post-processed as ``sncm-bench`` does (in process)."""

    def __init__(self, bundle: Path, avoid_stopping: bool = True) -> None:
        from sncm.driving import DrivingAgent, PostProcessConfig
        from sncm.runtime import BundleRunner, RuntimeOptions

        runner = _POLICY.get(bundle)
        if runner is None:
            runner = _POLICY[bundle] = BundleRunner.load(bundle, RuntimeOptions(backend="onnxruntime"))
        self.runner = runner
        self.predicted_speed: float | None = None
        self.agent = DrivingAgent(self, PostProcessConfig(avoid_stopping=avoid_stopping))

    def act(self, frame: np.ndarray, speed: float, command) -> tuple[float, float, float]:
        actions, predicted = self.runner.act_full(frame[None], np.array([speed]), np.array([int(command)]))
        self.predicted_speed = None if predicted is None else float(predicted[0])
        return tuple(float(v) for v in actions[0])

    def __call__(self, obs) -> Control:
        return self.agent.sim_control(obs.frame, obs.speed, obs.command)


class Takeover:
    """Decides, step by step, whether the policy or the expert drives (``TakeoverConfig``)."""

    def __init__(self, cfg: TakeoverConfig, dt: float) -> None:
        self.cfg = cfg
        self.stall_steps = max(1, round(cfg.stall_seconds / dt))
        self.hold_steps = max(1, round(cfg.seconds / dt))
        self.expert_left = 0  # steps of expert driving still to go
        self.stalled = 0  # steps the car has stood while the expert wanted to move
        self.count = 0
        self.ttc_count = 0  # of ``count``: take-overs for a short time to collision
        self.brake_count = 0  # of ``count``: take-overs where the policy brakes far less than the expert

    def expert_drives(
        self,
        deviation: float,
        off_road: float,
        speed: float,
        expert: Control,
        gap: float = float("inf"),
        policy: Control | None = None,
    ) -> bool:
        """``gap``: the free distance [m] to the car or pedestrian ahead on the route (``Expert.gap_ahead``);
        ``policy``: what the policy would do this step (for ``brake_gap``)."""
        cfg = self.cfg
        wants_to_move = expert.throttle > 0.2 and expert.brake == 0.0
        self.stalled = self.stalled + 1 if (speed < 0.5 and wants_to_move) else 0
        close = cfg.ttc_seconds is not None and speed > 0.5 and max(gap, 0.0) / speed < cfg.ttc_seconds
        under_brakes = (
            cfg.brake_gap is not None
            and policy is not None
            and speed > 1.0
            and expert.brake - policy.brake >= cfg.brake_gap
        )
        if self.expert_left == 0 and (
            deviation > cfg.deviation
            or off_road > cfg.off_road
            or self.stalled >= self.stall_steps
            or close
            or under_brakes
        ):
            self.expert_left, self.stalled = self.hold_steps, 0
            self.count += 1
            self.ttc_count += bool(close)
            self.brake_count += bool(under_brakes and not close)
        if self.expert_left > 0:
            self.expert_left -= 1
            return True
        return False


def run_episode(config: CollectConfig, index: int, policy=None) -> EpisodeResult:
    """Drive episode ``index`` (the noisy expert, or the policy with expert labels when
    ``config.policy`` is set) and return what the camera saw. ``policy``: a callable
    ``Observation -> Control`` to drive instead of ``config.policy``'s bundle."""
    key = (config.town, config.min_route_length, config.vehicle, config.dt, config.dt_jitter)
    sim = _SIM.get(key)
    if sim is None:
        sim = _SIM[key] = Simulator(config.town, world=world_config(config))
    weather = config.weathers[index % len(config.weathers)]
    cars, peds = config.traffic()
    obs = sim.reset(seed=config.seed + index, n_vehicles=cars, n_pedestrians=peds, weather=weather)
    expert = sim.expert(EXPERT_PRESETS[config.expert])
    noise = SteerNoise(sim.world.rngs["noise"], config.noise, sim.world.cfg.dt)
    limit = min(config.max_frames, int(time_budget(obs.info.route_length) / sim.world.cfg.dt))
    if policy is None and config.policy is not None:
        policy = PolicyDriver(config.policy, config.avoid_stopping)
    takeover = Takeover(config.takeover, sim.world.cfg.dt)
    rgb, targets = [], []
    policy_frames = 0
    for _ in range(limit):
        clean = expert(obs)
        gap = expert.gap_ahead() if config.takeover.ttc_seconds is not None else float("inf")
        # the policy's action first when a take-over rule compares it with the expert's
        proposed = policy(obs) if policy is not None and config.takeover.brake_gap is not None else None
        if policy is not None and not takeover.expert_drives(
            _deviation(sim.world), obs.info.off_road, obs.speed, clean, gap, proposed
        ):
            applied = proposed if proposed is not None else policy(obs)
            policy_frames += 1
            noise.active = False
        else:
            applied = noise(clean, obs.speed)
        rgb.append(obs.frame)
        targets.append(targets_row(obs.info, sim.world, clean, applied, noise.active))
        obs = sim.step(applied)
        if obs.info.goal_reached or obs.info.collided:
            break
    return EpisodeResult(
        index,
        weather,
        np.stack(rgb),
        np.stack(targets),
        bool(obs.info.goal_reached),
        dict(obs.info.collisions),
        float(obs.info.route_length),
        policy_frames,
        takeover.count,
    )


def world_config(config: CollectConfig) -> WorldConfig:
    """The simulation settings a collection drives with."""
    return WorldConfig(
        min_route_length=config.min_route_length,
        vehicle=config.vehicle,
        dt=config.dt,
        dt_jitter=config.dt_jitter,
    )


def _deviation(world) -> float:
    """Distance [m] from the ego to its route's centre line."""
    return float(world.route.project(world.ego.x, world.ego.y, world.route_index)[1])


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
    policy_frames: int = 0
    takeovers: int = 0


def collect(config: CollectConfig, out_dir: str | Path, progress: bool = True) -> CollectSummary:
    """Record ``config.episodes`` episodes into ``out_dir`` (``data_00000.h5``, ...)."""

    writer = CILWriter(out_dir, attrs=recording_attrs(world_config(config)))
    jobs = [(config, i) for i in range(config.episodes)]
    bar = progress_bar(
        total=config.episodes, unit="episode", disable=not progress, desc=f"collect {config.town}"
    )
    goals, hits = 0, {"vehicle": 0, "pedestrian": 0, "other": 0}
    policy_frames = takeovers = 0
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
            policy_frames += res.policy_frames
            takeovers += res.takeovers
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
    return CollectSummary(files, writer.frames, config.episodes, goals, hits, policy_frames, takeovers)
