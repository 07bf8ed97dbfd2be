"""``sncm study report``: the study's tables, intervals and figures from finished run folders.

Intervals are from a two-level bootstrap (``N_BOOT`` resamples): seeds with replacement, then the
episodes (or junction probes) of each drawn seed with replacement. A paired difference B - A
resamples the same seeds and the same episode ids for both arms (seed k of one arm is paired with
seed k of the other: the same initial weights and data order), so it carries the pairing. With 3
seeds the seed level dominates: the intervals are honest about how few trainings there are.
NoCrash's paired differences are also given with the routes as the second level (a route's
episodes share start, goal and traffic seed across weathers), as a sensitivity figure.

The report says what it stands on (:func:`completeness`): jobs not finished, runs without a kind of
records or with fewer rows than the others (every table keeps to the rows all runs share), missing
learning-curve points; the primary endpoint's verdict sentence is given only when there is no gap.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from sncm import machine, provenance
from sncm.cli import ArgumentParser
from sncm.evaluation.junctions import KIND_LABELS, KINDS, PROBE_COMMANDS
from sncm.evaluation.records import ProbeRecord
from sncm.evaluation.report import SHORT, TABLE3_ORDER, TASK_SHORT
from sncm.evaluation.runner import read_results
from sncm.tables import read_csv
from sncm.workflows.study import DONE_FILE, SETTINGS_FILE, Arm, load_settings

N_BOOT = 2000
REPORT_FORMAT = "sncm-study-report/1"


def load_runs(dirs: list[Path]) -> dict[str, dict[int, dict]]:
    """arm -> seed -> {episodes, probes, monitor, folder, done} of every finished job under ``dirs``."""
    runs: dict[str, dict[int, dict]] = {}
    for d in dirs:
        for done_path in sorted(Path(d).glob(f"runs/*/{DONE_FILE}")):
            folder = done_path.parent
            done = json.loads(done_path.read_text())
            runs.setdefault(done["arm"], {})[int(done["seed"])] = {
                "done": done,
                "folder": folder,
                "episodes": {r["id"]: r for r in read_results(folder / "bench" / "episodes.jsonl")},
                "probes": {
                    r["id"]: r for r in read_results(folder / "junctions" / "probes.jsonl", ProbeRecord)
                },
                "monitor": json.loads((folder / "monitor.json").read_text())
                if (folder / "monitor.json").exists()
                else {},
                "curve": _curve_probes(folder),
                # NoCrash episodes (the converged study's end point; absent in the short study)
                "nocrash": {r["id"]: r for r in read_results(folder / "nocrash" / "episodes.jsonl")},
            }
    return runs


def _curve_probes(folder: Path) -> dict[int, dict[str, dict]]:
    """step -> probe id -> record, of a run's learning-curve points (``curve/<step>/junctions/``)."""
    out = {}
    for path in sorted(Path(folder).glob("curve/*/junctions/probes.jsonl*")):  # plain or packed (.gz)
        step = path.parent.parent.name
        if step.isdigit() and path.name in ("probes.jsonl", "probes.jsonl.gz"):
            out[int(step)] = {r["id"]: r for r in read_results(path, ProbeRecord)}
    return out


def load_curve_only(dirs: list[Path]) -> dict[str, dict[int, dict]]:
    """arm -> seed -> {curve, done} of the runs trained only to the curve's first point (``curve_runs/``)."""
    out: dict[str, dict[int, dict]] = {}
    for d in dirs:
        for done_path in sorted(Path(d).glob(f"curve_runs/*/{DONE_FILE}")):
            done = json.loads(done_path.read_text())
            out.setdefault(done["arm"], {})[int(done["seed"])] = {
                "done": done,
                "curve": _curve_probes(done_path.parent),
            }
    return out


def _curve_points(runs: dict[str, dict[int, dict]], curve_only: dict[str, dict[int, dict]], arm: str) -> dict:
    """step -> seed -> probe id -> record of one arm's learning curve: every curve point of its end-point
    and curve-only runs, and each end-point run's final step on the curve's probes."""
    got: dict[int, dict[int, dict]] = {}
    for src in (curve_only.get(arm, {}), runs.get(arm, {})):
        for seed, r in src.items():
            for step, probes in r["curve"].items():
                got.setdefault(step, {})[seed] = probes
    curve_ids = set().union(*(set(p) for ps in got.values() for p in ps.values()))
    for seed, r in runs.get(arm, {}).items():
        final = r["done"].get("best_step")
        if final and curve_ids and r.get("probes") and int(final) not in r["curve"]:
            got.setdefault(int(final), {})[seed] = {i: p for i, p in r["probes"].items() if i in curve_ids}
    return got


def completeness(
    runs: dict[str, dict[int, dict]],
    curve_only: dict[str, dict[int, dict]],
    arms: list[str],
    n_seeds: int,
    protocol: dict | None,
) -> dict:
    """What the report stands on, against what the study set out to have: the jobs not finished, the
    finished runs without a kind of records (or with fewer rows than the other runs: every table keeps
    to the rows all runs share), and the learning-curve points missing. ``gaps`` is empty only when
    nothing is; the primary verdict is given only then."""
    protocol = protocol or {}
    seeds = [int(s) for s in protocol.get("seeds", range(n_seeds))]
    missing_jobs = [f"{a}-s{s}" for a in arms for s in seeds if s not in runs.get(a, {})]
    missing_jobs += [
        f"{a}-s{s} (curve only)"
        for a in arms
        for s in protocol.get("curve_only_seeds", [])
        if s not in curve_only.get(a, {})
    ]
    doubled = [f"{a}-s{s}" for a in arms for s in set(runs.get(a, {})) & set(curve_only.get(a, {}))]
    kinds = [("episodes", "CoRL2017 episodes"), ("probes", "junction probes")]
    if any(r["nocrash"] for a in runs.values() for r in a.values()) or "NoCrash" in str(
        protocol.get("primary_endpoint", "")
    ):
        kinds.append(("nocrash", "NoCrash episodes"))
    short: list[str] = []
    counts: dict[str, dict[str, int]] = {}
    for key, what in kinds:
        n = {f"{a}-s{s}": len(r[key]) for a in arms for s, r in sorted(runs.get(a, {}).items())}
        counts[key] = n
        most = max(n.values(), default=0)
        short += [
            f"{job}: {got} {what} of the {most} other runs have" for job, got in n.items() if got < most
        ]
        if most == 0 and n:
            short.append(f"no run has {what}")
    steps = [int(s) for s in protocol.get("curve_steps", [])]
    missing_curve = []
    for group, src in (("", runs), (" (curve only)", curve_only)):
        for a in arms:
            for s, r in sorted(src.get(a, {}).items()):
                final = int(r["done"].get("best_step") or 0)
                have = set(r["curve"]) | ({final} if group == "" and r.get("probes") else set())
                missing_curve += [f"{a}-s{s}{group} step {t}" for t in steps if t <= final and t not in have]
    gaps = (
        [f"not finished: {', '.join(missing_jobs)}"] * bool(missing_jobs)
        + [f"in both runs/ and curve_runs/: {', '.join(doubled)}"] * bool(doubled)
        + short
        + [f"learning-curve point missing: {', '.join(missing_curve)}"] * bool(missing_curve)
    )
    return {
        "expected_seeds": seeds,
        "curve_only_seeds": [int(s) for s in protocol.get("curve_only_seeds", [])],
        "missing_jobs": missing_jobs,
        "doubled": doubled,
        "counts": counts,
        "missing_curve": missing_curve,
        "gaps": gaps,
    }


def _md_completeness(res: dict) -> list[str]:
    c = res.get("completeness")
    if not c:
        return []
    if not c["gaps"]:
        n = {k: max(v.values(), default=0) for k, v in c["counts"].items()}
        rows = ", ".join(f"{v} {k}" for k, v in n.items())
        curve = f", seeds {c['curve_only_seeds']} to the curve's first point" if c["curve_only_seeds"] else ""
        return [
            "## Completeness",
            "",
            f"Every job the study set out to run has finished (seeds {c['expected_seeds']} per arm to the end "
            f"point{curve}); every end-point run has the same rows ({rows}); no learning-curve point is "
            "missing.",
            "",
        ]
    return ["## Completeness: the study is not complete", "", *[f"- {g}" for g in c["gaps"]], ""]


def _turn_ids(ids: list[str], probes: dict) -> list[str]:
    return [i for i in ids if probes[i]["command"] != "follow_lane"]


def learning_curve(
    runs: dict[str, dict[int, dict]], curve_only: dict[str, dict[int, dict]], arms: list[str], rng
) -> dict:
    """Commands followed in the junction test (all four, and the turn commands alone) per arm and step,
    over every seed that has the step (the end point counts at its final step, on the curve's
    probes), with two-level intervals."""
    out: dict = {}
    for a in arms:
        for step, by_seed in sorted(_curve_points(runs, curve_only, a).items()):
            ps = [by_seed[s] for s in sorted(by_seed)]
            ids = sorted(set.intersection(*(set(p) for p in ps)))
            turn = _turn_ids(ids, ps[0])
            out.setdefault(a, {})[step] = {
                "seeds": len(ps),
                "probes": len(ids),
                "turn_probes": len(turn),
                "follow": _boot([np.array([float(p[i]["followed"]) for i in ids]) for p in ps], rng),
                "turn_follow": _boot([np.array([float(p[i]["followed"]) for i in turn]) for p in ps], rng),
            }
    return out


def learning_curve_paired(
    runs: dict[str, dict[int, dict]], curve_only: dict[str, dict[int, dict]], arms: list[str], rng
) -> dict:
    """Each later arm minus the first, per step, on the seeds both arms have at that step (seed k with
    seed k) and the probes both have: the gap in turn commands followed, and where it closes."""
    out: dict = {}
    if len(arms) < 2:
        return out
    base = _curve_points(runs, curve_only, arms[0])
    for b in arms[1:]:
        other = _curve_points(runs, curve_only, b)
        for step in sorted(set(base) & set(other)):
            seeds = sorted(set(base[step]) & set(other[step]))
            if not seeds:
                continue
            ids = sorted(set.intersection(*(set(base[step][s]) & set(other[step][s]) for s in seeds)))
            turn = _turn_ids(ids, base[step][seeds[0]])
            a_vals, b_vals = (
                [np.array([float(got[step][s][i]["followed"]) for i in turn]) for s in seeds]
                for got in (base, other)
            )
            out.setdefault(f"{b} - {arms[0]}", {})[step] = {
                "seeds": len(seeds),
                "turn_probes": len(turn),
                "turn_follow": _boot_paired(a_vals, b_vals, rng),
            }
    return out


def validation_mse(runs: dict[str, dict[int, dict]], arms: list[str]) -> dict:
    """Per arm: the validation action MSE of each seed's served checkpoint (its ``done.json``), and the mean."""
    out = {}
    for a in arms:
        per = {s: runs[a][s]["done"].get("val_action") for s in sorted(runs[a])}
        got = [v for v in per.values() if v is not None]
        out[a] = {"per_seed": per, "mean": float(np.mean(got)) if got else None}
    return out


def _end_kind(r: dict) -> str:
    """How a NoCrash episode ended: goal, time-out, or a collision named by what it hit (a vehicle
    before a pedestrian before anything else, when an episode counts more than one)."""
    if r.get("ended") != "collision":
        return str(r.get("ended"))
    hit = r.get("collisions") or {}
    return "collision " + next((k for k in ("vehicle", "pedestrian", "other") if hit.get(k)), "other")


def nocrash_endings(runs: dict[str, dict[int, dict]], arms: list[str]) -> dict:
    """arm -> task -> ending -> episodes, pooled over seeds (NoCrash records only)."""
    out: dict = {}
    for a in arms:
        for run in runs[a].values():
            for r in run["nocrash"].values():
                cell = out.setdefault(a, {}).setdefault(r["task"], {})
                k = _end_kind(r)
                cell[k] = cell.get(k, 0) + 1
    return out


def plot_learning_curve(curve: dict, path: Path) -> Path:
    """Commands followed vs training steps (left: turn commands, right: all four), one line per arm,
    its 95 % interval shaded, n = seeds at each point."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for ax, key, title in ((axes[0], "turn_follow", "turn commands"), (axes[1], "follow", "all commands")):
        for i, (arm, pts) in enumerate(curve.items()):
            steps = [s for s in sorted(pts) if pts[s][key]]
            if not steps:
                continue
            m = [100 * pts[s][key][0] for s in steps]
            lo, hi = [100 * pts[s][key][1] for s in steps], [100 * pts[s][key][2] for s in steps]
            (line,) = ax.plot(steps, m, "o-", label=arm)
            ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.2)
            for s in steps:
                # seeds per point in a row of its own along the bottom, one row per arm in its
                # colour: beside the points, the two arms' labels print over each other where
                # their points coincide
                ax.text(s, 3 + 6 * i, f"n={pts[s]['seeds']}", fontsize=7, color=line.get_color(), ha="center")
        ax.set(xlabel="training steps", ylim=(0, 100), title=f"junction test, {title} followed [%]")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
    fig.suptitle(
        "Mean over seeds, 95 % two-level bootstrap interval (the curve's probes); n = seeds at each point",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _boot(
    values: list[np.ndarray], rng: np.random.Generator, clusters: list[str] | None = None
) -> tuple[float, float, float] | None:
    """Mean over seeds of the per-seed means, and its two-level bootstrap 95 % interval.

    The first level draws seeds, the second items within a drawn seed. With ``clusters`` (one name
    per item, the same in every seed) the second level draws whole clusters instead of items; with
    one item per cluster the two are the same draw and give the same numbers."""
    values = [np.asarray(v, float) for v in values if len(v)]
    if not values:
        return None
    members = None
    if clusters is not None:
        names = list(dict.fromkeys(clusters))  # in the items' order
        members = [np.array([i for i, c in enumerate(clusters) if c == n]) for n in names]

    def second_level(v: np.ndarray) -> np.ndarray:
        if members is None:
            return v[rng.integers(len(v), size=len(v))]
        return v[np.concatenate([members[j] for j in rng.integers(len(members), size=len(members))])]

    mean = float(np.mean([v.mean() for v in values]))
    stats = np.empty(N_BOOT)
    for b in range(N_BOOT):
        picks = rng.integers(len(values), size=len(values))
        stats[b] = np.mean([second_level(values[k]).mean() for k in picks])
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return mean, float(lo), float(hi)


def _boot_paired(
    a: list[np.ndarray], b: list[np.ndarray], rng: np.random.Generator
) -> tuple[float, float, float] | None:
    """Mean of b - a over paired seeds and items, with the paired two-level bootstrap interval."""
    pairs = [
        (np.asarray(x, float), np.asarray(y, float))
        for x, y in zip(a, b, strict=True)
        if len(x) and len(x) == len(y)
    ]
    if not pairs:
        return None
    diff = [y - x for x, y in pairs]
    return _boot(diff, rng)


def _aligned(runs: dict[int, dict], key: str, ids: list[str], value) -> list[np.ndarray]:
    """Per seed (sorted), the values of items ``ids`` (present in that seed's run)."""
    return [np.array([value(runs[s][key][i]) for i in ids if i in runs[s][key]]) for s in sorted(runs)]


def _common_ids(runs_by_arm: dict[str, dict[int, dict]], key: str, pred) -> list[str]:
    sets = [
        set(k for k, r in run[key].items() if pred(r)) for arm in runs_by_arm.values() for run in arm.values()
    ]
    return sorted(set.intersection(*sets)) if sets else []


def _fmt(ci: tuple[float, float, float] | None, scale: float = 100.0, digits: int = 1) -> str:
    if ci is None:
        return "–"
    m, lo, hi = (scale * v for v in ci)
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _fixed_at(settings: dict) -> str:
    """The commit (and time, where recorded) study.json fixed; "dirty" said where it was."""
    commit = settings.get("commit")
    parts = [f"commit {commit[:7]}" + (", dirty" if settings.get("dirty") else "")] if commit else []
    if settings.get("created_at"):
        parts.append(str(settings["created_at"]))
    return "; ".join(parts) or "no commit recorded"


def _nocrash_sentence(res: dict) -> str:
    nc = res.get("nocrash") or {}
    if not nc:
        return ""
    return f"NoCrash {' and '.join(nc['tasks'])} on the test routes ({nc['episodes']} episodes per run). "


def _lead(ci: tuple[float, float, float], lower_is_better: bool = False) -> int:
    """+1 where b (of a paired b - a) is measurably ahead, -1 where a is, 0 where the interval holds 0."""
    _, lo, hi = ci
    sign = 1 if lo > 0 else -1 if hi < 0 else 0
    return -sign if lower_is_better else sign


def _verdict(
    ci: tuple[float, float, float] | None,
    what: str,
    pair: str,
    lower_is_better: bool = False,
    unit: str = "points",
) -> str:
    """One sentence on a paired difference `pair` ("b - a"), naming the arm that is ahead.

    For a rate where lower is better (a mismatch rate) a negative difference puts b ahead."""
    if ci is None:
        return f"{what}: not measured."
    b, a = pair.split(" - ", 1)
    m, lo, hi = (100 * v for v in ci)
    span = f"{b} - {a} = {m:+.1f} {unit}, 95 % interval {lo:.1f} to {hi:.1f}"
    lead = _lead(ci, lower_is_better)
    if lead:
        return f"{what}: {b if lead > 0 else a} is ahead by {abs(m):.1f} {unit} ({span}, excludes zero)."
    return f"{what}: no measurable difference ({span}, includes zero)."


def analyse(runs: dict[str, dict[int, dict]], arm_order: list[str], seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    arms = [a for a in arm_order if a in runs]
    ep_ids = _common_ids(runs, "episodes", lambda r: True)
    pr_ids = _common_ids(runs, "probes", lambda r: True)
    turn_ids = [
        i
        for i in pr_ids
        if all(runs[a][s]["probes"][i]["command"] != "follow_lane" for a in arms for s in runs[a])
    ]
    any_run = next(iter(runs[arms[0]].values()))
    episodes = any_run["episodes"]
    probes = any_run["probes"]
    conds = [c for c in TABLE3_ORDER if any(episodes[i]["condition"] == c for i in ep_ids)]
    tasks = [t for t in TASK_SHORT if any(episodes[i]["task"] == t for i in ep_ids)]
    out: dict = {
        "arms": arms,
        "seeds": {a: sorted(runs[a]) for a in arms},
        "episodes": len(ep_ids),
        "probes": len(pr_ids),
        "conditions": conds,
        "tasks": tasks,
    }
    success = lambda r: float(r["success"])  # noqa: E731
    followed = lambda r: float(r["followed"])  # noqa: E731
    mismatch = lambda r: 1.0 - float(r["followed"])  # noqa: E731
    # the seed's Table 2 averages cells (condition x task): each episode weighs 1 / its cell's size,
    # scaled so the mean of the weighted values is the mean over cells ("all" pools episodes)
    cell_of = {i: (episodes[i]["condition"], episodes[i]["task"]) for i in ep_ids}
    sizes = {c: sum(1 for x in cell_of.values() if x == c) for c in set(cell_of.values())}
    weight = {i: len(ep_ids) / (len(sizes) * sizes[cell_of[i]]) for i in ep_ids}
    by_cell = lambda r: float(r["success"]) * weight[r["id"]]  # noqa: E731
    out["success"] = {
        a: {
            "all": _boot(_aligned(runs[a], "episodes", ep_ids, success), rng),
            "cells": _boot(_aligned(runs[a], "episodes", ep_ids, by_cell), rng),
        }
        for a in arms
    }
    for a in arms:
        for c in conds:
            for t in tasks:
                ids = [i for i in ep_ids if episodes[i]["condition"] == c and episodes[i]["task"] == t]
                out["success"][a][f"{c}/{t}"] = _boot(_aligned(runs[a], "episodes", ids, success), rng)
    out["junction"] = {}
    for a in arms:
        j = {"turn_mismatch": _boot(_aligned(runs[a], "probes", turn_ids, mismatch), rng)}
        for c in PROBE_COMMANDS:
            ids = [i for i in pr_ids if probes[i]["command"] == c]
            j[f"follow/{c}"] = _boot(_aligned(runs[a], "probes", ids, followed), rng)
        for k in KINDS:
            ids = [i for i in pr_ids if probes[i]["kind"] == k]
            j[f"follow/{k}"] = _boot(_aligned(runs[a], "probes", ids, followed), rng)
        out["junction"][a] = j
    # its own stream: the primary endpoint's interval does not move when another table's cells change
    out["nocrash"] = _nocrash(runs, arms, np.random.default_rng([seed, 3]))
    out["confusion"] = {a: _confusion(runs[a]) for a in arms}
    out["corl_mismatch"] = {a: _corl_mismatch(runs[a]) for a in arms}
    out["monitor_db"] = {
        a: {
            c: _mean([runs[a][s]["monitor"].get("commands", {}).get(c, {}).get("distance") for s in runs[a]])
            for c in PROBE_COMMANDS
        }
        for a in arms
    }
    out["paired"] = {}
    if len(arms) >= 2:
        base = arms[0]
        for b in arms[1:]:
            shared = sorted(set(runs[base]) & set(runs[b]))
            ra, rb = {s: runs[base][s] for s in shared}, {s: runs[b][s] for s in shared}
            p = {
                "success/all": _boot_paired(
                    _aligned(ra, "episodes", ep_ids, success), _aligned(rb, "episodes", ep_ids, success), rng
                ),
                "success/cells": _boot_paired(
                    _aligned(ra, "episodes", ep_ids, by_cell), _aligned(rb, "episodes", ep_ids, by_cell), rng
                ),
                "junction_turn_mismatch": _boot_paired(
                    _aligned(ra, "probes", turn_ids, mismatch),
                    _aligned(rb, "probes", turn_ids, mismatch),
                    rng,
                ),
            }
            for key, ids in [
                *((c, [i for i in pr_ids if probes[i]["command"] == c]) for c in PROBE_COMMANDS),
                *((k, [i for i in pr_ids if probes[i]["kind"] == k]) for k in KINDS),
            ]:
                p[f"junction_follow/{key}"] = _boot_paired(
                    _aligned(ra, "probes", ids, followed), _aligned(rb, "probes", ids, followed), rng
                )
            for c in conds:
                for t in tasks:
                    ids = [i for i in ep_ids if episodes[i]["condition"] == c and episodes[i]["task"] == t]
                    p[f"success/{c}/{t}"] = _boot_paired(
                        _aligned(ra, "episodes", ids, success), _aligned(rb, "episodes", ids, success), rng
                    )
            out["paired"][f"{b} - {base}"] = p
    return out


def _nocrash(runs: dict[str, dict[int, dict]], arms: list[str], rng: np.random.Generator) -> dict:
    """NoCrash success per task and arm, and each later arm's paired difference to the first, on the
    episodes every run with NoCrash records has (runs without any are left out here and named by
    :func:`completeness`; an empty dict when an arm has none).

    ``paired_routes``: the same paired difference with the routes as the second level (each route
    with its weathers resampled together): the episodes of one route share start, goal and traffic
    seed across the weathers, so they are not independent draws. A sensitivity figure beside the
    protocol's interval (seeds, then episodes), not a replacement for it."""
    runs = {a: {s: r for s, r in runs[a].items() if r["nocrash"]} for a in arms}
    if not all(runs[a] for a in arms):
        return {}
    ids = _common_ids(runs, "nocrash", lambda r: True)
    some = next(iter(runs[arms[0]].values()))["nocrash"]
    tasks = [t for t in ("empty", "regular", "dense") if any(some[i]["task"] == t for i in ids)]
    success = lambda r: float(r["success"])  # noqa: E731
    out: dict = {
        "episodes": len(ids),
        "tasks": tasks,
        "routes": {},  # per task: the regular task's routes are not the dense task's
        "success": {},
        "paired": {},
    }
    for t in tasks:
        tid = [i for i in ids if some[i]["task"] == t]
        out["routes"][t] = len({_route_of(i) for i in tid})
        out["success"][t] = {a: _boot(_aligned(runs[a], "nocrash", tid, success), rng) for a in arms}
        for b in arms[1:]:
            shared = sorted(set(runs[arms[0]]) & set(runs[b]))
            ra, rb = {k: runs[arms[0]][k] for k in shared}, {k: runs[b][k] for k in shared}
            xa, xb = _aligned(ra, "nocrash", tid, success), _aligned(rb, "nocrash", tid, success)
            out["paired"].setdefault(f"{b} - {arms[0]}", {})[t] = _boot_paired(xa, xb, rng)
            routes = [_route_of(i) for i in tid]
            diff = [y - x for x, y in zip(xa, xb, strict=True)]
            out.setdefault("paired_routes", {}).setdefault(f"{b} - {arms[0]}", {})[t] = _boot(
                diff, rng, clusters=routes
            )
            out.setdefault("per_seed", {}).setdefault(f"{b} - {arms[0]}", {})[t] = {
                k: float(y.mean() - x.mean()) for k, x, y in zip(shared, xa, xb, strict=True) if len(x)
            }
    return out


def _route_of(episode_id: str) -> str:
    """A NoCrash episode's route (its id without the weather: ``test/r0/training/regular/e007``)."""
    return "/".join(p for p in episode_id.split("/") if not (p[:1] == "w" and p[1:].isdigit()))


def _per_seed_sentence(per_seed: dict[int, float] | None, pair: str) -> str:
    """The paired difference seed by seed, and how many seeds agree in sign: with three seeds the
    bootstrap's seed level has only ten distinct draws, so the reader also gets the seeds themselves."""
    if not per_seed:
        return ""
    pos, neg = sum(v > 0 for v in per_seed.values()), sum(v < 0 for v in per_seed.values())
    each = ", ".join(f"s{k} {100 * v:+.1f}" for k, v in sorted(per_seed.items()))
    b = pair.split(" - ", 1)[0]
    return f"Per seed ({pair}): {each} points ({b} ahead on {pos} of {len(per_seed)} seeds, behind on {neg})."


def _mean(xs) -> float | None:
    xs = [float(x) for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _confusion(arm_runs: dict[int, dict]) -> dict[str, dict[str, int]]:
    from sncm.evaluation.junctions import EXIT_COLUMNS

    table = {c: dict.fromkeys(EXIT_COLUMNS, 0) for c in PROBE_COMMANDS}
    for run in arm_runs.values():
        for r in run["probes"].values():
            table[r["command"]][r["exit"]] += 1
    return {c: row for c, row in table.items() if sum(row.values())}


def _corl_mismatch(arm_runs: dict[int, dict]) -> dict:
    from sncm.evaluation.metrics import cell_metrics

    m = cell_metrics([r for run in arm_runs.values() for r in run["episodes"].values()])
    return {
        "rate": m["mismatch_rate"],
        "passages": m["junctions_commanded"],
        "by_command": m["mismatch_by_command"],
        "coverage": m.get("coverage"),
    }


# -- figures ---------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(runs: dict[str, dict[int, dict]], path: Path) -> Path:
    """Training curves of every run: action loss, matching term (train), validation D_B and action MSE."""
    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ["-", "--", ":", "-."]
    for ai, (arm, seeds) in enumerate(runs.items()):
        for s, run in seeds.items():
            tdir = run["folder"] / "train"
            if not tdir.exists():  # the converged study: the recipe's run holds the trainer's folder
                tdir = run["folder"] / "recipe" / "train"
            tr = read_csv(tdir / "train.csv", missing_ok=True)
            va = read_csv(tdir / "val.csv", missing_ok=True)
            kw = {
                "color": colours[ai % len(colours)],
                "ls": styles[s % len(styles)],
                "lw": 1.2,
                "label": f"{arm} seed {s}",
            }
            axes[0].plot([r["step"] for r in tr], [r["action"] for r in tr], **kw)
            axes[1].plot([r["step"] for r in tr], [r["matching"] for r in tr], **kw)
            axes[2].plot([r["step"] for r in va], [r["matching"] for r in va], marker=".", **kw)
            axes[3].plot([r["step"] for r in va], [r["action"] for r in va], marker=".", **kw)
    for ax, title in zip(
        axes,
        (
            "train action loss",
            "train matching term (D_B)",
            "validation D_B (eval outputs, mean)",
            "validation action MSE",
        ),
        strict=True,
    ):
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("step")
        ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_summary(res: dict, path: Path) -> Path:
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.8))
    arms = res["arms"]
    for ax, key, title in (
        (a1, lambda a: res["success"][a]["all"], "CoRL2017 success [%] (pooled episodes)"),
        (a2, lambda a: res["junction"][a]["turn_mismatch"], "junction test: turn commands not followed [%]"),
    ):
        vals = [key(a) for a in arms]
        m = [100 * v[0] if v else 0 for v in vals]
        err = [
            [100 * (v[0] - v[1]) if v else 0 for v in vals],
            [100 * (v[2] - v[0]) if v else 0 for v in vals],
        ]
        ax.bar(
            arms,
            m,
            yerr=err,
            capsize=5,
            color=["tab:gray", "tab:blue", "tab:orange", "tab:green"][: len(arms)],
        )
        ax.set_title(title + "\nmean over seeds, 95 % bootstrap interval", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def bundle_of(folder: Path) -> Path | None:
    """The bundle a finished run served (``bundle/``, or the converged study's ``recipe/bundle/``), or
    None where the folder holds records only (a packed, committed copy)."""
    for b in (Path(folder) / "bundle", Path(folder) / "recipe" / "bundle"):
        if (b / "manifest.json").exists():
            return b
    return None


def fig6_cases(
    runs: dict[str, dict[int, dict]], a: str, b: str, limit: int = 3, seeds: list[int] | None = None
) -> list[tuple[str, int]]:
    """Probe ids (and a seed) where arm ``a`` took a wrong exit and ``b`` followed, most seeds first;
    ``seeds``: only these seeds (those whose bundles are here to re-drive)."""
    scores: dict[str, list[int]] = {}
    for s in sorted(set(runs[a]) & set(runs[b]) & set(runs[a] if seeds is None else seeds)):
        for pid, r in runs[a][s]["probes"].items():
            rb = runs[b][s]["probes"].get(pid)
            if rb is not None and r["command"] != "follow_lane" and not r["followed"] and rb["followed"]:
                scores.setdefault(pid, []).append(s)
    ranked = sorted(scores.items(), key=lambda kv: (-len(kv[1]), kv[0]))
    return [(pid, seeds[0]) for pid, seeds in ranked[:limit]]


def record_probe_frames(
    bundle: Path, probe_id: str, every: int = 6, count: int = 8
) -> list[tuple[np.ndarray, str]]:
    """Re-drive one probe with a served bundle, keeping every ``every``-th frame and its command."""
    from sncm.clients.agent import DrivingAgent, ServedPolicy
    from sncm.clients.client import ActClient
    from sncm.clients.serve import ServeProcess
    from sncm.evaluation.bench import BENCH_SERVE_ARGS
    from sncm.evaluation.harness import AgentDriver, Scene
    from sncm.evaluation.junctions import build_probes, run_probe

    cond = probe_id.split("/")[0]
    probe = next(p for p in build_probes((cond,)) if p.id == probe_id)
    kept: list[tuple[np.ndarray, str]] = []

    class Recording(AgentDriver):
        def control(self, obs):
            self.k = getattr(self, "k", -1) + 1
            if self.k % every == 0 and len(kept) < count:
                kept.append((obs.frame.copy(), str(getattr(obs.command, "label", obs.command))))
            return super().control(obs)

    with ServeProcess(bundle, extra_args=BENCH_SERVE_ARGS) as server, ActClient(server.url) as client:
        run_probe(probe, Recording(DrivingAgent(ServedPolicy(client)), "record"), Scene())
    return kept


def plot_fig6(cases: list[dict], path: Path) -> Path:
    """Rows of camera strips (one per arm per case), the command drawn on each frame."""
    plt = _plt()
    rows = [(c["title"], arm, frames) for c in cases for arm, frames in c["strips"].items()]
    n = max(len(f) for _, _, f in rows)
    fig, axes = plt.subplots(len(rows), n, figsize=(1.9 * n, 1.05 * len(rows) + 0.3), squeeze=False)
    for i, (title, arm, frames) in enumerate(rows):
        for j in range(n):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            if j < len(frames):
                frame, cmd = frames[j]
                ax.imshow(frame)
                ax.text(3, 12, cmd, color="yellow", fontsize=7, weight="bold")
        axes[i, 0].set_ylabel(f"{arm}", fontsize=7)
        if i == 0 or rows[i - 1][0] != title:  # one title per case, over its first strip
            axes[i, n // 2].set_title(title, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# -- the report ------------------------------------------------------------------------------------
def markdown(res: dict, settings: dict, figures: dict[str, str]) -> str:
    """The report: one function a section (settings and Tables 2/3, paired differences, the junction
    test, CoRL mismatch, the monitor's D_B), then the figures."""
    L = _md_tables(res, settings) + _md_completeness(res)
    if res.get("primary"):
        p = res["primary"]
        L += [
            "## Primary endpoint (named before the first result)",
            "",
            f"{p['endpoint']}.",
            "",
            f"**{p['verdict']}**",
            "",
        ]
        if p.get("paired_routes") and p.get("paired"):
            n = ((res.get("nocrash") or {}).get("routes") or {}).get("regular")
            L += [
                f"Sensitivity (not the protocol's interval): with the routes as the second level ({n} "
                "routes, each with its weathers drawn together, since a route's episodes share start, goal "
                f"and traffic seed) the same paired difference is {_fmt(p['paired_routes'])} points.",
                "",
            ]
        a, b = res["arms"][0], res["arms"][1] if len(res["arms"]) > 1 else None
        seeds = _per_seed_sentence(p.get("per_seed"), f"{b} - {a}") if b else ""
        if seeds:
            n = len(p["per_seed"])
            L += [
                seeds + f" With {n} seed{'s' * (n != 1)} the bootstrap's seed level has only "
                f"{math.comb(2 * n - 1, n)} distinct draws, so the interval can understate the spread "
                "from one seed to the next; the seeds themselves are given for that.",
                "",
            ]
    L += _md_nocrash(res) + _md_curve(res) + _md_paired(res) + _md_junction(res) + _md_validation(res)
    L += _md_corl_mismatch(res)
    L += _md_monitor(res)
    L += ["", "## Figures", ""] + [f"- {k}: ![{k}]({v})" for k, v in figures.items()]
    return "\n".join(L) + "\n"


def _md_tables(res: dict, settings: dict) -> list[str]:
    """Title, settings, the Table 2 and Table 3 layouts."""
    arms, conds, tasks = res["arms"], res["conditions"], res["tasks"]
    protocol = res.get("protocol") or {}
    if protocol.get("recipe"):  # the converged study: a recipe, its final checkpoint, its serving
        training = (
            f"Training: {protocol['recipe']}, matching weight {protocol.get('matching_weight')}; the final "
            f"checkpoint exported and served ({protocol.get('serving', '?')})."
        )
    else:
        training = (
            f"Training: preset `{settings.get('preset')}`, batch {settings.get('batch_size')}, at most "
            f"{settings.get('steps')} steps or {settings.get('train_minutes')} minutes per run; best.pt (lowest "
            "validation action MSE) exported and served."
        )
    return [
        "# sncm study: SNCM against CIL",
        "",
        f"Arms {', '.join(arms)}; seeds {res['seeds']}; the same data, budget, batch and seeds in every arm. "
        f"{training} "
        f"Evaluation over /act: the junction test ({res['probes']} probes per run) and CoRL2017 at "
        f"{settings.get('bench_episodes')} episodes per task and weather ({res['episodes']} episodes per run). "
        f"{_nocrash_sentence(res)}Settings fixed in study.json when the study started "
        f"({_fixed_at(settings)}).",
        "",
        "Figures are means over seeds with a 95 % two-level bootstrap interval (seeds, then episodes or probes).",
        "",
        "## Table 2 layout: average success rate [%]",
        "",
        "Over cells: each condition x task cell weighs the same (the seed's Table 2); pooled: every episode "
        "weighs the same (a condition with more weathers weighs more).",
        "",
        "| Method | Success rate, over cells | pooled episodes |",
        "|---|---|---|",
        *[
            f"| {a} | {_fmt(res['success'][a].get('cells'))} | {_fmt(res['success'][a]['all'])} |"
            for a in arms
        ],
        "",
        "## Table 3 layout: success rate [%] per condition and task",
        "",
        "| Method | " + " | ".join(f"{SHORT[c]} {TASK_SHORT[t]}" for c in conds for t in tasks) + " |",
        "|" + "---|" * (1 + len(conds) * len(tasks)),
        *[
            f"| {a} | "
            + " | ".join(_fmt(res["success"][a].get(f"{c}/{t}"), digits=0) for c in conds for t in tasks)
            + " |"
            for a in arms
        ],
        "",
    ]


def primary_endpoint(folder: Path, res: dict) -> dict | None:
    """The endpoint ``protocol.json`` names before any result (the converged study: NoCrash regular,
    paired later arm - first arm) and its verdict sentence; None for a study without one."""
    path = Path(folder) / "protocol.json"
    if not path.exists():
        return None
    named = json.loads(path.read_text()).get("primary_endpoint", "")
    nc = res.get("nocrash") or {}
    if not named.startswith("NoCrash regular"):
        return {"endpoint": named, "verdict": "The primary endpoint is not one this report computes."}
    if len(res["arms"]) < 2:
        return {"endpoint": named, "verdict": "Only one arm has finished runs: no paired verdict yet."}
    a, b = res["arms"][0], res["arms"][1]
    ci = (nc.get("paired", {}).get(f"{b} - {a}") or {}).get("regular")
    gaps = (res.get("completeness") or {}).get("gaps", [])
    if gaps:
        verdict = f"No verdict: the study is not complete ({'; '.join(gaps)})."
    elif ci is None:
        verdict = f"No NoCrash regular records for both {a} and {b} yet: no verdict."
    else:
        m, lo, hi = (100 * v for v in ci)
        lead = _lead(ci)
        if lead > 0:
            verdict = f"At convergence {b} is ahead of {a} by {m:.1f} points [{lo:.1f}, {hi:.1f}]"
        elif lead < 0:
            verdict = (
                f"At convergence {b} is behind {a} by {-m:.1f} points ({b} - {a} = {m:+.1f} "
                f"[{lo:.1f}, {hi:.1f}])"
            )
        else:
            verdict = (
                f"At convergence {b} is neither measurably ahead of nor behind {a}: {m:+.1f} points "
                f"[{lo:.1f}, {hi:.1f}]"
            )
        verdict += " of NoCrash-regular success (paired, 95 % two-level bootstrap over seeds and episodes)."
    per_seed = (nc.get("per_seed", {}).get(f"{b} - {a}") or {}).get("regular")
    routes = (nc.get("paired_routes", {}).get(f"{b} - {a}") or {}).get("regular")
    return {
        "endpoint": named,
        "paired": ci,
        "paired_routes": routes,
        "per_seed": per_seed,
        "verdict": verdict,
    }


def _md_nocrash(res: dict) -> list[str]:
    """NoCrash success per task (test routes, as the runs drove them) and the paired differences."""
    nc = res.get("nocrash") or {}
    if not nc:
        return []
    arms, tasks = res["arms"], nc["tasks"]
    L = [
        "## NoCrash success [%] (test routes; a collision or the time-out fails an episode)",
        "",
        f"{nc['episodes']} episodes per run, the same ones (route, weather, traffic seed) for every seed: "
        "the spread is the seeds', not traffic repetitions'.",
        "",
        "| Method | " + " | ".join(t for t in tasks) + " |",
        "|" + "---|" * (1 + len(tasks)),
        *[f"| {a} | " + " | ".join(_fmt(nc["success"][t][a]) for t in tasks) + " |" for a in arms],
        "",
    ]
    for name, p in nc["paired"].items():
        for t in tasks:
            L += [_verdict(p[t], f"NoCrash {t}, paired {name}", name)]
            L += [x for x in [_per_seed_sentence(nc.get("per_seed", {}).get(name, {}).get(t), name)] if x]
        L += [""]
    ends = res.get("nocrash_endings") or {}
    kinds = sorted({k for a in ends.values() for cell in a.values() for k in cell})
    if ends:
        L += [
            "How the episodes ended (all seeds pooled):",
            "",
            "| arm | task | " + " | ".join(kinds) + " |",
            "|" + "---|" * (2 + len(kinds)),
            *[
                f"| {a} | {t} | " + " | ".join(str(ends[a][t].get(k, 0)) for k in kinds) + " |"
                for a in arms
                for t in tasks
                if t in ends.get(a, {})
            ],
            "",
        ]
    return L


def _md_validation(res: dict) -> list[str]:
    """The validation action MSE of each arm's served checkpoints."""
    val = res.get("validation_mse") or {}
    if not any(v["mean"] is not None for v in val.values()):
        return []
    fmt = lambda v: "–" if v is None else f"{v:.4f}"  # noqa: E731
    return [
        "## Validation action MSE of the served checkpoints (the expert's validation recordings)",
        "",
        "| arm | mean | per seed |",
        "|---|---|---|",
        *[
            f"| {a} | {fmt(v['mean'])} | "
            + ", ".join(f"s{s} {fmt(x)}" for s, x in v["per_seed"].items())
            + " |"
            for a, v in val.items()
        ],
        "",
    ]


def _md_curve(res: dict) -> list[str]:
    """The learning curve as a table: commands followed per arm and step (turns, then all four)."""
    curve = res.get("learning_curve") or {}
    if not any(len(p) > 1 for p in curve.values()):
        return []
    steps = sorted({s for p in curve.values() for s in p})
    L = [
        "## Learning curve: junction-test commands followed [%] (the curve's probes; n = seeds)",
        "",
        "| Method | " + " | ".join(f"step {s}" for s in steps) + " |",
        "|" + "---|" * (1 + len(steps)),
    ]
    for arm, pts in curve.items():
        for key, what in (("turn_follow", "turns"), ("follow", "all")):
            cells = [
                f"{_fmt(pts[s][key])} (n={pts[s]['seeds']})" if s in pts and pts[s][key] else "–"
                for s in steps
            ]
            L.append(f"| {arm}, {what} | " + " | ".join(cells) + " |")
    for name, pts in (res.get("learning_curve_paired") or {}).items():
        cells = [
            f"{_fmt(pts[s]['turn_follow'])} (n={pts[s]['seeds']})"
            if s in pts and pts[s]["turn_follow"]
            else "–"
            for s in steps
        ]
        L.append(f"| **{name}**, turns (paired, points) | " + " | ".join(cells) + " |")
    return L + [""]


def _md_paired(res: dict) -> list[str]:
    """Each arm pair's paired difference: average success, junction mismatch, per cell."""
    conds, tasks = res["conditions"], res["tasks"]
    L: list[str] = []
    for name, p in res["paired"].items():
        L += [
            f"## Paired difference {name}",
            "",
            _verdict(p.get("success/cells"), "Average CoRL success over cells (Table 2)", name),
            _verdict(p["success/all"], "Average CoRL success over pooled episodes", name),
            _verdict(
                p["junction_turn_mismatch"],
                "Junction-test mismatch rate (turn commands; lower is better)",
                name,
                lower_is_better=True,
            ),
            "",
            f"| cell | {name} success [points, 95 %] |",
            "|---|---|",
        ]
        L += [
            f"| {SHORT[c]} {TASK_SHORT[t]} | {_fmt(p.get(f'success/{c}/{t}'), digits=0)} |"
            for c in conds
            for t in tasks
        ]
        L.append("")
    return L


def _md_junction(res: dict) -> list[str]:
    """Command following per command and junction kind, and the command x exit confusion."""
    arms = res["arms"]
    L: list[str] = []
    L += [
        "## Command following in the junction test [%]",
        "",
        "| arm | "
        + " | ".join(PROBE_COMMANDS)
        + " | "
        + " | ".join(KIND_LABELS[k] for k in KINDS)
        + " | turn mismatch |",
        "|" + "---|" * (2 + len(PROBE_COMMANDS) + len(KINDS)),
    ]
    for a in arms:
        j = res["junction"][a]
        L.append(
            f"| {a} | "
            + " | ".join(_fmt(j[f"follow/{c}"], digits=0) for c in PROBE_COMMANDS)
            + " | "
            + " | ".join(_fmt(j[f"follow/{k}"], digits=0) for k in KINDS)
            + f" | {_fmt(j['turn_mismatch'])} |"
        )
    for name, p in res.get("paired", {}).items():  # the paired difference per cell, in points
        L.append(
            f"| **{name}** (paired, points) | "
            + " | ".join(_fmt(p.get(f"junction_follow/{c}"), digits=0) for c in PROBE_COMMANDS)
            + " | "
            + " | ".join(_fmt(p.get(f"junction_follow/{k}"), digits=0) for k in KINDS)
            + f" | {_fmt(p.get('junction_turn_mismatch'))} |"
        )
    L += ["", "### Command x exit, all seeds and probes", ""]
    for a in arms:
        conf = res["confusion"][a]
        cols = list(next(iter(conf.values())).keys()) if conf else []
        L += [
            f"**{a}**",
            "",
            "| command \\ exit | " + " | ".join(cols) + " |",
            "|" + "---|" * (1 + len(cols)),
            *[f"| {c} | " + " | ".join(str(row[e]) for e in cols) + " |" for c, row in conf.items()],
            "",
        ]
    return L


def _md_corl_mismatch(res: dict) -> list[str]:
    """CoRL2017 command mismatch per arm and command."""
    arms = res["arms"]
    L: list[str] = []
    L += [
        "## CoRL2017 command mismatch (T/X junctions, all seeds pooled)",
        "",
        "| arm | mismatch | left | right | straight | passages | coverage |",
        "|---|---|---|---|---|---|---|",
    ]
    for a in arms:
        m = res["corl_mismatch"][a]
        pct = lambda v: "–" if v is None else f"{100 * v:.1f} %"  # noqa: E731
        L.append(
            f"| {a} | {pct(m['rate'])} | {pct(m['by_command']['left'])} | {pct(m['by_command']['right'])} | "
            f"{pct(m['by_command']['straight'])} | {m['passages']} | {pct(m['coverage'])} |"
        )
    return L


def _md_monitor(res: dict) -> list[str]:
    """The service's D_B per arm and command after each run's drive."""
    arms = res["arms"]
    if all(v is None for a in arms for v in res["monitor_db"][a].values()):
        return []  # no run was watched by the service's monitor (the converged study)
    L: list[str] = []
    L += [
        "",
        "## D_B of the served steering against the priors (the service's /monitor after each run's drive; mean "
        "over seeds)",
        "",
        "| arm | " + " | ".join(PROBE_COMMANDS) + " |",
        "|" + "---|" * (1 + len(PROBE_COMMANDS)),
    ]
    for a in arms:
        L.append(
            f"| {a} | "
            + " | ".join(
                "–" if res["monitor_db"][a][c] is None else f"{res['monitor_db'][a][c]:.3f}"
                for c in PROBE_COMMANDS
            )
            + " |"
        )
    return L


def write_report(dirs: list[Path], out: Path, *, figures: bool = True) -> dict[str, Path]:
    """Merge the finished runs of ``dirs`` and write report.md, results.json and the PNGs into ``out``."""
    dirs = [Path(d) for d in dirs]
    settings = json.loads((dirs[0] / SETTINGS_FILE).read_text())
    st = load_settings(dirs[0])
    runs = load_runs(dirs)
    if not runs:
        raise ValueError(f"no finished runs (runs/*/{DONE_FILE}) under {', '.join(map(str, dirs))}")
    order = [Arm.parse(a).name for a in st.arms] + sorted(
        a for a in runs if a not in {Arm.parse(x).name for x in st.arms}
    )
    res = analyse(runs, order)
    curve_only = load_curve_only(dirs)
    protocol_path = dirs[0] / "protocol.json"
    res["protocol"] = json.loads(protocol_path.read_text()) if protocol_path.exists() else None
    res["completeness"] = completeness(runs, curve_only, res["arms"], st.seeds, res["protocol"])
    res["primary"] = primary_endpoint(dirs[0], res)
    res["learning_curve"] = learning_curve(runs, curve_only, res["arms"], np.random.default_rng(1))
    res["learning_curve_paired"] = learning_curve_paired(
        runs, curve_only, res["arms"], np.random.default_rng(2)
    )
    res["validation_mse"] = validation_mse(runs, res["arms"])
    res["nocrash_endings"] = nocrash_endings(runs, res["arms"]) if res["nocrash"] else {}
    out.mkdir(parents=True, exist_ok=True)
    figs: dict[str, str] = {}
    if figures and any(len(p) > 1 for p in res["learning_curve"].values()):
        figs["learning curve"] = plot_learning_curve(res["learning_curve"], out / "learning_curve.png").name
    if figures:
        figs["training curves"] = plot_curves(runs, out / "training_curves.png").name
        figs["summary"] = plot_summary(res, out / "summary.png").name
        if len(res["arms"]) >= 2:
            figs.update(_case_figures(runs, res["arms"][0], res["arms"][1], out))
    res["figures"] = figs
    paths = {"json": out / "results.json", "markdown": out / "report.md"}
    paths["json"].write_text(
        json.dumps(
            {
                "format": REPORT_FORMAT,
                "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "machine": machine.describe(),  # where the report was built; each run's done.json has its own
                "provenance": provenance.describe(base=out),
                "settings": settings,
                **res,
            },
            indent=1,
            default=str,
        )
    )
    paths["markdown"].write_text(markdown(res, settings, figs))
    return paths


def _case_figures(runs: dict, a: str, b: str, out: Path) -> dict[str, str]:
    """Fig. 6 style strips (a wrong, b right; and the reverse) and Fig. 7 style heatmaps on their frames."""
    from sncm.workflows.visualize import bundle_activations, heatmaps, plot_grid

    figs: dict[str, str] = {}
    # the seeds whose bundles both arms still have (a packed copy keeps a job's bundle only where it
    # was committed with it); the strips and heatmaps come from those seeds, and their label says so
    seeds = [
        s
        for s in sorted(set(runs[a]) & set(runs[b]))
        if all(bundle_of(runs[arm][s]["folder"]) is not None for arm in (a, b))
    ]
    if not seeds:
        return figs  # records without their bundles: nothing to re-drive
    of = "" if len(seeds) == len(set(runs[a]) & set(runs[b])) else f"; seed {', '.join(map(str, seeds))} only"
    frames_for_fig7 = []
    for first, second, name in ((a, b, "fig6_cases.png"), (b, a, "fig6_reverse.png")):
        cases = []
        for pid, seed in fig6_cases(runs, first, second, seeds=seeds):
            strips = {
                f"{arm} s{seed}": record_probe_frames(bundle_of(runs[arm][seed]["folder"]), pid)
                for arm in (first, second)
            }
            cases.append({"title": f"{pid}: {first} mismatched, {second} followed", "strips": strips})
            frames_for_fig7 += [f for f, _ in strips[f"{first} s{seed}"][2:6:2]]
        if cases:
            figs[f"Fig. 6 style ({first} wrong, {second} right{of})"] = plot_fig6(cases, out / name).name
    if frames_for_fig7:
        frames = np.stack(frames_for_fig7[:6])
        maps = {
            arm: heatmaps(bundle_activations(bundle_of(runs[arm][seeds[0]]["folder"]), frames))
            for arm in (a, b)
        }
        figs[f"Fig. 7 style first-layer heatmaps (seed {seeds[0]})"] = plot_grid(
            frames, maps, out / "fig7_heatmaps.png"
        ).name
    return figs


def main(argv: list[str]) -> int:
    p = ArgumentParser(prog="sncm study report", description="Merge finished study runs; write the report.")
    p.add_argument(
        "dirs", nargs="+", type=Path, help="study folders (the first one's study.json gives the settings)"
    )
    p.add_argument("--out", type=Path, default=None, help="where to write (default: the first folder)")
    p.add_argument("--no-figures", action="store_true", help="tables only (no re-driven probes, no PNGs)")
    args = p.parse_args(argv)
    try:
        paths = write_report(args.dirs, args.out or args.dirs[0], figures=not args.no_figures)
    except (ValueError, OSError, KeyError) as exc:
        print(f"sncm study report: error: {exc}", file=sys.stderr)
        return 2
    print(paths["markdown"].read_text())
    return 0
