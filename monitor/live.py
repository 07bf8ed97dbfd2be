"""The live passage monitor: per agent the open passage, per command the windows and their verdicts.

``PassageMonitor.feed`` takes one served frame; a passage closes when its agent's command changes,
when it reaches ``max_frames``, or when the agent has been silent for ``gap_s`` (checked on every
feed and every read, oldest agent first: O(1) amortised). A closed passage is measured and entered
into three windows of its command: *steering* (judged passages; flagged = unlike the
demonstrations), *interrupted* (passages of at least ``min_frames`` frames; flagged = frozen,
stalled, unfinished or stuck after) and *combined* (either). A window holds the last ``window``
entries; once it is full and other agents are in it, an agent holding more than ``agent_share`` of
it is refused (counted), so one client can neither trip nor mask a verdict while others drive. A
command is *not followed* as soon as a window holds its alarm count, or (turn commands) when the
window's turns end short of the demonstrations' (``shift_yaw_share``); *following* when the steering
window has ``min_passages`` and no alarm; else *no verdict* yet. Without a reference every verdict
is *uncalibrated*.

Time: a frame may carry the client's simulation ``timestamp`` [s], monotone per agent; the heading
change and the frame counts then use the real interval since the agent's previous frame, else the
reference's frame period (``timing()`` says which frames were which). Not thread-safe; the service's
``SteeringMonitor`` calls it under its lock.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from sncm.commands import COMMAND_NAMES, N_COMMANDS
from sncm.monitor.intake import IntakeRules
from sncm.monitor.passage import Judgement, Passage, judge
from sncm.monitor.reference import in_holes, outside, turn_percentile
from sncm.monitor.reference_config import ReferenceConfig
from sncm.monitor.rules import COUNT_EPS, MAX_FRAME_WEIGHT, N_PEAKS, PassageRules, toward, yaw_step
from sncm.monitor.schema import MonitorReference

VERDICTS = ("no_verdict", "following", "not_followed", "uncalibrated")
COUNTS = (
    "passages",
    "judged",
    "short",
    "unlike",
    "frozen",
    "stalled",
    "unfinished",
    "stuck_after",
    "hinted",  # judged junction passages judged on a route hint
)


@dataclass
class _Window:
    """The last ``size`` entries of one command for one signal: (agent, flagged, percentile or None,
    heading change toward the command or None)."""

    size: int
    share: float
    entries: deque = field(default_factory=deque)
    held: dict = field(default_factory=dict)  # agent -> entries it holds
    capped: int = 0  # entries refused under the agent-share rule

    def add(self, agent: str, flagged: bool, pct: float | None = None, turn: float | None = None) -> bool:
        """Enter one passage's outcome; False when ``agent`` is over its share."""
        mine = self.held.get(agent, 0)
        if len(self.entries) >= self.size and len(self.held) > 1 and mine > self.share * self.size:
            self.capped += 1
            return False
        if len(self.entries) >= self.size:
            old = self.entries.popleft()[0]
            left = self.held[old] - 1
            if left:
                self.held[old] = left
            else:
                del self.held[old]
        self.entries.append((agent, flagged, pct, turn))
        self.held[agent] = self.held.get(agent, 0) + 1
        return True

    @property
    def flagged(self) -> int:
        return sum(e[1] for e in self.entries)

    def mean_of(self, i: int) -> float | None:
        xs = [e[i] for e in self.entries if e[i] is not None]
        return sum(xs) / len(xs) if xs else None


@dataclass(frozen=True)
class SignalVerdict:
    """One window's verdict (steering, interrupted or combined) for one command."""

    state: str
    passages: int
    flagged: int
    alarm: int | None
    needed: int
    window: int
    capped: int
    mean_percentile: float | None = None
    shifted: bool = False
    mean_turn_deg: float | None = None
    turn_deg_reference: float | None = None
    turns_short: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class CommandVerdict:
    """A command's overall state and its three signals."""

    command: str
    state: str
    steering: SignalVerdict
    interrupted: SignalVerdict
    combined: SignalVerdict

    def to_dict(self) -> dict:
        return {
            "command": self.command,
            "state": self.state,
            "steering": self.steering.to_dict(),
            "interrupted": self.interrupted.to_dict(),
            "combined": self.combined.to_dict(),
        }


def _verdict(
    w: _Window, alarm: int | None, needed: int, shift_bound=0.0, turn_ref=None, yaw_share=0.0
) -> SignalVerdict:
    n, k = len(w.entries), w.flagged
    pct, turn = w.mean_of(2), w.mean_of(3)
    shifted = shift_bound > 0 and pct is not None and n >= needed and pct < shift_bound
    short = (
        yaw_share > 0
        and turn is not None
        and turn_ref is not None
        and n >= needed
        and turn < turn_ref * (1 - yaw_share)
    )
    if alarm is None:
        state = "uncalibrated"
    elif k >= alarm or shifted or short:
        state = "not_followed"
    elif n >= needed:
        state = "following"
    else:
        state = "no_verdict"
    return SignalVerdict(
        state=state,
        passages=n,
        flagged=k,
        alarm=alarm,
        needed=needed,
        window=w.size,
        capped=w.capped,
        mean_percentile=None if pct is None else round(pct, 4),
        shifted=shifted,
        mean_turn_deg=None if turn is None else round(turn, 2),
        turn_deg_reference=turn_ref,
        turns_short=short,
    )


def overall(s: SignalVerdict, i: SignalVerdict, e: SignalVerdict) -> str:
    """A command's state from its three signals: any alarm wins, then the steering window's state."""
    if "not_followed" in (s.state, i.state, e.state):
        return "not_followed"
    if s.state in ("uncalibrated", "following"):
        return s.state
    return "no_verdict"


@dataclass
class _CommandJudge:
    """What the reference says of one command, in the form the live monitor uses it."""

    bounds: np.ndarray | None
    holes: list
    turn_q: np.ndarray | None
    turn_yaw: float | None
    alarms: tuple[int | None, int | None, int | None]  # steering, interrupted, combined
    hint_tolerance: float | None = None  # [deg] a junction passage's allowed miss of its route hint

    def unlike(self, feats: np.ndarray) -> bool:
        return bool(outside(feats, self.bounds)[0] or in_holes(np.array([feats[N_PEAKS]]), self.holes)[0])


def _command_judges(reference: MonitorReference | None) -> list[_CommandJudge]:
    out = []
    for ci in range(N_COMMANDS):
        ref = reference.command(ci) if reference is not None else None
        if ref is None or not ref.calibrated:
            interrupted = ref.interrupted_alarm if ref is not None else None
            out.append(_CommandJudge(None, [], None, None, (None, interrupted or None, None)))
            continue
        out.append(
            _CommandJudge(
                ref.bounds_array(),
                list(ref.yaw_holes),
                ref.turn_quantile_array(),
                ref.heading_reference(),
                (ref.alarm, ref.interrupted_alarm or None, ref.combined_alarm),
                ref.hint_tolerance_deg
                if ref.hint_tolerance_deg is not None
                else reference.config.hint_default_deg,
            )
        )
    return out


@dataclass
class Timing:
    """How the heading change was integrated: frames with the client's timestamps, frames without."""

    timestamped: int = 0
    untimed: int = 0
    refused: int = 0  # frames whose timestamp went back for their agent (not fed)
    capped: int = 0  # intervals longer than MAX_FRAME_WEIGHT frame periods, counted as that
    hinted: int = 0  # frames that carried a route hint

    def view(self, frame_s: float) -> dict:
        note = None
        if self.untimed:
            note = (
                f"{self.untimed} frames came without a timestamp: their heading change and frame counts assume "
                f"the reference's frame period of {frame_s:g} s; a client at another rate, or with uneven "
                "frames, should send each frame's simulation timestamp"
            )
        return {**asdict(self), "frame_s": frame_s, "note": note}


class PassageMonitor:
    """Per agent, the open passage; per command, the windows of judged passages and their verdicts."""

    def __init__(
        self,
        reference: MonitorReference | None,
        *,
        gap_s: float = IntakeRules.gap_s,
        agent_share: float = IntakeRules.agent_share,
        max_agents: int = IntakeRules.max_agents,
        recent: int = 50,
    ) -> None:
        self.reference = reference
        defaults = ReferenceConfig()
        self.rules = reference.rules if reference is not None else PassageRules()
        self.window = reference.window if reference is not None else defaults.window
        self.min_passages = reference.min_passages if reference is not None else defaults.min_passages
        self.shift_bound = reference.config.shift_bound if reference is not None else 0.0
        self.shift_yaw_share = reference.config.shift_yaw_share if reference is not None else 0.0
        self.gap_s = gap_s
        self.agent_share = agent_share
        self.max_agents = max_agents
        self.judges = _command_judges(reference)
        self._recent_n = recent
        self.listener = None  # called with each complete Judgement (the evaluation's replay)
        self.reset()

    def reset(self) -> None:
        self._open: OrderedDict[str, Passage] = OrderedDict()  # agent -> open passage, least recent first
        self._last_ts: dict[str, float] = {}  # agent -> its latest frame's timestamp
        self.steering = [_Window(self.window, self.agent_share) for _ in COMMAND_NAMES]
        self.interrupted = [_Window(self.window, self.agent_share) for _ in COMMAND_NAMES]
        self.combined = [_Window(self.window, self.agent_share) for _ in COMMAND_NAMES]
        self.counts = {k: [0] * N_COMMANDS for k in COUNTS}
        self._awaiting: dict[str, Judgement] = {}  # agent -> its junction passage awaiting the next one
        self.recent: deque = deque(maxlen=self._recent_n)
        self.timing = Timing()

    def timestamp_error(self, agent: str, timestamp: float | None) -> str | None:
        """Why ``timestamp`` cannot be ``agent``'s next one (it goes back), or None."""
        last = self._last_ts.get(agent)
        if timestamp is None or last is None or timestamp >= last:
            return None
        return f"goes back for agent {agent!r}: {timestamp:g} s after {last:g} s (timestamps are monotone per agent)"

    def _weight(self, agent: str, timestamp: float | None) -> float:
        """The frame's interval over the frame period (1 without a timestamp)."""
        if timestamp is None:
            self.timing.untimed += 1
            self._last_ts.pop(agent, None)
            return 1.0
        self.timing.timestamped += 1
        last = self._last_ts.get(agent)
        self._last_ts[agent] = timestamp
        if last is None:
            return 1.0  # an agent's first frame: its interval is not known, the frame period is assumed
        w = (timestamp - last) / self.rules.frame_s
        if w > MAX_FRAME_WEIGHT:
            self.timing.capped += 1
            return MAX_FRAME_WEIGHT
        return w

    def feed(
        self,
        command: int,
        steer: float,
        speed: float,
        agent: str,
        repeated: bool,
        now: float,
        timestamp: float | None = None,
        hint: float | None = None,
    ) -> bool:
        """One served frame (``now``: the service's clock [s]; ``timestamp``: the client's simulation
        time [s] or None; ``hint``: its route hint [deg] or None). False when the timestamp goes back
        for the agent: nothing is fed."""
        self.close_idle(now)
        if self.timestamp_error(agent, timestamp) is not None:
            self.timing.refused += 1
            return False
        weight = self._weight(agent, timestamp)
        p = self._open.get(agent)
        carry = False
        if p is not None and (p.command != command or p.w_frames >= self.rules.max_frames - COUNT_EPS):
            p.closed_by = "command" if p.command != command else "max_frames"
            j = self._close(self._open.pop(agent))
            carry = self.rules.one_stop_once and p.carries_stop(j)
            p = None
        if p is None:
            p = self._open[agent] = Passage(command, agent, started=now, carried=carry)
            if len(self._open) > self.max_agents:
                evicted = self._open.popitem(last=False)[1]
                evicted.closed_by = "silence"
                self._last_ts.pop(evicted.agent, None)
                self._close(evicted)
        else:
            self._open.move_to_end(agent)
        yaw = yaw_step(steer, speed, self.rules, None if timestamp is None else weight * self.rules.frame_s)
        p.add(
            steer, stationary=speed < self.rules.min_speed, repeated=repeated, now=now, yaw=yaw, weight=weight
        )
        if hint is not None:
            p.hint = hint
            self.timing.hinted += 1
        return True

    def close_idle(self, now: float) -> None:
        while self._open:
            agent, p = next(iter(self._open.items()))
            if now - p.last < self.gap_s:
                break
            p.closed_by = "silence"
            self._last_ts.pop(agent, None)  # after a silence the agent starts afresh (a new episode)
            self._close(self._open.pop(agent))

    def _close(self, p: Passage) -> Judgement:
        cj = self.judges[p.command]
        calibrated = cj.bounds is not None
        j = judge(p, self.rules, cj.unlike if calibrated else None, cj.hint_tolerance if calibrated else None)
        before = self._awaiting.pop(p.agent, None)
        if before is not None:  # the junction passage before this one is complete now
            self._enter(replace(before, stuck_after=j.stuck_start))
        c = j.command
        self.counts["passages"][c] += (
            1  # the counts and the steering verdict do not wait for the next passage
        )
        self.counts[j.kind][c] += 1
        self.counts["unlike"][c] += j.unlike
        self.counts["frozen"][c] += j.frozen
        self.counts["stalled"][c] += j.stalled
        self.counts["unfinished"][c] += j.unfinished
        self.counts["hinted"][c] += j.hint is not None
        if j.kind == "judged":
            pct = None if cj.turn_q is None else turn_percentile(c, j.features, cj.turn_q)
            turn = toward(c, j.features[N_PEAKS]) if cj.turn_yaw is not None else None
            self.steering[c].add(j.agent, j.unlike, pct, turn)
        if j.awaits_next:
            self._awaiting[p.agent] = j
        else:
            self._enter(j)
        return j

    def _enter(self, j: Judgement) -> None:
        """A complete judgement into its command's interrupted and combined windows, ``recent`` and
        the listener (its counts and steering entry were made when it closed)."""
        c = j.command
        self.counts["stuck_after"][c] += j.stuck_after
        if j.frames >= self.rules.min_frames:
            self.interrupted[c].add(j.agent, j.interrupted)
            self.combined[c].add(j.agent, j.interrupted or j.unlike)
        self.recent.append(j)
        if self.listener is not None:
            self.listener(j)

    def verdict(self, c: int) -> CommandVerdict:
        """One command's verdict: its steering, interrupted and combined signals and its state."""
        steer_alarm, stop_alarm, either_alarm = self.judges[c].alarms
        s = _verdict(
            self.steering[c],
            steer_alarm,
            self.min_passages,
            self.shift_bound,
            self.judges[c].turn_yaw,
            self.shift_yaw_share,
        )
        i = _verdict(self.interrupted[c], stop_alarm, self.min_passages)
        e = _verdict(self.combined[c], either_alarm, self.min_passages)
        return CommandVerdict(COMMAND_NAMES[c], overall(s, i, e), s, i, e)

    def verdicts(self) -> list[CommandVerdict]:
        """Per command, in branch order."""
        return [self.verdict(c) for c in range(N_COMMANDS)]

    def open_passages(self) -> int:
        return len(self._open)

    def restart(self, command: int) -> None:
        """Empty one command's windows (after an acknowledged alarm); open passages are kept."""
        self.steering[command] = _Window(self.window, self.agent_share)
        self.interrupted[command] = _Window(self.window, self.agent_share)
        self.combined[command] = _Window(self.window, self.agent_share)
