"""Per-command steering monitor: passage verdicts (is the command followed?) and the frame window.

The **verdict** comes from passages (``sncm.passages.PassageMonitor``): each agent's contiguous run of
one command is one observation, measured by its steering peaks and compared with the
demonstrations' passages of the same command (the bundle manifest's ``monitor`` reference). A
command is *not followed* when enough of its recent passages are unlike every demonstration, or
when its passages' frames are frozen or stalled (what the filters below leave out has a verdict of
its own); *following* when enough passages were judged and no alarm is up; else no verdict yet.
A bundle without a reference (manifest format 1 or 2) gets *uncalibrated* verdicts only.

The **frame window** below (the seed's statistic) stays as what an operator looks at: the live
histogram of served steers against the prior and its D_B. Its threshold (the exporter's
calibration on the model's own validation outputs) is shown, and ``distance_above_threshold`` says
whether D_B exceeds it, but it no longer decides anything: on the project's own traffic it did
not rank policies by command following (see the service README).

For each command the window holds the bins of the last N served steers (N = the manifest's memory
capacity) and their counts, plus the running sum S = sum_i sqrt(c_i q_i) over bins, where q is the
prior. Adding or evicting one steer changes one count, so S moves by sqrt(q_b)(sqrt(c+1) - sqrt(c)):
O(1) per request. The Bhattacharyya coefficient of the normalised window is then S / sqrt(n), and
D_B = -ln BC as ``sncm.steering`` defines it (same floor). S is recomputed exactly once per N adds
so float error cannot build up (amortised O(200 / N) per add).

What enters a window (``SteeringMonitor.observe``), so that no single client can push a command into
"drifting" and ordinary closed-loop traffic does not cry wolf:

- frames at speed below ``min_speed`` are left out: a car standing at a junction or behind traffic
  sends a near-constant steer for seconds, which says nothing about how the command is followed;
- a frame byte-identical to the same agent's previous frame is left out (a repeated frame is one
  observation, however often it is sent);
- one agent (``agent_id``; requests without one share the ``anonymous`` key) holding more than
  ``agent_share`` (at least one half) of a full window that other agents also feed is left out
  until the others' samples push its old ones out. A flood from one client therefore holds about
  that share and no more once another agent sends traffic, whatever its rate; the window still
  fills (nothing is refused below capacity) and a lone agent is not capped.

Every sample left out is counted by reason, and every agent's observed / left-out counts are kept
(the most recent ``MAX_AGENTS`` agents), so one client's flood shows as one client's in /monitor.
Agent ids are not authenticated: a client that invents a new id per request defeats the share cap;
restrict who may reach the service (network policy) where that matters.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field

import numpy as np

from sncm.commands import COMMAND_NAMES, N_COMMANDS
from sncm.errors import BundleError
from sncm.manifest import Manifest
from sncm.passages import PassageMonitor
from sncm.steering import BC_FLOOR, BIN_CENTERS, N_BINS, STEER_HIGH, STEER_LOW, steer_to_bin

ANONYMOUS = "anonymous"
MAX_AGENTS = 1024  # agents whose counts and last frame are remembered (least recently seen dropped)
SKIP_REASONS = ("stationary", "repeated", "agent_share")


def consistency_table(priors: np.ndarray) -> np.ndarray:
    """(200, 4) P(command | steer bin) under the priors (4, 200), with equal prior odds per command.

    Equal odds because the service must not assume the traffic mix of the training set; a bin no
    prior covers gives each command 1/4.
    """
    p = np.asarray(priors, dtype=np.float64).T  # (200, 4)
    total = p.sum(axis=1, keepdims=True)
    return np.where(total > 0, p / np.where(total > 0, total, 1.0), 1.0 / N_COMMANDS)


@dataclass
class CommandWindow:
    """One command's FIFO of steer bins with its counts and running sum S (see the module doc)."""

    prior: np.ndarray  # (200,) sums to 1
    capacity: int  # N [samples]
    threshold: float  # D_B above which the command drifts
    min_samples: int  # no verdict below this many samples
    agent_share: float = 1.0  # most of the window one agent may hold while others are in it
    _ring: list[int] = field(init=False, repr=False)
    _ring_agent: list[str] = field(init=False, repr=False)
    _agents: dict[str, int] = field(init=False, repr=False)  # agent -> samples it holds in the window
    _counts: list[int] = field(init=False, repr=False)
    _sqrt_q: list[float] = field(init=False, repr=False)
    _sqrt_n: list[float] = field(init=False, repr=False)
    _head: int = field(default=0, init=False)
    _size: int = field(default=0, init=False)
    _s: float = field(default=0.0, init=False)
    _adds_since_exact: int = field(default=0, init=False)
    served: int = field(default=0, init=False)  # since the last reset

    def __post_init__(self) -> None:
        if self.capacity <= 0:
            raise ValueError(f"CommandWindow.capacity must be > 0, got {self.capacity}")
        if self.prior.shape != (N_BINS,):
            raise ValueError(f"CommandWindow.prior must have {N_BINS} bins, got {self.prior.shape}")
        self._ring = [0] * self.capacity
        self._ring_agent = [""] * self.capacity
        self._agents = {}
        self._cap = max(1, int(self.agent_share * self.capacity))
        self._counts = [0] * N_BINS
        self._sqrt_q = np.sqrt(self.prior).tolist()
        self._sqrt_n = np.sqrt(np.arange(self.capacity + 2, dtype=np.float64)).tolist()

    @property
    def size(self) -> int:
        return self._size

    def over_share(self, agent: str) -> bool:
        """True when ``agent``'s sample must not enter: the window is full, other agents are in it,
        and ``agent`` holds more than its share. Below capacity nothing is refused (the window
        fills); a lone agent is never refused; and with a share of at least one half at most one
        agent can be over it, so some agent can always add and the window never freezes."""
        if self._size < self.capacity:
            return False
        return self._cap < self.held(agent) < self._size

    def add(self, b: int, agent: str = ANONYMOUS) -> None:
        """Record one served steer's bin, evicting the oldest when the window is full."""
        if self._size == self.capacity:
            old = self._ring[self._head]
            c = self._counts[old]
            self._s += self._sqrt_q[old] * (self._sqrt_n[c - 1] - self._sqrt_n[c])
            self._counts[old] = c - 1
            gone = self._ring_agent[self._head]
            left = self._agents[gone] - 1
            if left:
                self._agents[gone] = left
            else:
                del self._agents[gone]
        else:
            self._size += 1
        self._agents[agent] = self._agents.get(agent, 0) + 1
        self._ring_agent[self._head] = agent
        c = self._counts[b]
        self._s += self._sqrt_q[b] * (self._sqrt_n[c + 1] - self._sqrt_n[c])
        self._counts[b] = c + 1
        self._ring[self._head] = b
        self._head = (self._head + 1) % self.capacity
        self.served += 1
        self._adds_since_exact += 1
        if self._adds_since_exact >= self.capacity:
            self._s = self.exact_sum()

    def agents(self) -> dict[str, int]:
        """Samples each agent holds in the window."""
        return dict(self._agents)

    def held(self, agent: str) -> int:
        """Samples ``agent`` holds in the window."""
        return self._agents.get(agent, 0)

    def exact_sum(self) -> float:
        """S computed from the counts (what the running sum tracks)."""
        counts = np.asarray(self._counts, dtype=np.float64)
        self._adds_since_exact = 0
        return float(np.sqrt(counts * self.prior).sum())

    def distance(self) -> float | None:
        """D_B(window histogram, prior), or ``None`` with no samples."""
        if self._size == 0:
            return None
        bc = max(self._s, 0.0) / self._sqrt_n[self._size]
        return -math.log(max(bc, BC_FLOOR))

    def drifting(self) -> bool:
        d = self.distance()
        return d is not None and self._size >= self.min_samples and d > self.threshold

    def histogram(self) -> np.ndarray:
        """The window's normalised 200-bin histogram (zeros when empty)."""
        counts = np.asarray(self._counts, dtype=np.float64)
        return counts / self._size if self._size else counts

    def mean_steer(self) -> float | None:
        if self._size == 0:
            return None
        return float(np.dot(self.histogram(), BIN_CENTERS))


class SteeringMonitor:
    """The four windows, thread-safe: the inference worker observes, HTTP handlers read and reset."""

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
        min_speed: float = 0.0,
        agent_share: float = 1.0,
        skip_repeats: bool = False,
        reference: dict | None = None,
        passage_gap_s: float = 2.0,
    ) -> None:
        priors = np.asarray(priors, dtype=np.float64)
        if priors.shape != (N_COMMANDS, N_BINS):
            raise ValueError(f"priors must be ({N_COMMANDS}, {N_BINS}), got {priors.shape}")
        self.priors = priors
        self.thresholds = np.asarray(thresholds, dtype=np.float64)
        self.capacity = capacity
        self.min_samples = min_samples
        if not 0.5 <= agent_share <= 1:
            raise ValueError(
                f"agent_share must be in [0.5, 1] (below one half the window can freeze), got {agent_share}"
            )
        if min_samples > capacity:
            raise ValueError(
                f"min_samples ({min_samples}) > window ({capacity}): no verdict could ever be given"
            )
        self.min_speed = min_speed
        self.agent_share = agent_share
        self.skip_repeats = skip_repeats
        self.table = consistency_table(priors)
        self.passages = PassageMonitor(
            reference, gap_s=passage_gap_s, agent_share=max(agent_share, 0.5), max_agents=MAX_AGENTS
        )
        self._history_points = history_points
        self._history_interval_s = history_interval_s
        self._clock = clock
        self._lock = threading.Lock()
        self._new_windows()

    @classmethod
    def from_manifest(cls, manifest: Manifest, **kwargs) -> SteeringMonitor:
        """Windows of ``manifest.memory_capacity`` with the manifest's priors and drift thresholds.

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
        reference = manifest.monitor.model_dump() if manifest.monitor is not None else None
        return cls(
            priors, thresholds, manifest.memory_capacity, drift.min_samples, reference=reference, **kwargs
        )

    def _new_windows(self) -> None:
        self.windows = [
            CommandWindow(
                self.priors[i], self.capacity, float(self.thresholds[i]), self.min_samples, self.agent_share
            )
            for i in range(N_COMMANDS)
        ]
        self.skipped = dict.fromkeys(SKIP_REASONS, 0)
        self._agent_stats: OrderedDict[str, list[int]] = OrderedDict()  # agent -> [observed, left out]
        self._last_frame: OrderedDict[str, int] = OrderedDict()  # agent -> digest of its previous frame
        self.history: list[deque] = [deque(maxlen=self._history_points) for _ in range(N_COMMANDS)]
        self._last_point = -math.inf
        self.started_at = self._clock()
        if hasattr(self, "passages"):
            self.passages.reset()

    def reset(self) -> None:
        """Start a new window for every command (history and passages too)."""
        with self._lock:
            self._new_windows()

    def consistency(self, commands: np.ndarray, steers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per sample: P(requested command | steer) and the (B, 4) posterior over commands."""
        post = self.table[steer_to_bin(steers)]  # (B, 4)
        return post[np.arange(len(commands)), commands], post

    def observe(
        self,
        commands: np.ndarray,
        steers: np.ndarray,
        speeds: np.ndarray | None = None,
        agents: list[str | None] | None = None,
        digests: list[int] | None = None,
    ) -> None:
        """Add each served steer to its command's window (O(1) per sample), after the filters of the
        module doc: ``speeds`` [m/s] for the stationary rule, ``agents`` for the share cap and the
        accounting, ``digests`` (one hash per frame) for the repeated-frame rule."""
        bins = steer_to_bin(steers).tolist()
        n = len(bins)
        speeds_ = np.asarray(speeds, dtype=np.float64).tolist() if speeds is not None else [math.inf] * n
        agents_ = [a or ANONYMOUS for a in agents] if agents else [ANONYMOUS] * n
        digests_ = digests if digests is not None and self.skip_repeats else [None] * n
        steers_ = np.asarray(steers, dtype=np.float64).tolist()
        with self._lock:
            now = self._clock()
            for c, b, st, v, a, d in zip(
                np.asarray(commands).tolist(), bins, steers_, speeds_, agents_, digests_, strict=True
            ):
                reason = None
                if v < self.min_speed:
                    reason = "stationary"
                repeated = False
                if d is not None:
                    repeated = self._last_frame.get(a) == d
                    if repeated and reason is None:
                        reason = "repeated"
                    self._last_frame[a] = d
                    self._last_frame.move_to_end(a)
                    if len(self._last_frame) > MAX_AGENTS:
                        self._last_frame.popitem(last=False)
                w = self.windows[c]
                if reason is None and w.over_share(a):
                    reason = "agent_share"
                stats = self._agent_stats.get(a)
                if stats is None:
                    stats = self._agent_stats[a] = [0, 0]
                    if len(self._agent_stats) > MAX_AGENTS:
                        self._agent_stats.popitem(last=False)
                else:
                    self._agent_stats.move_to_end(a)
                if reason is None:
                    w.add(b, a)
                    stats[0] += 1
                else:
                    self.skipped[reason] += 1
                    stats[1] += 1
                self.passages.feed(c, st, v, a, repeated, now)
            if now - self._last_point >= self._history_interval_s:
                self._last_point = now
                for i, w in enumerate(self.windows):
                    self.history[i].append((now, w.distance()))

    def _verdicts(self) -> list[dict]:
        self.passages.close_idle(self._clock())
        return self.passages.verdicts()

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
        return {
            "calibrated": ref is not None,
            "reference": None
            if ref is None
            else {
                "method": ref["method"],
                "source": ref.get("source", {}),
                "commands": {
                    k: {
                        x: v.get(x)
                        for x in (
                            "passages",
                            "bounds",
                            "alarm",
                            "interrupted_alarm",
                            "combined_alarm",
                            "unlike_rate_upper",
                        )
                    }
                    for k, v in ref["commands"].items()
                },
            },
            "rules": pm.rules.to_dict(),
            "window": pm.window,
            "min_passages": pm.min_passages,
            "gap_s": pm.gap_s,
            "open": pm.open_passages(),
            "counts": {k: dict(zip(COMMAND_NAMES, v, strict=True)) for k, v in pm.counts.items()},
            "recent": [j.to_dict() for j in list(pm.recent)[-20:]],
        }

    def snapshot(self) -> dict:
        """Everything /monitor and the dashboard show, as plain JSON types."""
        with self._lock:
            verdicts = self._verdicts()
            commands = {}
            for i, w in enumerate(self.windows):
                v = verdicts[i]
                commands[COMMAND_NAMES[i]] = {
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
            top = sorted(self._agent_stats.items(), key=lambda kv: -(kv[1][0] + kv[1][1]))[:20]
            return {
                "window": self.capacity,
                "min_samples": self.min_samples,
                "started_at": self.started_at,
                "filters": {
                    "min_speed_ms": self.min_speed,
                    "agent_share": self.agent_share,
                    "skip_repeats": self.skip_repeats,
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
