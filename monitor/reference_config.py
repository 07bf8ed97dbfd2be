"""How the reference is built from demonstrations (``ReferenceConfig``): its defaults, written once."""

from __future__ import annotations

from dataclasses import dataclass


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
    # The route hint (a client's planned heading change over a junction command's stretch,
    # ``route_heading_deg``): a hinted junction passage is unlike when its implied heading change misses
    # the hint by more than the command's tolerance: ``hint_factor`` x the ``hint_quantile`` of the
    # demonstrations' residuals |implied - recorded heading change| over their passages of the command,
    # at least ``hint_floor_deg``; ``hint_default_deg`` where the demonstrations record no orientation.
    # The residuals see the integration error only (the vehicle model, the control period), not how far
    # a car that follows its route ends a command's stretch short of, or past, the route's own heading:
    # the embedded simulator's expert misses its plan by up to 14.7 deg (25 navigation routes each in
    # curves01 and town01, 2026-12-22: its heading lags the route where a command begins and ends), so
    # the floor is 1.5 x 15 rounded up, 25 deg. Fixed before any hinted traffic was driven.
    hint_quantile: float = 0.99
    hint_factor: float = 1.5
    hint_floor_deg: float = 25.0
    hint_default_deg: float = 25.0

    def __post_init__(self) -> None:
        if (
            not 0.5 < self.coverage < 1
            or min(self.margin, self.yaw_margin) < 0
            or not 0 <= self.shift_yaw_share < 1
            or self.hole_width < 0
            or self.folds < 2
            or not 0 < self.hint_quantile <= 1
            or self.hint_factor < 1
            or min(self.hint_floor_deg, self.hint_default_deg) <= 0
        ):
            raise ValueError(f"ReferenceConfig: bad coverage, margin or folds in {self}")
        if not 1 <= self.min_passages <= self.window or not 0 < self.window_false_alarm < 1:
            raise ValueError(f"ReferenceConfig: bad window, min_passages or window_false_alarm in {self}")
