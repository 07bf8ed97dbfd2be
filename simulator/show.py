"""Pictures of an episode for a person to look at: a strip (PNG) or animation (GIF) of camera
frames with the command and controls written on them, and a top-down map of the town with the
route, the path driven and the exit taken at each junction. Drawing only (matplotlib, Pillow).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sncm.simulator.kinematics import Control
from sncm.simulator.roadmap import _DIRECTIONS, GRASS, JUNCTION, LANE_E, LANE_N, LANE_S, LANE_W, SIDEWALK

MAP_COLOURS = {
    GRASS: (0.36, 0.5, 0.27),
    SIDEWALK: (0.72, 0.7, 0.66),
    JUNCTION: (0.3, 0.3, 0.32),
    LANE_E: (0.36, 0.36, 0.38),
    LANE_W: (0.36, 0.36, 0.38),
    LANE_N: (0.36, 0.36, 0.38),
    LANE_S: (0.36, 0.36, 0.38),
}


@dataclass
class EpisodeLog:
    """What ``drive`` saw and did, step by step."""

    frames: list[np.ndarray] = field(default_factory=list)
    controls: list[Control] = field(default_factory=list)
    commands: list[str] = field(default_factory=list)
    speeds: list[float] = field(default_factory=list)
    path: list[tuple[float, float]] = field(default_factory=list)
    infos: list = field(default_factory=list)  # StepInfo per step


def drive(sim, policy, steps: int, **reset_kwargs) -> EpisodeLog:
    """Run ``policy(observation) -> Control`` for up to ``steps`` steps after ``sim.reset(**reset_kwargs)``."""
    log = EpisodeLog()
    obs = sim.reset(**reset_kwargs)
    for _ in range(steps):
        control = Control.of(policy(obs))
        log.frames.append(obs.frame if obs.frame is not None else sim.render())
        log.controls.append(control)
        log.commands.append(obs.command.label)
        log.speeds.append(obs.speed)
        log.path.append(obs.info.position)
        log.infos.append(obs.info)
        obs = sim.step(control)
        if obs.info.goal_reached or obs.info.collided:
            break
    log.infos.append(obs.info)
    log.path.append(obs.info.position)
    return log


def _label(log: EpisodeLog, i: int) -> str:
    c = log.controls[i]
    return f"t={0.1 * i:.1f}s {log.commands[i]}  {log.speeds[i] * 3.6:.0f} km/h\nsteer {c.steer:+.2f} thr {c.throttle:.2f} brk {c.brake:.2f}"


def save_strip(
    log: EpisodeLog, path: str | Path, every: int = 10, cols: int = 5, max_panels: int = 30
) -> Path:
    """A grid of every ``every``-th frame with its command, speed and controls; a bar shows the steer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = list(range(0, len(log.frames), max(1, every)))[:max_panels]
    rows = -(-len(idx) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 3.2, rows * 1.75), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, i in zip(axes.ravel(), idx, strict=False):
        ax.imshow(log.frames[i])
        steer = log.controls[i].steer
        ax.plot([100, 100 + 90 * steer], [84, 84], color="yellow" if abs(steer) < 1 else "red", lw=3)
        ax.set_title(_label(log, i), fontsize=6.5, loc="left")
    fig.tight_layout(pad=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def save_gif(log: EpisodeLog, path: str | Path, every: int = 1, scale: int = 3, fps: int = 10) -> Path:
    """An animation of the frames (upscaled ``scale`` times) with the command and controls written on."""
    from PIL import Image, ImageDraw

    images = []
    for i in range(0, len(log.frames), max(1, every)):
        img = Image.fromarray(log.frames[i]).resize((200 * scale, 88 * scale), Image.NEAREST)
        d = ImageDraw.Draw(img)
        d.rectangle([0, 0, 200 * scale, 24], fill=(0, 0, 0))
        d.text((4, 2), _label(log, i).replace("\n", "   "), fill=(255, 255, 255))
        steer = log.controls[i].steer
        mid = 100 * scale
        d.rectangle(
            [
                min(mid, mid + 90 * scale * steer),
                88 * scale - 8,
                max(mid, mid + 90 * scale * steer),
                88 * scale - 2,
            ],
            fill=(255, 220, 0),
        )
        images.append(img)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 * every / fps), loop=0)
    return path


def save_map(town, route, log: EpisodeLog | None, path: str | Path, title: str = "") -> Path:
    """Top-down map: surfaces, the planned route (blue), the path driven (red), start and goal, and
    at each junction passed the command given and the exit taken."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rm = town.roadmap
    lut = np.array([MAP_COLOURS.get(k, MAP_COLOURS[LANE_E]) for k in range(len(_DIRECTIONS))])
    g = rm.grid
    extent = (g.x0, g.x0 + g.width * g.res, g.y0, g.y0 + g.height * g.res)
    fig, ax = plt.subplots(figsize=(10, 10 * (extent[3] - extent[2]) / (extent[1] - extent[0]) + 0.6))
    ax.imshow(lut[rm.labels], origin="lower", extent=extent, interpolation="nearest")
    for x, y in town.decor.trees:
        ax.plot(x, y, ".", color=(0.15, 0.35, 0.12), ms=2)
    for x0, y0, x1, y1 in town.decor.buildings:
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color=(0.55, 0.45, 0.4), alpha=0.8))
    ax.plot(route.xy[:, 0], route.xy[:, 1], "-", color="deepskyblue", lw=2, label="route")
    if log is not None and log.path:
        p = np.array(log.path)
        ax.plot(p[:, 0], p[:, 1], "-", color="red", lw=1.2, label="driven")
        for e in log.infos[-1].junctions:
            c = town.layout.nodes[e.node]
            colour = "red" if e.mismatch else "white"
            ax.annotate(
                f"{e.command.label}->{e.exit.value}",
                c,
                color=colour,
                fontsize=7,
                ha="center",
                bbox={"fc": (0, 0, 0, 0.5), "ec": "none"},
            )
    ax.plot(*route.xy[0], "o", color="lime", ms=8, label="start")
    ax.plot(*route.xy[-1], "*", color="gold", ms=12, label="goal")
    for n, name in enumerate(town.layout.node_names):
        ax.text(*(town.layout.nodes[n] + 11), name, fontsize=6, color="black")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    ax.set_title(title or f"{town.name}: route {route.length:.0f} m")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
