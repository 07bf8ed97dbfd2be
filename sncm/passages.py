"""Passages: the unit the monitor judges command following on (numpy only; shared by export, service
and evaluation, so the reference and the live monitor cut and measure passages the same way).

A *passage* is one agent's contiguous run of one command: it ends when the agent's command changes,
when the agent has sent nothing for a while (the service's ``gap``), or after ``max_frames`` frames
(a long lane-following stretch is cut into pieces the reference is cut into too). A junction
driven straight under ``left`` is then one passage with no left turn in it, where in a frame
histogram it is 40 frames diluted among a thousand.

What is measured on a passage (``PassageRules``):

- frames slower than ``min_speed`` are *stationary* and frames identical to the agent's previous
  one are *repeated*; both are left out of the steering figures and counted;
- on the remaining (moving, fresh) frames in order, the steer is smoothed by a running mean of
  ``smooth_frames`` and the passage's first two **features** are its peaks: ``peak_left`` = the
  largest smoothed left steer (-steer, at least 0) and ``peak_right`` = the largest smoothed right
  steer. A left turn has a large ``peak_left`` and a small ``peak_right``; a straight crossing both small;
- the third feature, ``yaw_deg``, is the **implied heading change**: the served steer and the measured
  speed of every frame of the passage integrated through the vehicle's kinematic bicycle
  (``yaw_step``: wheelbase, front-wheel angle at full steer, frame period in the rules), in degrees,
  > 0 = to the left. It is where the served controls take the car: ~+90 for a left turn driven
  through, ~0 for a straight crossing, whatever the junction's radius. A turn started and given up,
  or a crossing driven with a small steady bias, keeps small peaks but ends at the wrong heading;
- a passage with fewer than ``min_frames`` moving fresh frames is *short*: no steering judgement;
- a passage with at least ``min_frames`` frames is *interrupted* when it is *frozen* (at least
  ``frozen_share`` of its frames repeated: a stuck camera), *stalled* (at least ``stall_frames``
  stationary frames: a car stuck at a junction) or *unfinished* (its agent fell silent before the
  junction command changed back: the vehicle was removed or reset mid-junction, e.g. after a crash;
  not for follow_lane, the command an episode normally ends in). Interrupted
  passages feed a verdict of their own, so a filter never hides a fault. A junction command's
  passage is also interrupted when it was *stuck after*: the agent's next passage stood still
  (below ``min_speed``, repeated frames included: a car standing in a static scene sends the same
  frame) from within ``stuck_after_frames`` of its start for ``stall_frames`` (the maneuver ended with the car
  stuck at the exit: a kerb or an object hit on the way out). The live monitor therefore enters a
  junction passage into the interrupted window when the passage after it closes. **One stop counts
  once** (``one_stop_once``): a passage that begins inside a stop its agent's previous passage
  counted is *carried*, and that stop's frames do not make it stalled, stuck or unfinished again (a car
  standing for minutes after a crash is one interrupted passage, not one per 60-s piece).

The reference (``build_reference``) is the demonstrations' passages, cut by the same rules from
recorded CIL episodes (the expert's steer labels, frames under injected noise left out). Per command
and feature it keeps the central interval of the expert's passages widened by ``margin``; a live
passage outside an interval is *unlike the demonstrations*. How often an expert passage falls
outside is measured out of sample (intervals from the other folds of episodes), and from that rate
the alarm count follows: the smallest number of unlike passages among the last ``window`` judged
ones that following traffic at that rate reaches with probability below ``window_false_alarm``.
For the turn commands a second steering signal looks at the window as a whole: where each judged
passage's commanded-direction peak falls among the demonstrations' (its percentile); a window whose
mean percentile is below ``shift_bound`` turns systematically less than the expert ever does
(a policy that starts every turn and leaves the road on the outside). A third window per command,
*combined* (``ReferenceConfig.combined``), counts a passage that is unlike *or* interrupted, with its
own alarm count from the demonstrations' out-of-sample rate of either.
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from sncm.commands import COMMAND_NAMES, N_COMMANDS

FEATURES = ("peak_left", "peak_right", "yaw_deg")
N_PEAKS = 2  # the first features are steer peaks (>= 0, the steer margin); the last is the heading change
FOLLOW_LANE = 0  # branch index: an episode normally ends under follow_lane, so it is never "unfinished"
KINDS = ("judged", "short")


@dataclass(frozen=True)
class PassageRules:
    """How passages are cut and measured (stored in the manifest; the service uses the bundle's)."""

    smooth_frames: int = 5  # running mean over this many frames before the peaks (0.5 s at 10 Hz)
    min_frames: int = 10  # moving fresh frames a passage needs for a steering judgement
    max_frames: int = 600  # a run of one command longer than this is cut (60 s at 10 Hz)
    min_speed: float = 0.5  # [m/s] slower frames are stationary
    stall_frames: int = 100  # stationary frames that make a passage stalled (10 s at 10 Hz)
    frozen_share: float = 0.5  # share of repeated frames that makes a passage frozen
    stuck_after_frames: int = 30  # a next passage standing still from this early on: the junction's fault
    # One stop, one count: a passage that begins inside a stop already counted (its agent's previous
    # passage ended standing in a stall: cut at max_frames, or its command changed while the car stood)
    # is *carried*; the stationary frames before its first moving one do not make it stalled or stuck at
    # its start. Without it a car stuck for minutes after a crash fills the interrupted window with its
    # 60-s pieces (every hours alarm of the third split: 2-4 stops counted 5-7 times). False in
    # references before it (their services counted every piece).
    one_stop_once: bool = True
    # The vehicle the served steer drives, for the implied heading change: the embedded simulator's car
    # (simulator/kinematics.py); a CARLA deployment sets its vehicle's at export. A reference built
    # with other values than the traffic's vehicle scales every yaw_deg by the same factor.
    wheelbase: float = 2.7  # [m]
    max_steer_deg: float = 35.0  # [deg] front-wheel angle at steer = +-1
    frame_s: float = 0.1  # [s] between frames of one agent (the client's step; CIL records at 10 Hz)

    def __post_init__(self) -> None:
        if not 1 <= self.smooth_frames <= self.min_frames <= self.max_frames:
            raise ValueError(
                "PassageRules needs 1 <= smooth_frames <= min_frames <= max_frames, got "
                f"{self.smooth_frames}, {self.min_frames}, {self.max_frames}"
            )
        if self.min_speed < 0 or self.stall_frames < 1 or not 0 < self.frozen_share <= 1:
            raise ValueError(f"PassageRules: bad min_speed, stall_frames or frozen_share in {self}")
        if not (self.wheelbase > 0 and 0 < self.max_steer_deg < 90 and self.frame_s > 0):
            raise ValueError(f"PassageRules: bad wheelbase, max_steer_deg or frame_s in {self}")

    def to_dict(self) -> dict:
        return asdict(self)


def peaks(steers: np.ndarray | list[float], smooth: int) -> tuple[float, float]:
    """(peak_left, peak_right) of a steer series: the extremes of its running mean over ``smooth``."""
    s = np.asarray(steers, dtype=np.float64)
    k = min(smooth, len(s))
    if k == 0:
        return 0.0, 0.0
    c = np.concatenate([[0.0], np.cumsum(s)])
    m = (c[k:] - c[:-k]) / k
    return max(0.0, float(-m.min())), max(0.0, float(m.max()))


def yaw_step(steer: float, speed: float, rules: PassageRules) -> float:
    """Heading change [deg] (> 0 = left) of one frame: ``speed`` [m/s] for ``rules.frame_s`` under
    ``steer`` (< 0 = left), the centre-of-mass kinematic bicycle the embedded simulator drives."""
    delta = -max(-1.0, min(1.0, steer)) * math.radians(rules.max_steer_deg)
    beta = math.atan(math.tan(delta) / 2)
    return math.degrees(2 * math.sin(beta) / rules.wheelbase * max(speed, 0.0) * rules.frame_s)


def yaw_steps(steer: np.ndarray, speed: np.ndarray, rules: PassageRules) -> np.ndarray:
    """``yaw_step`` of arrays (the demonstrations)."""
    delta = -np.clip(np.asarray(steer, np.float64), -1, 1) * math.radians(rules.max_steer_deg)
    beta = np.arctan(np.tan(delta) / 2)
    return np.degrees(2 * np.sin(beta) / rules.wheelbase * np.maximum(speed, 0.0) * rules.frame_s)


@dataclass
class Passage:
    """One agent's open run of one command, as it is fed frame by frame."""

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
    first_still: int = -1  # frame number of the first of them (-1: none)
    carried: bool = False  # begun inside a stop its agent's previous passage counted (``one_stop_once``)
    carried_stationary: int = 0  # stationary frames of that stop, before the first moving frame
    moved: bool = False  # a frame at min_speed or faster has come
    last_still: bool = False  # the latest frame was below min_speed

    def add(
        self,
        steer: float,
        *,
        stationary: bool = False,
        repeated: bool = False,
        now: float = 0.0,
        yaw: float = 0.0,
    ) -> None:
        self.frames += 1
        self.last = now
        self.yaw += yaw
        self.last_still = stationary
        if stationary:
            self.still += 1
            if self.first_still < 0:
                self.first_still = self.frames
        else:
            self.moved = True
        if repeated:
            self.repeated += 1
        elif stationary:
            self.stationary += 1
            if self.carried and not self.moved:
                self.carried_stationary += 1
        else:
            self.steers.append(float(steer))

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
        return d


def judge(p: Passage, rules: PassageRules, bounds: np.ndarray | None, holes: list | tuple = ()) -> Judgement:
    """A closed passage measured; ``unlike`` when judged and a feature is outside ``bounds`` (3, 2) or
    its heading change inside one of ``holes`` ([lo, hi] bands, ``yaw_holes``)."""
    judged = len(p.steers) >= rules.min_frames
    feats = (*peaks(p.steers, rules.smooth_frames), p.yaw) if judged else None
    # a carried passage that never moved is the rest of a stop already counted: nothing new interrupted it
    same_stop = p.carried and not p.moved
    unlike = bool(
        judged
        and bounds is not None
        and (outside(np.array(feats), bounds)[0] or in_holes(np.array([p.yaw]), holes)[0])
    )
    return Judgement(
        command=p.command,
        agent=p.agent,
        kind="judged" if judged else "short",
        features=feats,
        unlike=unlike,
        frozen=not same_stop and p.frames >= rules.min_frames and p.repeated >= rules.frozen_share * p.frames,
        stalled=p.stationary - p.carried_stationary >= rules.stall_frames,
        unfinished=not same_stop and p.closed_by == "silence" and p.command != FOLLOW_LANE,
        frames=p.frames,
        moving=len(p.steers),
        stationary=p.stationary,
        repeated=p.repeated,
        started=p.started,
        ended=p.last,
        closed_by=p.closed_by,
        stuck_start=not p.carried
        and p.still >= rules.stall_frames
        and 0 <= p.first_still <= rules.stuck_after_frames,
        carried=p.carried,
    )


# -- the reference ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReferenceConfig:
    """How the reference is built from demonstrations."""

    coverage: float = 0.99  # central share of the expert's passages each feature's interval holds
    margin: float = 0.05  # [steer] each peak's interval is widened by this (the policy is not the expert)
    yaw_margin: float = 10.0  # [deg] the heading change's interval is widened by this
    heading: bool = True  # judge the heading change (False: bounds on the peaks only, as before it)
    folds: int = 5  # out-of-sample unlike rate: intervals from the other folds of episodes
    window: int = 20  # judged passages per command the verdict looks at
    min_passages: int = 8  # judged passages before "following" can be said
    window_false_alarm: float = 1e-3  # chance a following window reaches the alarm count
    min_rate: float = 0.01  # floor of the following unlike rate the alarm count is set for
    # turn commands: also "not followed" when the window's mean percentile (among the demonstrations)
    # of the commanded-direction peak is below this (systematic under-turning); 0 = off. 0.2 is three
    # standard deviations below the mean of min_passages (8) uniform percentiles, i.e. a policy that
    # turns like the expert reaches it with probability ~1e-3 at 8 passages, less with more.
    # Off by default since the heading shift test below (2026-12-20): on the development part the
    # peak percentiles flagged right turns followed in 100 % of the probes, in both towns (a policy
    # that turns with a lower, longer peak than the expert is not failing the turn).
    shift_bound: float = 0.0
    # turn commands: also "not followed" when the window's mean heading change toward the command
    # falls short of the demonstrations' mean by more than this share of it (turns that end short,
    # whatever the junction's radius: 0.2 of the embedded towns' ~80 deg is 16 deg); 0 = off.
    # Needs ``heading``. (Chosen on the monitor evaluation's development part, 2026-12-20.)
    shift_yaw_share: float = 0.2
    # commands judged on their heading change alone (with ``heading``): a straight crossing is
    # followed when the car keeps its heading, however much it corrects on the way (a wobbling
    # policy that takes the right exit is not "not following")
    heading_only: tuple[str, ...] = ("straight",)
    # [deg] a gap wider than this between consecutive demonstration passages' heading changes (of one
    # command) is a *hole*, narrowed by ``yaw_margin`` at both ends: a passage whose heading change
    # falls in it is unlike the demonstrations. follow_lane's passages turn ~0 deg (a lane) or ~90
    # (a corner) and never in between, so a corner left part of the way round (off the road in the
    # bend) is one clear outlier; turns and straight crossings have no gap this wide. 0 = off (every
    # reference before it). Needs ``heading``. (Chosen on the development part, 2026-12-20: the
    # demonstrations' follow_lane gaps are 13.5..89.8 and -85.9..-20.5 deg, the next widest 6.6.)
    hole_width: float = 30.0
    # a third signal per command: a passage counts when it is unlike the demonstrations *or* interrupted,
    # with its own alarm count from the demonstrations' out-of-sample rate of either. A policy that
    # drives some passages of a command wrong and crashes in others reaches neither alarm alone
    # (4 of each in 20 for follow_lane) well before it reaches this one. False: references before it.
    # (Chosen on the development part, every entry of the first three splits, 2026-12-21.)
    combined: bool = True

    def __post_init__(self) -> None:
        if (
            not 0.5 < self.coverage < 1
            or min(self.margin, self.yaw_margin) < 0
            or not 0 <= self.shift_yaw_share < 1
            or self.hole_width < 0
            or self.folds < 2
        ):
            raise ValueError(f"ReferenceConfig: bad coverage, margin or folds in {self}")
        if not 1 <= self.min_passages <= self.window or not 0 < self.window_false_alarm < 1:
            raise ValueError(f"ReferenceConfig: bad window, min_passages or window_false_alarm in {self}")


def binom_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p)."""
    return float(sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(max(k, 0), n + 1)))


def alarm_count(window: int, rate: float, false_alarm: float) -> int | None:
    """Smallest c >= 2 with P(Binomial(window, rate) >= c) <= false_alarm; None when even a full
    window of flagged passages is that likely (the signal is normal for the command: no alarm)."""
    for c in range(2, window + 1):
        if binom_tail(c, window, rate) <= false_alarm:
            return c
    return None


def wilson_upper(hits: int, n: int, z: float = 1.6449) -> float:
    """One-sided 95 % upper bound of a binomial rate (Wilson score); 1 for n = 0."""
    if n == 0:
        return 1.0
    p = hits / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return min(1.0, (centre + half) / (1 + z * z / n))


def intervals(feats: np.ndarray, cfg: ReferenceConfig) -> np.ndarray:
    """(3, 2) [feature, lo/hi] central intervals of ``feats`` (n, 3), each widened by its margin
    (the peaks' ``margin``, floored at 0; the heading change's ``yaw_margin``)."""
    tail = (1 - cfg.coverage) / 2
    k = feats.shape[1]
    margin = np.array([cfg.margin] * N_PEAKS + [cfg.yaw_margin] * (k - N_PEAKS))
    lo = np.quantile(feats, tail, axis=0) - margin
    hi = np.quantile(feats, 1 - tail, axis=0) + margin
    lo[:N_PEAKS] = np.maximum(lo[:N_PEAKS], 0.0)
    return np.stack([lo, hi], axis=1)


def yaw_holes(yaws, cfg: ReferenceConfig) -> list[list[float]]:
    """The holes of a command's heading changes [deg] (``ReferenceConfig.hole_width``): [lo, hi] bands
    between consecutive demonstrations farther apart than ``hole_width``, narrowed by ``yaw_margin``."""
    if cfg.hole_width <= 0 or not cfg.heading:
        return []
    y = np.sort(np.asarray(yaws, dtype=np.float64))
    out = []
    for a, b in zip(y[:-1], y[1:], strict=True):
        if b - a > cfg.hole_width and b - a > 2 * cfg.yaw_margin:
            out.append([round(float(a + cfg.yaw_margin), 4), round(float(b - cfg.yaw_margin), 4)])
    return out


def in_holes(yaws: np.ndarray, holes) -> np.ndarray:
    """Per heading change [deg]: True where it lies inside one of ``holes``."""
    y = np.atleast_1d(np.asarray(yaws, dtype=np.float64))
    hit = np.zeros(len(y), dtype=bool)
    for lo, hi in holes or ():
        hit |= (y > lo) & (y < hi)
    return hit


def outside(feats: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Per row of ``feats`` (n, k): True where a feature is outside its [lo, hi] (k rows of bounds)."""
    f = np.atleast_2d(feats)
    return ((f < bounds[:, 0]) | (f > bounds[:, 1])).any(axis=1)


def demonstration_passages(
    episodes: list[dict[str, np.ndarray]], rules: PassageRules
) -> list[tuple[int, Judgement]]:
    """(episode index, judgement without verdict) of every passage in recorded episodes.

    Each episode is a dict of equal-length arrays: ``command`` (branch index), ``steer`` (the
    expert's label), ``speed`` [m/s] and optionally ``noise`` (True where noise was injected; those
    frames are left out of the steering series, as they are not how the expert drives) and
    ``applied`` (the steer the car was driven with, noise included: the heading change integrates
    it over every frame, as the car moved; the label where absent)."""
    out = []
    for e, ep in enumerate(episodes):
        noise = ep.get("noise")
        yaw = yaw_steps(ep.get("applied", ep["steer"]), ep["speed"], rules)
        open_: Passage | None = None
        carry = False
        for i, (c, s, v) in enumerate(zip(ep["command"], ep["steer"], ep["speed"], strict=True)):
            c = int(c)
            if open_ is not None and (open_.command != c or open_.frames >= rules.max_frames):
                open_.closed_by = "command" if open_.command != c else "max_frames"
                j = judge(open_, rules, None)
                out.append((e, j))
                carry = rules.one_stop_once and open_.carries_stop(j)
                open_ = None
            if open_ is None:
                open_ = Passage(c, f"episode-{e}", started=float(i), carried=carry)
            if noise is not None and noise[i]:
                open_.frames += 1
                open_.last = float(i)
                open_.yaw += float(yaw[i])
                continue
            open_.add(float(s), stationary=float(v) < rules.min_speed, now=float(i), yaw=float(yaw[i]))
        if open_ is not None:  # the episode ended under this command: as an agent falling silent
            open_.closed_by = "silence"
            out.append((e, judge(open_, rules, None)))
    for k in range(len(out) - 1):  # a junction passage whose next one (same episode) got stuck at once
        (e, j), (e2, nxt) = out[k], out[k + 1]
        if e == e2 and j.awaits_next and nxt.stuck_start:
            out[k] = (e, replace(j, stuck_after=True))
    return out


def build_reference(episodes: list[dict[str, np.ndarray]], rules: PassageRules, cfg: ReferenceConfig) -> dict:
    """The monitor's reference from recorded demonstrations (plain types, the manifest's ``monitor``)."""
    passages = demonstration_passages(episodes, rules)
    commands = {}
    for ci, name in enumerate(COMMAND_NAMES):
        rows = [(e, j) for e, j in passages if j.command == ci]
        judged = [(e, j) for e, j in rows if j.kind == "judged"]
        if len(judged) < 2 * cfg.folds:
            commands[name] = {"passages": len(judged), "episodes": len({e for e, _ in rows}), "bounds": None}
            continue
        eps = np.array([e for e, _ in judged])
        feats = np.array([j.features for _, j in judged])
        if not cfg.heading:
            feats = feats[:, :N_PEAKS]
        judged_on = judged_features(name, feats.shape[1], cfg)
        use = [FEATURES.index(k) for k in judged_on]
        fold = np.unique(eps, return_inverse=True)[1] % cfg.folds
        heading = feats.shape[1] > N_PEAKS
        oos = np.zeros(len(judged), dtype=bool)  # per judged passage: unlike, out of sample
        for f in range(cfg.folds):
            test = fold == f
            if test.any() and (~test).sum() >= 2:
                out = outside(feats[test][:, use], intervals(feats[~test], cfg)[use])
                if heading:
                    out |= in_holes(feats[test][:, N_PEAKS], yaw_holes(feats[~test][:, N_PEAKS], cfg))
                oos[test] = out
        hits = int(oos.sum())
        rate_upper = wilson_upper(hits, len(judged))
        framed_rows = [j for _, j in rows if j.frames >= rules.min_frames]
        stops = sum(j.interrupted for j in framed_rows)
        framed = len(framed_rows)
        stop_upper = wilson_upper(stops, framed)
        rate = max(rate_upper, cfg.min_rate)
        unlike_of = dict(zip((id(j) for _, j in judged), oos.tolist(), strict=True))
        either = sum(j.interrupted or unlike_of.get(id(j), False) for j in framed_rows)
        either_upper = wilson_upper(either, framed)
        commands[name] = {
            "passages": len(judged),
            "episodes": len(set(eps.tolist())),
            "bounds": {
                k: [round(float(lo), 5), round(float(hi), 5)]
                for k, (lo, hi) in zip(FEATURES[: feats.shape[1]], intervals(feats, cfg), strict=True)
            },
            "judged_on": list(judged_on),
            "yaw_holes": yaw_holes(feats[:, N_PEAKS], cfg) if heading else [],
            "unlike_out_of_sample": hits,
            "unlike_rate_upper": round(rate_upper, 5),
            "alarm": alarm_count(cfg.window, rate, cfg.window_false_alarm),
            "interrupted": stops,
            "interrupted_of": framed,
            "interrupted_rate_upper": round(stop_upper, 5),
            "interrupted_alarm": alarm_count(
                cfg.window, max(stop_upper, cfg.min_rate), cfg.window_false_alarm
            ),
            **(
                {
                    "combined": either,
                    "combined_of": framed,
                    "combined_rate_upper": round(either_upper, 5),
                    "combined_alarm": alarm_count(
                        cfg.window, max(either_upper, cfg.min_rate), cfg.window_false_alarm
                    ),
                }
                if cfg.combined
                else {}
            ),
            "turn_quantiles": _turn_quantiles(name, feats),
            "turn_yaw_mean": _turn_yaw_mean(name, feats),
            "quantiles": {
                k: [round(float(x), 4) for x in np.quantile(feats[:, i], [0.01, 0.1, 0.5, 0.9, 0.99])]
                for i, k in enumerate(FEATURES[: feats.shape[1]])
            },
        }
    return {
        "method": "expert_passages",
        "rules": rules.to_dict(),
        "config": asdict(cfg),
        "window": cfg.window,
        "min_passages": cfg.min_passages,
        "commands": commands,
    }


def _turn_quantiles(command: str, feats: np.ndarray) -> list[float] | None:
    """101 quantiles of a turn command's commanded-direction peak among the demonstrations."""
    if command not in ("left", "right"):
        return None
    col = feats[:, 0 if command == "left" else 1]
    return [round(float(x), 5) for x in np.quantile(col, np.linspace(0, 1, 101))]


def judged_features(command: str, n_features: int, cfg: ReferenceConfig) -> tuple[str, ...]:
    """The features a command's passages are judged on (every one the reference holds, or the heading
    change alone for ``cfg.heading_only`` commands)."""
    held = FEATURES[:n_features]
    if n_features > N_PEAKS and command in cfg.heading_only:
        return held[N_PEAKS:]
    return held


def _turn_yaw_mean(command: str, feats: np.ndarray) -> float | None:
    """A turn command's mean heading change toward the command [deg] among the demonstrations."""
    if command not in ("left", "right") or feats.shape[1] <= N_PEAKS:
        return None
    return round(float(np.mean(toward(COMMAND_NAMES.index(command), feats[:, N_PEAKS]))), 4)


def toward(command: int, yaw):
    """Heading change toward a turn command [deg]: yaw for left, -yaw for right."""
    return yaw if command == 1 else -yaw


def turn_percentile(command: int, feats: tuple[float, float], quantiles: np.ndarray) -> float:
    """Where a passage's commanded-direction peak falls among the demonstrations' (0..1)."""
    x = feats[0] if command == 1 else feats[1]
    k = int(np.searchsorted(quantiles, x, side="right")) - 1  # -1 below every demonstration
    return min(max(k, 0), len(quantiles) - 1) / (len(quantiles) - 1)


def episodes_from_targets(targets: np.ndarray, dt_ms: float = 100.0) -> list[dict[str, np.ndarray]]:
    """Split CIL targets (N, 28), in file order, into episodes where the game time does not advance
    by one step; returns the arrays ``build_reference`` reads (commands as branch indices)."""
    from sncm import cil
    from sncm.commands import from_cil_code
    from sncm.frame import KMH_PER_MS

    t = targets[:, cil.GAME_TIME].astype(np.float64)
    cut = np.flatnonzero(np.abs(np.diff(t) - dt_ms) > dt_ms / 2) + 1
    out = []
    codes = {int(c): int(from_cil_code(int(c))) for c in np.unique(targets[:, cil.COMMAND])}
    for part in np.split(np.arange(len(targets)), cut):
        if len(part) == 0:
            continue
        rows = targets[part]
        out.append(
            {
                "command": np.array([codes[int(c)] for c in rows[:, cil.COMMAND]], dtype=np.int64),
                "steer": rows[:, cil.STEER].astype(np.float64),
                "applied": rows[:, cil.STEER_NOISE].astype(np.float64),
                "speed": rows[:, cil.SPEED_KMH].astype(np.float64) / KMH_PER_MS,
                "noise": rows[:, cil.NOISE_FLAG] > 0.5,
            }
        )
    return out


# -- the live monitor ------------------------------------------------------------------------------
VERDICTS = ("no_verdict", "following", "not_followed", "uncalibrated")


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
        """Enter one passage's outcome; False when ``agent`` is over its share (see ``PassageMonitor``)."""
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

    def mean_percentile(self) -> float | None:
        ps = [e[2] for e in self.entries if e[2] is not None]
        return sum(ps) / len(ps) if ps else None

    def mean_turn(self) -> float | None:
        ts = [e[3] for e in self.entries if e[3] is not None]
        return sum(ts) / len(ts) if ts else None


def _verdict(
    window: _Window,
    alarm: int | None,
    needed: int,
    shift_bound: float = 0.0,
    turn_reference: float | None = None,
    shift_yaw_share: float = 0.0,
) -> dict:
    n, k = len(window.entries), window.flagged
    pct = window.mean_percentile()
    turn = window.mean_turn()
    shifted = shift_bound > 0 and pct is not None and n >= needed and pct < shift_bound
    short = (
        shift_yaw_share > 0
        and turn is not None
        and turn_reference is not None
        and n >= needed
        and turn < turn_reference * (1 - shift_yaw_share)
    )
    if alarm is None:
        state = "uncalibrated"
    elif k >= alarm or shifted or short:
        state = "not_followed"
    elif n >= needed:
        state = "following"
    else:
        state = "no_verdict"
    return {
        "state": state,
        "passages": n,
        "flagged": k,
        "alarm": alarm,
        "needed": needed,
        "window": window.size,
        "capped": window.capped,
        "mean_percentile": None if pct is None else round(pct, 4),
        "shifted": shifted,
        "mean_turn_deg": None if turn is None else round(turn, 2),
        "turn_deg_reference": turn_reference,
        "turns_short": short,
    }


class PassageMonitor:
    """Per agent, the open passage; per command, the windows of judged passages and their verdicts.

    ``feed`` takes one served frame; a passage closes when its agent's command changes, when it
    reaches ``max_frames``, or when the agent has been silent for ``gap_s`` (checked on every feed
    and every read, oldest agent first: O(1) amortised). A closed passage is measured and entered
    into two windows of its command: *steering* (judged passages; flagged = unlike the
    demonstrations) and *interrupted* (passages of at least ``min_frames`` frames; flagged = frozen,
    stalled or unfinished). A window holds the last ``window`` entries; once it is full and other agents are in it,
    an agent holding more than ``agent_share`` of it is refused (counted), so one client can neither
    trip nor mask a verdict while others drive. A command is *not followed* as soon as a window holds
    its alarm count of flagged passages, *following* when the steering window has ``min_passages``
    and no alarm, else there is *no verdict yet* (k of n needed). Without a reference (a bundle
    exported before passages existed) every verdict is *uncalibrated*.

    Not thread-safe; the service's ``SteeringMonitor`` calls it under its lock.
    """

    def __init__(
        self,
        reference: dict | None,
        *,
        gap_s: float = 2.0,
        agent_share: float = 0.5,
        max_agents: int = 1024,
        recent: int = 50,
    ) -> None:
        self.reference = reference
        # a reference from before "stuck after" existed does not judge it (as its service did not)
        # (nor one counted every piece of a stop)
        rules = {"stuck_after_frames": -1, "one_stop_once": False, **reference["rules"]} if reference else {}
        self.rules = PassageRules(**rules)
        self.window = int(reference["window"]) if reference else ReferenceConfig().window
        self.min_passages = int(reference["min_passages"]) if reference else ReferenceConfig().min_passages
        self.gap_s = gap_s
        self.agent_share = agent_share
        self.max_agents = max_agents
        config = (reference or {}).get("config") or {}
        self.shift_bound = float(config.get("shift_bound", 0.0))
        self.shift_yaw_share = float(config.get("shift_yaw_share", 0.0))  # 0 for references before it
        self.turn_yaw: list[float | None] = []
        self.bounds: list[np.ndarray | None] = []
        self.turn_q: list[np.ndarray | None] = []
        self.holes: list[list] = []  # per command: heading-change holes (none in references before them)
        self.alarms: list[tuple[int | None, int | None, int | None]] = []
        for name in COMMAND_NAMES:
            ref = (reference or {}).get("commands", {}).get(name) or {}
            b = ref.get("bounds")
            # a reference built before the heading change (no yaw_deg bounds) does not judge it
            unbounded = [-math.inf, math.inf]
            # a command judged on some features only (``judged_on``) leaves the others unbounded
            on = ref.get("judged_on") or list(FEATURES)
            self.bounds.append(
                None
                if b is None
                else np.array(
                    [b.get(k, unbounded) if k in on else unbounded for k in FEATURES], dtype=np.float64
                )
            )
            self.turn_yaw.append(ref.get("turn_yaw_mean") if b is not None else None)
            self.holes.append(list(ref.get("yaw_holes") or []) if b is not None else [])
            q = ref.get("turn_quantiles")
            self.turn_q.append(None if q is None or b is None else np.asarray(q, dtype=np.float64))
            self.alarms.append(
                (
                    ref.get("alarm") if b is not None else None,
                    ref.get("interrupted_alarm") or None,
                    ref.get("combined_alarm") if b is not None else None,  # None: references before it
                )
            )
        self._recent_n = recent
        self.listener = None  # called with each closed passage's Judgement (the evaluation's replay)
        self.reset()

    def reset(self) -> None:
        self._open: OrderedDict[str, Passage] = OrderedDict()  # agent -> open passage, least recent first
        self.steering = [_Window(self.window, self.agent_share) for _ in COMMAND_NAMES]
        self.interrupted = [_Window(self.window, self.agent_share) for _ in COMMAND_NAMES]
        self.combined = [_Window(self.window, self.agent_share) for _ in COMMAND_NAMES]
        kinds = ("passages", "judged", "short", "unlike", "frozen", "stalled", "unfinished", "stuck_after")
        self.counts = {k: [0] * N_COMMANDS for k in kinds}
        self._awaiting: dict[str, Judgement] = {}  # agent -> its junction passage awaiting the next one
        self.recent: deque = deque(maxlen=self._recent_n)

    def feed(self, command: int, steer: float, speed: float, agent: str, repeated: bool, now: float) -> None:
        self.close_idle(now)
        p = self._open.get(agent)
        carry = False
        if p is not None and (p.command != command or p.frames >= self.rules.max_frames):
            p.closed_by = "command" if p.command != command else "max_frames"
            j = self._close(self._open.pop(agent))
            carry = self.rules.one_stop_once and p.carries_stop(j)
            p = None
        if p is None:
            p = self._open[agent] = Passage(command, agent, started=now, carried=carry)
            if len(self._open) > self.max_agents:
                evicted = self._open.popitem(last=False)[1]
                evicted.closed_by = "silence"
                self._close(evicted)
        else:
            self._open.move_to_end(agent)
        p.add(
            steer,
            stationary=speed < self.rules.min_speed,
            repeated=repeated,
            now=now,
            yaw=yaw_step(steer, speed, self.rules),
        )

    def close_idle(self, now: float) -> None:
        while self._open:
            agent, p = next(iter(self._open.items()))
            if now - p.last < self.gap_s:
                break
            p.closed_by = "silence"
            self._close(self._open.pop(agent))

    def _close(self, p: Passage) -> Judgement:
        j = judge(p, self.rules, self.bounds[p.command], self.holes[p.command])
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
        if j.kind == "judged":
            q = self.turn_q[c]
            pct = None if q is None else turn_percentile(c, j.features, q)
            turn = toward(c, j.features[N_PEAKS]) if self.turn_yaw[c] is not None else None
            self.steering[c].add(j.agent, j.unlike, pct, turn)
        if j.awaits_next:
            self._awaiting[p.agent] = j
        else:
            self._enter(j)
        return j

    def _enter(self, j: Judgement) -> None:
        """A complete judgement into its command's interrupted window, ``recent`` and the listener (its
        counts and steering entry were made when it closed)."""
        c = j.command
        self.counts["stuck_after"][c] += j.stuck_after
        if j.frames >= self.rules.min_frames:
            self.interrupted[c].add(j.agent, j.interrupted)
            self.combined[c].add(j.agent, j.interrupted or j.unlike)
        self.recent.append(j)
        if self.listener is not None:
            self.listener(j)

    def verdicts(self) -> list[dict]:
        """Per command: the steering and interrupted verdicts and the command's overall state."""
        out = []
        for c in range(N_COMMANDS):
            steer_alarm, stop_alarm, either_alarm = self.alarms[c]
            s = _verdict(
                self.steering[c],
                steer_alarm,
                self.min_passages,
                self.shift_bound,
                self.turn_yaw[c],
                self.shift_yaw_share,
            )
            i = _verdict(self.interrupted[c], stop_alarm, self.min_passages)
            e = _verdict(self.combined[c], either_alarm, self.min_passages)
            states = (s["state"], i["state"], e["state"])
            if "not_followed" in states:
                state = "not_followed"
            elif s["state"] == "uncalibrated":
                state = "uncalibrated"
            elif s["state"] == "following":
                state = "following"
            else:
                state = "no_verdict"
            out.append(
                {"command": COMMAND_NAMES[c], "state": state, "steering": s, "interrupted": i, "combined": e}
            )
        return out

    def open_passages(self) -> int:
        return len(self._open)

    def restart(self, command: int) -> None:
        """Empty one command's windows (after an acknowledged alarm); open passages are kept."""
        self.steering[command] = _Window(self.window, self.agent_share)
        self.interrupted[command] = _Window(self.window, self.agent_share)
        self.combined[command] = _Window(self.window, self.agent_share)


def read_demonstrations(folder) -> tuple[np.ndarray, list[str]]:
    """Every ``data_*.h5`` file's targets under ``folder`` (recursively, in name order) and the files'
    paths relative to it; ``DatasetError`` naming the file that cannot be read. Images are not read.
    ``folder`` may also be the ``.npz`` that ``pack_demonstrations`` wrote."""
    from pathlib import Path

    import h5py

    from sncm import cil
    from sncm.errors import DatasetError

    folder = Path(folder)
    if folder.suffix == ".npz" and folder.is_file():  # pack_demonstrations' file
        try:
            with np.load(folder) as z:
                return np.asarray(z["targets"], dtype=np.float32), [str(x) for x in z["files"]]
        except (OSError, KeyError, ValueError) as exc:
            raise DatasetError(f"cannot read the packed demonstrations {folder.name}: {exc}") from None
    files = sorted(folder.rglob(cil.FILE_GLOB))
    if not files:
        raise DatasetError(f"no {cil.FILE_GLOB} files under {folder}")
    parts = []
    for f in files:
        try:
            with h5py.File(f, "r") as h:
                parts.append(np.asarray(h[cil.TARGETS_KEY][:], dtype=np.float32))
        except (OSError, KeyError) as exc:
            raise DatasetError(f"cannot read {cil.TARGETS_KEY!r} of {f.name}: {exc}") from None
    return np.concatenate(parts), [str(f.relative_to(folder)) for f in files]


def pack_demonstrations(folder, path) -> int:
    """The targets of the demonstrations under ``folder`` (no images) into one compressed ``.npz`` that
    ``read_demonstrations`` reads as it reads the folder; returns the frame count."""
    targets, files = read_demonstrations(folder)
    np.savez_compressed(path, targets=targets, files=np.array(files))
    return len(targets)


def reference_from(folder, rules: PassageRules | None = None, cfg: ReferenceConfig | None = None) -> dict:
    """The monitor's reference built from the recorded demonstrations in ``folder`` (what
    ``sncm-export --reference`` stores as the manifest's ``monitor``)."""
    from pathlib import Path

    targets, files = read_demonstrations(folder)
    episodes = episodes_from_targets(targets)
    ref = build_reference(episodes, rules or PassageRules(), cfg or ReferenceConfig())
    ref["source"] = {
        "folder": Path(folder).name,
        "files": len(files),
        "frames": int(len(targets)),
        "episodes": len(episodes),
    }
    return ref
