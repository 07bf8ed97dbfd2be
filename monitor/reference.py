"""The reference: the demonstrations' passages, cut by the same rules as the live traffic.

Per command and feature it keeps the central interval of the expert's passages widened by a margin;
a live passage outside an interval is *unlike the demonstrations*. How often an expert passage falls
outside is measured out of sample (intervals from the other folds of episodes), and from that rate
the alarm count follows: the smallest number of unlike passages among the last ``window`` judged ones
that following traffic at that rate reaches with probability below ``window_false_alarm``. The same
is done for interrupted passages and for the *combined* signal (unlike or interrupted).

Demonstrations are the expert's steer labels; frames under injected noise are left out of the
steering series but count for the heading change (the car moved with the applied steer).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sncm.commands import COMMAND_NAMES
from sncm.monitor.passage import Judgement, Passage, judge
from sncm.monitor.reference_config import ReferenceConfig
from sncm.monitor.rules import FEATURES, FOLLOW_LANE, N_PEAKS, PassageRules, toward, yaw_steps
from sncm.monitor.schema import REFERENCE_FORMAT, CommandReference, MonitorReference
from sncm.stats import alarm_count, wilson_upper

QUANTILES = (0.01, 0.1, 0.5, 0.9, 0.99)


def intervals(feats: np.ndarray, cfg: ReferenceConfig) -> np.ndarray:
    """(k, 2) [feature, lo/hi] central intervals of ``feats`` (n, k), each widened by its margin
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
    expert's label), ``speed`` [m/s] and optionally ``noise`` (True where noise was injected) and
    ``applied`` (the steer the car was driven with, noise included; the label where absent)."""
    out = []
    for e, ep in enumerate(episodes):
        out += [(e, j) for j in _episode_passages(e, ep, rules)]
    for k in range(len(out) - 1):  # a junction passage whose next one (same episode) got stuck at once
        (e, j), (e2, nxt) = out[k], out[k + 1]
        if e == e2 and j.awaits_next and nxt.stuck_start:
            out[k] = (e, replace(j, stuck_after=True))
    return out


def _episode_passages(e: int, ep: dict[str, np.ndarray], rules: PassageRules) -> list[Judgement]:
    noise = ep.get("noise")
    yaw = yaw_steps(ep.get("applied", ep["steer"]), ep["speed"], rules)
    out: list[Judgement] = []
    open_: Passage | None = None
    carry = False
    for i, (c, s, v) in enumerate(zip(ep["command"], ep["steer"], ep["speed"], strict=True)):
        c = int(c)
        if open_ is not None and (open_.command != c or open_.w_frames >= rules.max_frames):
            open_.closed_by = "command" if open_.command != c else "max_frames"
            j = judge(open_, rules)
            out.append(j)
            carry = rules.one_stop_once and open_.carries_stop(j)
            open_ = None
        if open_ is None:
            open_ = Passage(c, f"episode-{e}", started=float(i), carried=carry)
        if noise is not None and noise[i]:
            open_.skip(float(i), float(yaw[i]))
            continue
        open_.add(float(s), stationary=float(v) < rules.min_speed, now=float(i), yaw=float(yaw[i]))
    if open_ is not None:  # the episode ended under this command: as an agent falling silent
        open_.closed_by = "silence"
        out.append(judge(open_, rules))
    return out


def build_reference(
    episodes: list[dict[str, np.ndarray]],
    rules: PassageRules,
    cfg: ReferenceConfig,
    *,
    source: dict | None = None,
    vehicle_source: str = "default",
) -> MonitorReference:
    """The monitor's reference from recorded demonstrations (the manifest's ``monitor``)."""
    passages = demonstration_passages(episodes, rules)
    commands = {
        name: _command_reference(name, [(e, j) for e, j in passages if j.command == ci], rules, cfg)
        for ci, name in enumerate(COMMAND_NAMES)
    }
    for ci, name in enumerate(COMMAND_NAMES):
        if ci != FOLLOW_LANE and commands[name].calibrated:
            rows = [(e, j) for e, j in passages if j.command == ci and j.kind == "judged"]
            commands[name] = commands[name].model_copy(update=_hint_calibration(episodes, rows, cfg))
    return MonitorReference(
        format=REFERENCE_FORMAT,
        method="expert_passages",
        rules=rules,
        config=cfg,
        window=cfg.window,
        min_passages=cfg.min_passages,
        commands=commands,
        source=source or {},
        vehicle_source=vehicle_source,
    )


def hint_residuals(episodes: list[dict[str, np.ndarray]], rows: list[tuple[int, Judgement]]):
    """(episode index, implied - measured heading change [deg]) of the judged passages whose episode
    recorded its heading (``heading`` [rad] per frame): the measured change runs from the passage's
    first frame to the frame after its last (a frame's implied step moves the car to the next frame)."""
    out = []
    for e, j in rows:
        heading = episodes[e].get("heading")
        if heading is None:
            continue
        h = np.unwrap(heading)
        a, b = int(j.started), min(int(j.ended) + 1, len(h) - 1)
        out.append((e, j.features[N_PEAKS] - float(np.degrees(h[b] - h[a]))))
    return out


def _hint_tolerance(residuals: np.ndarray, cfg: ReferenceConfig) -> float:
    return max(cfg.hint_floor_deg, cfg.hint_factor * float(np.quantile(np.abs(residuals), cfg.hint_quantile)))


def _hint_calibration(episodes, rows, cfg: ReferenceConfig) -> dict:
    """A junction command's route-hint fields: the tolerance from its passages' residuals, and how
    many residuals miss the tolerance of the other folds of episodes (out of sample)."""
    found = hint_residuals(episodes, rows)
    if len(found) < 2 * cfg.folds:
        return {}
    eps = np.array([e for e, _ in found])
    r = np.array([x for _, x in found])
    fold = np.unique(eps, return_inverse=True)[1] % cfg.folds
    misses = 0
    for f in range(cfg.folds):
        test = fold == f
        if test.any() and (~test).sum() >= 2:
            misses += int((np.abs(r[test]) > _hint_tolerance(r[~test], cfg)).sum())
    return {
        "hint_tolerance_deg": round(_hint_tolerance(r, cfg), 4),
        "hint_passages": len(r),
        "hint_unlike_out_of_sample": misses,
    }


def _out_of_sample(feats: np.ndarray, eps: np.ndarray, use: list[int], cfg: ReferenceConfig) -> np.ndarray:
    """Per judged passage: unlike the intervals (and holes) of the other folds of episodes."""
    fold = np.unique(eps, return_inverse=True)[1] % cfg.folds
    heading = feats.shape[1] > N_PEAKS
    oos = np.zeros(len(feats), dtype=bool)
    for f in range(cfg.folds):
        test = fold == f
        if test.any() and (~test).sum() >= 2:
            out = outside(feats[test][:, use], intervals(feats[~test], cfg)[use])
            if heading:
                out |= in_holes(feats[test][:, N_PEAKS], yaw_holes(feats[~test][:, N_PEAKS], cfg))
            oos[test] = out
    return oos


def _alarm(hits: int, n: int, cfg: ReferenceConfig) -> tuple[float, int | None]:
    """A signal's out-of-sample rate bound and the alarm count it gives."""
    upper = wilson_upper(hits, n)
    return upper, alarm_count(cfg.window, max(upper, cfg.min_rate), cfg.window_false_alarm)


def _command_reference(
    name: str, rows: list[tuple[int, Judgement]], rules: PassageRules, cfg: ReferenceConfig
) -> CommandReference:
    judged = [(e, j) for e, j in rows if j.kind == "judged"]
    if len(judged) < 2 * cfg.folds:
        return CommandReference(passages=len(judged), episodes=len({e for e, _ in rows}), bounds=None)
    eps = np.array([e for e, _ in judged])
    feats = np.array([j.features for _, j in judged])
    if not cfg.heading:
        feats = feats[:, :N_PEAKS]
    judged_on = judged_features(name, feats.shape[1], cfg)
    oos = _out_of_sample(feats, eps, [FEATURES.index(k) for k in judged_on], cfg)
    hits = int(oos.sum())
    rate_upper, alarm = _alarm(hits, len(judged), cfg)
    framed = [j for _, j in rows if j.frames >= rules.min_frames]
    stops = sum(j.interrupted for j in framed)
    stop_upper, stop_alarm = _alarm(stops, len(framed), cfg)
    unlike_of = dict(zip((id(j) for _, j in judged), oos.tolist(), strict=True))
    either = sum(j.interrupted or unlike_of.get(id(j), False) for j in framed)
    either_upper, either_alarm = _alarm(either, len(framed), cfg)
    combined = (
        {
            "combined": either,
            "combined_of": len(framed),
            "combined_rate_upper": round(either_upper, 5),
            "combined_alarm": either_alarm,
        }
        if cfg.combined
        else {}
    )
    held = FEATURES[: feats.shape[1]]
    return CommandReference(
        passages=len(judged),
        episodes=len(set(eps.tolist())),
        bounds={
            k: [round(float(lo), 5), round(float(hi), 5)]
            for k, (lo, hi) in zip(held, intervals(feats, cfg), strict=True)
        },
        judged_on=list(judged_on),
        yaw_holes=yaw_holes(feats[:, N_PEAKS], cfg) if feats.shape[1] > N_PEAKS else [],
        unlike_out_of_sample=hits,
        unlike_rate_upper=round(rate_upper, 5),
        alarm=alarm,
        interrupted=stops,
        interrupted_of=len(framed),
        interrupted_rate_upper=round(stop_upper, 5),
        interrupted_alarm=stop_alarm,
        **combined,
        turn_quantiles=_turn_quantiles(name, feats),
        turn_yaw_mean=_turn_yaw_mean(name, feats),
        quantiles={
            k: [round(float(x), 4) for x in np.quantile(feats[:, i], QUANTILES)] for i, k in enumerate(held)
        },
    )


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


def turn_percentile(command: int, feats, quantiles: np.ndarray) -> float:
    """Where a passage's commanded-direction peak falls among the demonstrations' (0..1)."""
    x = feats[0] if command == 1 else feats[1]
    k = int(np.searchsorted(quantiles, x, side="right")) - 1  # -1 below every demonstration
    return min(max(k, 0), len(quantiles) - 1) / (len(quantiles) - 1)
