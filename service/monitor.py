"""The service's monitor: a thin thread-safe adapter over ``sncm.monitor``.

The inference worker calls ``observe`` with each served batch; HTTP handlers read (``snapshot``,
``state``) and reset. Inside, each frame goes through the intake (``sncm.monitor.intake``: the
repeated-frame rule, the stationary and agent-share filters of the frame window) to

- the **passage monitor** (``sncm.monitor.live.PassageMonitor``), whose verdicts say whether each
  command is followed, against the bundle's reference (the manifest's ``monitor``; a bundle without
  one gets *uncalibrated* verdicts only), and
- the **frame window** (``sncm.monitor.window``): the seed's live histogram against the prior and its
  D_B, which an operator looks at and which decides nothing.

Every frame left out of the frame window is counted by reason, and every agent's observed /
left-out counts are kept (the most recent ``max_agents``), so one client's flood shows as one
client's in /monitor. Agent ids are not authenticated: a client that invents a new id per request
defeats the share cap; restrict who may reach the service (network policy) where that matters.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque

import numpy as np

from sncm.commands import COMMAND_NAMES, N_COMMANDS
from sncm.errors import BundleError, InvalidInputError
from sncm.manifest import Manifest
from sncm.monitor import IntakeRules, MonitorReference, PassageMonitor, RepeatTracker
from sncm.monitor.window import ANONYMOUS, CommandWindow, consistency_table
from sncm.steering import N_BINS, STEER_HIGH, STEER_LOW, steer_to_bin

SKIP_REASONS = ("stationary", "repeated", "agent_share")
RECENT_SHOWN = 20  # closed passages /monitor lists


class SteeringMonitor:
    """The passage monitor and the four frame windows, thread-safe."""

    def __init__(
        self,
        priors: np.ndarray,
        thresholds: np.ndarray,
        capacity: int,
        min_samples: int,
        *,
        history_points: int = 600,
        history_interval_s: float = 1.0,
        clock=time.time,
        intake: IntakeRules | None = None,
        reference: MonitorReference | None = None,
    ) -> None:
        priors = np.asarray(priors, dtype=np.float64)
        if priors.shape != (N_COMMANDS, N_BINS):
            raise ValueError(f"priors must be ({N_COMMANDS}, {N_BINS}), got {priors.shape}")
        if min_samples > capacity:
            raise ValueError(
                f"min_samples ({min_samples}) > window ({capacity}): no verdict could ever be given"
            )
        self.priors = priors
        self.thresholds = np.asarray(thresholds, dtype=np.float64)
        self.capacity = capacity
        self.min_samples = min_samples
        self.intake = intake or IntakeRules()
        self.table = consistency_table(priors)
        self.passages = PassageMonitor(
            reference,
            gap_s=self.intake.gap_s,
            agent_share=self.intake.agent_share,
            max_agents=self.intake.max_agents,
        )
        self._history_points = history_points
        self._history_interval_s = history_interval_s
        self._clock = clock
        self._lock = threading.Lock()
        self._new_windows()

    @property
    def skip_repeats(self) -> bool:
        return self.intake.skip_repeats

    @classmethod
    def from_manifest(cls, manifest: Manifest, **kwargs) -> SteeringMonitor:
        """Windows of ``manifest.memory_capacity`` with the manifest's priors, drift thresholds and
        passage reference.

        The thresholds are only meaningful for the window they were calibrated on: a manifest whose
        drift window is not its memory capacity, whose min_samples exceed the window, or whose
        thresholds are not positive finite numbers is refused (``BundleError``).
        """
        drift = manifest.drift
        if drift.window != manifest.memory_capacity:
            raise BundleError(
                f"drift thresholds were calibrated for windows of {drift.window} samples but the window is "
                f"memory_capacity = {manifest.memory_capacity}",
                where="manifest.json: drift.window",
            )
        if drift.min_samples > drift.window:
            raise BundleError(
                f"drift.min_samples {drift.min_samples} exceeds the window of {drift.window}: no verdict ever",
                where="manifest.json: drift.min_samples",
            )
        thresholds = np.array([drift.thresholds[name].threshold for name in COMMAND_NAMES])
        if not (np.isfinite(thresholds).all() and (thresholds > 0).all()):
            raise BundleError(
                f"drift thresholds must be positive and finite, got {thresholds.tolist()}",
                where="manifest.json: drift.thresholds",
            )
        priors = np.array([manifest.priors[name] for name in COMMAND_NAMES])
        return cls(
            priors,
            thresholds,
            manifest.memory_capacity,
            drift.min_samples,
            reference=manifest.monitor,
            **kwargs,
        )

    def _new_windows(self) -> None:
        self.windows = [
            CommandWindow(
                self.priors[i],
                self.capacity,
                float(self.thresholds[i]),
                self.min_samples,
                self.intake.agent_share,
            )
            for i in range(N_COMMANDS)
        ]
        self.skipped = dict.fromkeys(SKIP_REASONS, 0)
        self._agent_stats: OrderedDict[str, list[int]] = OrderedDict()  # agent -> [observed, left out]
        self._repeats = RepeatTracker(self.intake.max_agents)
        self.history: list[deque] = [deque(maxlen=self._history_points) for _ in range(N_COMMANDS)]
        self._last_point = -math.inf
        self.started_at = self._clock()
        self.passages.reset()

    def reset(self) -> None:
        """Start a new window for every command (history and passages too)."""
        with self._lock:
            self._new_windows()

    def consistency(self, commands: np.ndarray, steers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per sample: P(requested command | steer) and the (B, 4) posterior over commands."""
        post = self.table[steer_to_bin(steers)]  # (B, 4)
        return post[np.arange(len(commands)), commands], post

    def check_timestamps(self, agents: list[str | None], timestamps: list[float | None]) -> None:
        """``InvalidInputError`` (field ``timestamp``) when a frame's timestamp goes back for its agent,
        within the request or after the agent's latest observed frame: nothing of the request is kept."""
        latest: dict[str, float] = {}
        with self._lock:
            for i, (a, t) in enumerate(zip(agents, timestamps, strict=True)):
                if t is None:
                    continue
                agent = a or ANONYMOUS
                before = latest.get(agent)
                why = (
                    self.passages.timestamp_error(agent, t)
                    if before is None
                    else (f"goes back within the request: {t:g} s after {before:g} s" if t < before else None)
                )
                if why is not None:
                    where = "timestamp" if len(agents) == 1 else f"frames.{i}.timestamp"
                    raise InvalidInputError(why, where=where)
                latest[agent] = t

    def _agent_stat(self, agent: str) -> list[int]:
        stats = self._agent_stats.get(agent)
        if stats is None:
            stats = self._agent_stats[agent] = [0, 0]
            if len(self._agent_stats) > self.intake.max_agents:
                self._agent_stats.popitem(last=False)
        else:
            self._agent_stats.move_to_end(agent)
        return stats

    def observe(
        self,
        commands: np.ndarray,
        steers: np.ndarray,
        speeds: np.ndarray | None = None,
        agents: list[str | None] | None = None,
        digests: list[int] | None = None,
        timestamps: list[float | None] | None = None,
        hints: list[float | None] | None = None,
    ) -> None:
        """Feed each served frame to the passage monitor and (after the intake filters) its command's
        frame window: ``speeds`` [m/s], ``agents`` for the share cap and the accounting, ``digests``
        (one hash per frame) for the repeated-frame rule, ``timestamps`` [s] the clients' simulation
        times and ``hints`` [deg] their route hints (None where not sent)."""
        n = len(commands)
        bins = steer_to_bin(steers).tolist()
        speeds_ = np.asarray(speeds, dtype=np.float64).tolist() if speeds is not None else [math.inf] * n
        agents_ = [a or ANONYMOUS for a in agents] if agents else [ANONYMOUS] * n
        digests_ = digests if digests is not None and self.skip_repeats else [None] * n
        times_ = timestamps if timestamps is not None else [None] * n
        hints_ = hints if hints is not None else [None] * n
        steers_ = np.asarray(steers, dtype=np.float64).tolist()
        rows = zip(
            np.asarray(commands).tolist(),
            bins,
            steers_,
            speeds_,
            agents_,
            digests_,
            times_,
            hints_,
            strict=True,
        )
        with self._lock:
            now = self._clock()
            for c, b, st, v, a, d, ts, h in rows:
                repeated = d is not None and self._repeats.repeated(a, d)
                reason = "stationary" if v < self.intake.frame_min_speed else "repeated" if repeated else None
                w = self.windows[c]
                if reason is None and w.over_share(a):
                    reason = "agent_share"
                stats = self._agent_stat(a)
                if reason is None:
                    w.add(b, a)
                    stats[0] += 1
                else:
                    self.skipped[reason] += 1
                    stats[1] += 1
                self.passages.feed(c, st, v, a, repeated, now, ts, h)
            if now - self._last_point >= self._history_interval_s:
                self._last_point = now
                for i, w in enumerate(self.windows):
                    self.history[i].append((now, w.distance()))

    def _verdicts(self) -> list[dict]:
        self.passages.close_idle(self._clock())
        return [v.to_dict() for v in self.passages.verdicts()]

    def state(self) -> list[dict]:
        """Scalar state per command (for metrics): the verdict, its passages, the frame window."""
        with self._lock:
            verdicts = self._verdicts()
            return [
                {
                    "command": COMMAND_NAMES[i],
                    "samples": w.size,
                    "served": w.served,
                    "distance": w.distance(),
                    "threshold": w.threshold,
                    "distance_above_threshold": w.drifting(),
                    "verdict": verdicts[i]["state"],
                    "drifting": verdicts[i]["state"] == "not_followed",
                    "steering": verdicts[i]["steering"],
                    "interrupted": verdicts[i]["interrupted"],
                    "combined": verdicts[i]["combined"],
                }
                for i, w in enumerate(self.windows)
            ]

    def passage_view(self) -> dict:
        """The passage side of /monitor (call under the lock)."""
        pm = self.passages
        ref = pm.reference
        shown = ("passages", "bounds", "alarm", "interrupted_alarm", "combined_alarm", "unlike_rate_upper")
        return {
            "calibrated": ref is not None,
            "reference": None
            if ref is None
            else {
                "method": ref.method,
                "source": ref.source,
                "vehicle": {
                    "wheelbase_m": ref.rules.wheelbase,
                    "max_steer_deg": ref.rules.max_steer_deg,
                    "frame_s": ref.rules.frame_s,
                    "from": ref.vehicle_source,
                },
                "commands": {k: {x: getattr(v, x) for x in shown} for k, v in ref.commands.items()},
            },
            "rules": pm.rules.to_dict(),
            "window": pm.window,
            "min_passages": pm.min_passages,
            "gap_s": pm.gap_s,
            "timing": pm.timing.view(pm.rules.frame_s),
            "open": pm.open_passages(),
            "counts": {k: dict(zip(COMMAND_NAMES, v, strict=True)) for k, v in pm.counts.items()},
            "recent": [j.to_dict() for j in list(pm.recent)[-RECENT_SHOWN:]],
        }

    def _command_view(self, i: int, w: CommandWindow, v: dict) -> dict:
        return {
            "verdict": v["state"],
            "drifting": v["state"] == "not_followed",
            "steering": v["steering"],
            "interrupted": v["interrupted"],
            "combined": v["combined"],
            "samples": w.size,
            "served": w.served,
            "capacity": w.capacity,
            "min_samples": w.min_samples,
            "distance": w.distance(),
            "threshold": w.threshold,
            "distance_above_threshold": w.drifting(),
            "mean_steer": w.mean_steer(),
            "histogram": w.histogram().round(6).tolist(),
            "prior": self.priors[i].round(6).tolist(),
            "history": [[round(t, 3), d] for t, d in self.history[i]],
        }

    def snapshot(self) -> dict:
        """Everything /monitor and the dashboard show, as plain JSON types."""
        with self._lock:
            verdicts = self._verdicts()
            commands = {
                COMMAND_NAMES[i]: self._command_view(i, w, verdicts[i]) for i, w in enumerate(self.windows)
            }
            top = sorted(self._agent_stats.items(), key=lambda kv: -(kv[1][0] + kv[1][1]))[:RECENT_SHOWN]
            return {
                "window": self.capacity,
                "min_samples": self.min_samples,
                "started_at": self.started_at,
                "filters": {
                    "min_speed_ms": self.intake.frame_min_speed,
                    "agent_share": self.intake.agent_share,
                    "skip_repeats": self.intake.skip_repeats,
                },
                "left_out": dict(self.skipped),
                "agents": [
                    {
                        "agent": a,
                        "observed": obs,
                        "left_out": out,
                        "in_window": {COMMAND_NAMES[i]: w.held(a) for i, w in enumerate(self.windows)},
                    }
                    for a, (obs, out) in top
                ],
                "bins": {"n": N_BINS, "low": STEER_LOW, "high": STEER_HIGH},
                "passages": self.passage_view(),
                "commands": commands,
            }
