"""One passage as it is fed frame by frame (``Passage``), and what it says once closed (``Judgement``).

A passage with fewer than ``min_frames`` moving fresh frames is *short*: no steering judgement. One
with at least ``min_frames`` frames is *interrupted* when it is *frozen* (at least ``frozen_share``
of its frames repeated: a stuck camera), *stalled* (at least ``stall_frames`` stationary frames: a
car stuck at a junction) or *unfinished* (its agent fell silent before the junction command changed
back: the vehicle was removed or reset mid-junction; not for follow_lane, the command an episode
normally ends in). A junction command's passage is also interrupted when it was *stuck after*: the
agent's next passage stood still (below ``min_speed``, repeated frames included) from within
``stuck_after_frames`` of its start for ``stall_frames``. **One stop counts once**
(``one_stop_once``): a passage that begins inside a stop its agent's previous passage counted is
*carried*, and that stop's frames do not make it stalled, stuck or unfinished again.

Every count is kept twice: as frames (the records) and weighted by the frame's interval over the
rules' ``frame_s`` (the decisions; equal to the frames without timestamps).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from sncm.commands import COMMAND_NAMES
from sncm.monitor.rules import COUNT_EPS, FOLLOW_LANE, PassageRules, peaks


@dataclass
class Passage:
    """One agent's open run of one command."""

    command: int
    agent: str = ""
    started: float = 0.0
    last: float = 0.0
    closed_by: str = ""  # "command" (the agent's command changed), "max_frames", "silence"
    steers: list[float] = field(default_factory=list)  # moving, fresh frames only
    frames: int = 0
    stationary: int = 0
    repeated: int = 0
    yaw: float = 0.0  # [deg] implied heading change over every frame (repeated and stationary ones too)
    still: int = 0  # frames below min_speed, repeated ones too (a car standing still sends one frame over)
    first_still: float = -1  # weighted frame count at the first of them (-1: none)
    carried: bool = False  # begun inside a stop its agent's previous passage counted (``one_stop_once``)
    carried_stationary: float = 0.0  # weighted stationary frames of that stop, before the first moving one
    moved: bool = False  # a frame at min_speed or faster has come
    last_still: bool = False  # the latest frame was below min_speed
    # the same counts weighted by each frame's interval over frame_s (1 a frame without timestamps)
    w_frames: float = 0.0
    w_stationary: float = 0.0
    w_repeated: float = 0.0
    w_still: float = 0.0
    w_moving: float = 0.0
    hint: float | None = None  # [deg] the latest route hint its frames carried (route_heading_deg)

    def add(
        self,
        steer: float,
        *,
        stationary: bool = False,
        repeated: bool = False,
        now: float = 0.0,
        yaw: float = 0.0,
        weight: float = 1.0,
    ) -> None:
        self.frames += 1
        self.w_frames += weight
        self.last = now
        self.yaw += yaw
        self.last_still = stationary
        if stationary:
            self.still += 1
            self.w_still += weight
            if self.first_still < 0:
                self.first_still = self.w_frames
        else:
            self.moved = True
        if repeated:
            self.repeated += 1
            self.w_repeated += weight
        elif stationary:
            self.stationary += 1
            self.w_stationary += weight
            if self.carried and not self.moved:
                self.carried_stationary += weight
        else:
            self.steers.append(float(steer))
            self.w_moving += weight

    def skip(self, now: float, yaw: float, weight: float = 1.0) -> None:
        """A frame that counts for the passage's length and heading only (injected noise in a demonstration)."""
        self.frames += 1
        self.w_frames += weight
        self.last = now
        self.yaw += yaw

    def smoothing(self, rules: PassageRules) -> int:
        """The running mean's length in frames: ``smooth_frames`` frame periods of the passage's frames."""
        n = len(self.steers)
        if n == 0 or self.w_moving == n:
            return rules.smooth_frames
        return max(1, round(rules.smooth_frames * n / self.w_moving))

    def carries_stop(self, judged: Judgement) -> bool:
        """Whether the agent's next passage begins inside a stop this one counted: it ended standing,
        and it was stalled (or carried a stop and never moved)."""
        return self.last_still and (judged.stalled or (self.carried and not self.moved))


@dataclass(frozen=True)
class Judgement:
    """What one closed passage says."""

    command: int
    agent: str
    kind: str  # "judged" (enough moving fresh frames) or "short"
    features: tuple[float, float, float] | None  # FEATURES
    unlike: bool  # judged, and a feature outside the reference's interval
    frozen: bool
    stalled: bool
    unfinished: bool  # closed by its agent's silence (or the episode's end), not by a command change
    frames: int
    moving: int
    stationary: int
    repeated: int
    started: float
    ended: float
    closed_by: str = ""  # "command", "max_frames" or "silence"
    stuck_start: bool = False  # stalled, standing still from within stuck_after_frames of its start
    stuck_after: bool = False  # a junction passage whose next passage was stuck_start
    carried: bool = False  # begun inside a stop its agent's previous passage counted (not counted again)
    # [deg] the route hint the passage was judged against (a junction passage whose frames carried one);
    # None: judged on the reference's intervals
    hint: float | None = None

    @property
    def interrupted(self) -> bool:
        return self.frozen or self.stalled or self.unfinished or self.stuck_after

    @property
    def awaits_next(self) -> bool:
        """A junction passage ended by a command change: stuck_after is known once the next one closes."""
        return self.command != FOLLOW_LANE and self.closed_by == "command"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["command"] = COMMAND_NAMES[self.command]
        d["features"] = None if self.features is None else [round(x, 5) for x in self.features]
        if self.hint is None:  # records of passages without a hint read as before hints existed
            del d["hint"]
        return d


def judge(p: Passage, rules: PassageRules, unlike_fn=None, hint_tolerance: float | None = None) -> Judgement:
    """A closed passage measured; ``unlike_fn(features) -> bool`` says whether a judged passage is
    unlike the demonstrations (None: no reference, never unlike). A judged junction passage that
    carried a route hint is judged on it instead when ``hint_tolerance`` [deg] is given (a calibrated
    command): unlike when its heading change misses the hint by more than the tolerance."""
    judged = p.w_moving >= rules.min_frames - COUNT_EPS
    feats = (*peaks(p.steers, p.smoothing(rules)), p.yaw) if judged else None
    # a carried passage that never moved is the rest of a stop already counted: nothing new interrupted it
    same_stop = p.carried and not p.moved
    hinted = judged and hint_tolerance is not None and p.hint is not None and p.command != FOLLOW_LANE
    if hinted:
        unlike = abs(p.yaw - p.hint) > hint_tolerance
    else:
        unlike = bool(judged and unlike_fn is not None and unlike_fn(np.array(feats)))
    return Judgement(
        command=p.command,
        agent=p.agent,
        kind="judged" if judged else "short",
        features=feats,
        unlike=unlike,
        frozen=not same_stop
        and p.w_frames >= rules.min_frames - COUNT_EPS
        and p.w_repeated >= rules.frozen_share * p.w_frames - COUNT_EPS,
        stalled=p.w_stationary - p.carried_stationary >= rules.stall_frames - COUNT_EPS,
        unfinished=not same_stop and p.closed_by == "silence" and p.command != FOLLOW_LANE,
        frames=p.frames,
        moving=len(p.steers),
        stationary=p.stationary,
        repeated=p.repeated,
        started=p.started,
        ended=p.last,
        closed_by=p.closed_by,
        stuck_start=not p.carried
        and p.w_still >= rules.stall_frames - COUNT_EPS
        and 0 <= p.first_still <= rules.stuck_after_frames + COUNT_EPS,
        carried=p.carried,
        hint=p.hint if hinted else None,
    )
