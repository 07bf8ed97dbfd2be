"""Small synthetic CIL-format datasets: for tests, the demo's smoke runs, and checking a reader.

Each frame is a crude road seen from the car: green ground, grey sky, a grey road whose far end
(the vanishing point) sits left or right of the image centre by the expert's steering, with a
dashed centre line. A model can therefore read the steer from the frame in a few hundred steps,
which is what tests of drift, parity and export need ("frames that make the model steer right").
Per-command steering distributions differ as in real data: follow_lane and straight near 0, left
negative, right positive.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sncm import cil
from sncm.commands import Command
from sncm.frame import FRAME_HEIGHT, FRAME_WIDTH, KMH_PER_MS

HORIZON_ROW = 30  # [px] first road row
# (mean, std) of the expert steer per command
STEER_BY_COMMAND: dict[Command, tuple[float, float]] = {
    Command.FOLLOW_LANE: (0.0, 0.06),
    Command.LEFT: (-0.45, 0.15),
    Command.RIGHT: (0.45, 0.15),
    Command.STRAIGHT: (0.0, 0.03),
}
# Share of left/right frames that are the approach to the junction, where the expert still follows
# the road whichever way it bends: so a turn branch learns to read the road too, and a frame whose
# road bends right makes even the left branch steer right (what the service's drift tests send).
APPROACH_SHARE = 0.3
APPROACH_STEER = (0.0, 0.3)  # (mean, std)


@dataclass(frozen=True)
class SyntheticSpec:
    """What ``write_synthetic_dataset`` writes."""

    n_files: int = 2
    frames_per_file: int = cil.FRAMES_PER_FILE
    seed: int = 0
    quirks: bool = False  # add negative / >90 km/h speeds, REACH_GOAL commands and noise frames

    def __post_init__(self) -> None:
        if self.n_files <= 0:
            raise ValueError(f"SyntheticSpec.n_files must be > 0, got {self.n_files}")
        if not 0 < self.frames_per_file <= cil.FRAMES_PER_FILE:
            raise ValueError(f"SyntheticSpec.frames_per_file must be in 1..{cil.FRAMES_PER_FILE}")


def render_road(steer: float, rng: np.random.Generator | None = None) -> np.ndarray:
    """A (88, 200, 3) uint8 frame whose road bends toward ``steer`` (negative = left)."""
    rows = np.arange(FRAME_HEIGHT, dtype=np.float32)[:, None]  # (88, 1)
    cols = np.arange(FRAME_WIDTH, dtype=np.float32)[None, :]  # (1, 200)
    depth = np.clip((rows - HORIZON_ROW) / (FRAME_HEIGHT - HORIZON_ROW), 0.0, 1.0)  # 0 far .. 1 near
    centre = FRAME_WIDTH / 2 + steer * 90.0 * (1.0 - depth) ** 1.5
    half = 6.0 + 70.0 * depth
    on_road = (np.abs(cols - centre) < half) & (rows >= HORIZON_ROW)
    on_line = on_road & (np.abs(cols - centre) < 0.6 + 1.5 * depth) & ((rows.astype(int) // 4) % 2 == 0)
    img = np.empty((FRAME_HEIGHT, FRAME_WIDTH, 3), dtype=np.float32)
    img[:] = (150, 160, 175)  # sky
    img[rows[:, 0] >= HORIZON_ROW] = (70, 120, 60)  # ground
    img[on_road] = (95, 95, 100)
    img[on_line] = (235, 225, 120)
    if rng is not None:
        img += rng.normal(0.0, 4.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def synthetic_targets(commands: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N, 28) CIL targets for the given commands: expert action, speed in km/h, command code."""
    n = len(commands)
    t = np.zeros((n, cil.N_TARGETS), dtype=np.float32)
    for cmd, (mu, sd) in STEER_BY_COMMAND.items():
        sel = commands == int(cmd)
        steer = rng.normal(mu, sd, sel.sum())
        if cmd in (Command.LEFT, Command.RIGHT):
            approach = rng.random(sel.sum()) < APPROACH_SHARE
            steer[approach] = rng.normal(*APPROACH_STEER, approach.sum())
        t[sel, cil.STEER] = np.clip(steer, -1, 1)
        t[sel, cil.COMMAND] = cmd.cil_code
    speed_ms = rng.uniform(0.0, 9.0, n)
    t[:, cil.SPEED_KMH] = speed_ms * KMH_PER_MS
    t[:, cil.GAS] = np.where(speed_ms < 7.0, 0.6, 0.2)
    t[:, cil.BRAKE] = np.where(speed_ms > 8.5, 0.3, 0.0)
    t[:, cil.STEER_NOISE : cil.BRAKE_NOISE + 1] = t[:, cil.STEER : cil.BRAKE + 1]
    t[:, cil.GAME_TIME] = np.arange(n) * 100.0  # [ms] at 10 Hz
    t[:, cil.PLATFORM_TIME] = t[:, cil.GAME_TIME]
    t[:, cil.CAMERA] = 1.0
    return t


def _add_quirks(t: np.ndarray, rng: np.random.Generator) -> None:
    n = len(t)
    pick = rng.permutation(n)
    t[pick[0], cil.SPEED_KMH] = -2.5  # negative speeds exist in the real set
    t[pick[1], cil.SPEED_KMH] = 120.0  # and some above 90 km/h
    t[pick[2], cil.COMMAND] = 0.0  # REACH_GOAL
    noisy = pick[3 : 3 + max(1, n // 10)]
    t[noisy, cil.NOISE_FLAG] = 1.0
    t[noisy, cil.STEER_NOISE] = np.clip(t[noisy, cil.STEER] + 0.3, -1, 1)


def write_synthetic_dataset(out_dir: str | Path, spec: SyntheticSpec | None = None) -> list[Path]:
    """Write ``spec.n_files`` CIL files into ``out_dir``; commands are balanced within each file."""
    spec = spec or SyntheticSpec()
    rng = np.random.default_rng(spec.seed)
    out = Path(out_dir)
    paths = []
    for i in range(spec.n_files):
        n = spec.frames_per_file
        commands = rng.permutation(np.arange(n) % 4)
        targets = synthetic_targets(commands, rng)
        if spec.quirks:
            _add_quirks(targets, rng)
        rgb = np.stack([render_road(float(s), rng) for s in targets[:, cil.STEER]])
        paths.append(
            cil.write_cil_file(out / cil.file_name(i), rgb, targets, allow_short=n < cil.FRAMES_PER_FILE)
        )
    return paths


def passage_steers(command: Command, frames: int, rng: np.random.Generator) -> np.ndarray:
    """The expert's steer through one passage of ``command``: near 0 for follow_lane and straight; for
    a turn an approach near 0, a turn of about 0.45 toward the command's side, and straightening."""
    if command in (Command.FOLLOW_LANE, Command.STRAIGHT):
        return np.clip(rng.normal(0.0, 0.03, frames), -1, 1)
    t = np.linspace(0.0, 1.0, frames)
    peak = rng.uniform(0.38, 0.5) * (-1.0 if command is Command.LEFT else 1.0)
    return np.clip(peak * np.exp(-(((t - 0.6) / 0.15) ** 2)) + rng.normal(0.0, 0.02, frames), -1, 1)


def write_passage_episodes(
    out_dir: str | Path,
    episodes: int = 24,
    seed: int = 0,
    turn_frames: int = 50,
    lane_frames: int = 40,
    render: bool = True,
) -> list[Path]:
    """Episodes shaped like driving (follow_lane, a junction command, follow_lane, ...), one per CIL
    file (at most 200 frames), game time restarting at 0 in each: demonstrations the monitor's
    passage reference can be built from. Every frame's road bends with its steer, as in
    ``write_synthetic_dataset``; ``render=False`` writes black frames (the reference reads only the
    targets)."""
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    paths = []
    turns = (Command.LEFT, Command.RIGHT, Command.STRAIGHT)
    for e in range(episodes):
        cmds = [
            Command.FOLLOW_LANE,
            turns[e % 3],
            Command.FOLLOW_LANE,
            turns[(e + 1) % 3],
            Command.FOLLOW_LANE,
        ]
        steer, code = [], []
        for c in cmds:
            n = lane_frames if c is Command.FOLLOW_LANE else turn_frames
            steer.append(passage_steers(c, n, rng))
            code += [c.cil_code] * n
        s = np.concatenate(steer)[: cil.FRAMES_PER_FILE]
        n = len(s)
        t = np.zeros((n, cil.N_TARGETS), dtype=np.float32)
        t[:, cil.STEER] = s
        t[:, cil.COMMAND] = code[:n]
        t[:, cil.SPEED_KMH] = rng.uniform(4.0, 7.0, n) * KMH_PER_MS
        t[:, cil.GAS] = 0.4
        t[:, cil.STEER_NOISE : cil.BRAKE_NOISE + 1] = t[:, cil.STEER : cil.BRAKE + 1]
        t[:, cil.GAME_TIME] = np.arange(n) * 100.0
        t[:, cil.PLATFORM_TIME] = t[:, cil.GAME_TIME]
        t[:, cil.CAMERA] = 1.0
        if render:
            rgb = np.stack([render_road(float(x), rng) for x in s])
        else:
            rgb = np.zeros((n, FRAME_HEIGHT, FRAME_WIDTH, 3), dtype=np.uint8)
        paths.append(cil.write_cil_file(out / cil.file_name(e), rgb, t, allow_short=n < cil.FRAMES_PER_FILE))
    return paths
