"""``sncm-bench nocrash``: the NoCrash benchmark (Codevilla et al. 2019, "Exploring the limitations
of behavior cloning for autonomous driving") on the embedded towns.

    sncm-bench nocrash --policy expert --out runs/nocrash/expert          # the ceiling, no network
    sncm-bench nocrash --bundle runs/demo/bundle --out runs/nocrash/mine --expert benchmarks/results/nocrash/expert
    sncm-bench nocrash --bundle B --routes validation --out runs/nocrash/val   # choose recipes here, never on test
    sncm-bench nocrash report runs/nocrash/mine [--expert DIR]              # rebuild from the records

The protocol, as the reference (carla-simulator/driving-benchmarks, ``version084/driving_benchmarks/
carla100``) defines it, and what the embedded towns change:

- **Tasks**: ``empty``, ``regular`` and ``dense`` traffic on the same 25 routes per town. The
  reference's counts are Town01 0 / 20 / 100 cars and 0 / 50 / 250 pedestrians, Town02 0 / 15 / 70 and
  0 / 50 / 150. CARLA's Town01 has 2.9 km of drivable road and Town02 1.4 km (Dosovitskiy et al.
  2017); the embedded towns are smaller (``road_km``: 1.88 and 0.87 km of road centre line), so each
  count is the reference's count for that town times (embedded road km / CARLA road km): the
  reference's traffic *density* per town is kept, and with it the way the reference scaled between
  its towns (``nocrash_traffic`` gives the numbers; the report prints them).
- **Conditions**: training (town01, weathers 1, 3, 6, 8), new weather (town01, 10 Wet Sunset and 14
  Soft Rain Sunset), new town (town02, 1, 3, 6, 8), new town & weather (town02, 10, 14); the same four
  in the network towns as ``curves_*`` (curves01 and curves02, Town01's reference density per km of
  road), asked for by name.
- **Routes**: 25 start/goal pairs per town drawn once from the test seed (navigation routes: at
  least two turns and 150 m, as CoRL2017's T3), and a **validation** set of 25 more from another
  seed, disjoint from the test pairs: recipes are chosen on ``--routes validation``.
- **Success**: within 2 m of the goal before the time-out, the shortest route at 5 km/h plus 20 s.
  **Failure**: the time-out, or any collision -- a step in which the collision intensity [kg m/s]
  with vehicles, pedestrians or other objects rises by more than 200, 150 and 200 (the reference's
  thresholds 400 / 300 / 400, halved as its runner compares them). The embedded towns have **no
  traffic lights**, so the reference's "a red light is not a failure" has nothing to apply to.
- **Repetitions**: repetition r drives every episode again with traffic seed base + r (the base
  depends on the route set, town and route, not on the weather or task), so the reported sd over
  repetitions is a spread of traffic, not a copy of one run. Results are the mean ± sd of the
  success rate over repetitions, per task and condition, as the NoCrash tables.

Records: ``episodes.jsonl`` (``sncm.evaluation.records.EpisodeRecord``; ``impact`` holds the kind,
the ego's speed before the impact and the intensity of the collision that ended an episode;
``repetition`` the repetition), ``results.json`` (with provenance), ``report.md``, ``success.png``.
``--expert DIR``: a NoCrash result of the expert on the same episodes; the report gives each cell
as a share of the expert's success beside the absolute figures. The expert's ceiling is frozen in
``benchmarks/results/nocrash/expert/`` at the commit that added this benchmark (its provenance
names it): later recipe changes do not move it.
"""

from __future__ import annotations

import dataclasses
import json
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sncm import machine, provenance
from sncm.corl import (
    KMH_PER_MS,
    NETWORK_TEST_TOWN,
    NETWORK_TRAIN_TOWN,
    TEST_TOWN,
    TRAIN_TOWN,
    TRAIN_WEATHERS,
    Condition,
)
from sncm.evaluation import records as record_files
from sncm.evaluation.bench import run_key, workers_label
from sncm.evaluation.harness import run_episode
from sncm.evaluation.protocol import EpisodeSpec
from sncm.evaluation.runner import DriverSpec, read_results, run_episodes
from sncm.simulator.routes import EpisodeRoute, episode_routes
from sncm.simulator.town import load_town

RESULT_FORMAT = "sncm-nocrash/1"
EPISODES_FILE, RESULT_FILE, REPORT_FILE, SUCCESS_PNG = (
    "episodes.jsonl",
    "results.json",
    "report.md",
    "success.png",
)

TASKS: tuple[str, ...] = ("empty", "regular", "dense")
TASK_LABELS = {"empty": "Empty", "regular": "Regular", "dense": "Dense"}
NEW_WEATHERS: tuple[int, ...] = (10, 14)  # WetSunset, SoftRainSunset (CoRL2017 tests on 4 and 14)
CONDITIONS: tuple[Condition, ...] = (
    Condition("training", TRAIN_TOWN, TRAIN_WEATHERS, "Training"),
    Condition("new_weather", TRAIN_TOWN, NEW_WEATHERS, "New weather"),
    Condition("new_town", TEST_TOWN, TRAIN_WEATHERS, "New town"),
    Condition("new_town_weather", TEST_TOWN, NEW_WEATHERS, "New town & weather"),
)
CONDITION_NAMES = tuple(c.name for c in CONDITIONS)
# The same four in the network towns (curves01 trains, curves02 is held out), named apart as for
# CoRL2017 and the junction test, so the default protocol (the grid's four) does not change.
_NETWORK_TOWN = {TRAIN_TOWN: NETWORK_TRAIN_TOWN, TEST_TOWN: NETWORK_TEST_TOWN}
NETWORK_CONDITIONS: tuple[Condition, ...] = tuple(
    Condition(
        f"curves_{c.name}", _NETWORK_TOWN[c.town], c.weathers, f"Curves: {c.label[0].lower()}{c.label[1:]}"
    )
    for c in CONDITIONS
)
ALL_CONDITIONS = CONDITIONS + NETWORK_CONDITIONS
ALL_CONDITION_NAMES = tuple(c.name for c in ALL_CONDITIONS)
_CONDITION = {c.name: c for c in ALL_CONDITIONS}

# The reference's (vehicles, pedestrians) per CARLA town and task, and CARLA's drivable road [km].
REFERENCE_TRAFFIC = {
    "town01": {"empty": (0, 0), "regular": (20, 50), "dense": (100, 250)},
    "town02": {"empty": (0, 0), "regular": (15, 50), "dense": (70, 150)},
}
CARLA_ROAD_KM = {"town01": 2.9, "town02": 1.4}
for _town in ("curves01", "curves02"):  # the network towns: Town01's reference density per km of road
    REFERENCE_TRAFFIC[_town], CARLA_ROAD_KM[_town] = REFERENCE_TRAFFIC["town01"], CARLA_ROAD_KM["town01"]

ROUTES = 25  # per town
REPETITIONS = 3
ROUTE_SEEDS = {"test": 2019, "validation": 2020}
ROUTE_TASK = "navigation"  # >= 2 turns, >= 150 m
TARGET_SPEED_KMH, EXTRA_S = 5.0, 20.0  # the time-out: route at 5 km/h plus 20 s
COLLISION_THRESHOLDS = {"vehicle": 200.0, "pedestrian": 150.0, "other": 200.0}  # [kg m/s] in one step


def road_km(town: str) -> float:
    """Road centre-line length of an embedded town [km] (each two-way road counted once, as CARLA's
    "km of drivable road")."""
    layout = load_town(town).layout
    return sum(layout.road_length(r) for r in range(len(layout.roads))) / 1000.0


def nocrash_traffic(town: str, task: str) -> tuple[int, int]:
    """(vehicles, pedestrians) of ``task`` in ``town``: the reference's count for that town at its
    density per km of road."""
    if town not in REFERENCE_TRAFFIC:
        raise ValueError(f"NoCrash is defined on {', '.join(REFERENCE_TRAFFIC)}, not {town!r}")
    if task not in TASKS:
        raise ValueError(f"unknown NoCrash task {task!r}: expected one of {', '.join(TASKS)}")
    scale = road_km(town) / CARLA_ROAD_KM[town]
    cars, peds = REFERENCE_TRAFFIC[town][task]
    return round(cars * scale), round(peds * scale)


def time_out_s(route_length_m: float) -> float:
    """NoCrash's time-out [s]: the shortest route at 5 km/h, plus 20 s."""
    return route_length_m / (TARGET_SPEED_KMH / KMH_PER_MS) + EXTRA_S


def nocrash_routes(town: str, split: str = "test", n: int = ROUTES) -> list[EpisodeRoute]:
    """The first ``n`` of the 25 routes of ``split`` in ``town``; validation pairs never equal a test pair."""
    if split not in ROUTE_SEEDS:
        raise ValueError(f"unknown route set {split!r}: expected test or validation")
    if not 1 <= n <= ROUTES:
        raise ValueError(f"routes per town must be in 1..{ROUTES}, got {n}")
    test = episode_routes(town, ROUTE_TASK, ROUTES, seed=ROUTE_SEEDS["test"])
    if split == "test":
        return test[:n]
    taken = frozenset((r.start_index, r.goal_index) for r in test)
    return episode_routes(town, ROUTE_TASK, ROUTES, seed=ROUTE_SEEDS["validation"], exclude=taken)[:n]


def _stable(*parts: object) -> int:
    return zlib.crc32("/".join(str(p) for p in parts).encode())


@dataclass(frozen=True)
class NoCrashSpec(EpisodeSpec):
    """One NoCrash episode: a CoRL-style episode spec plus its route set and repetition."""

    split: str = "test"
    repetition: int = 0


@dataclass(frozen=True)
class NoCrashProtocol:
    """Which part of NoCrash to run: ``routes`` per town (a prefix of the 25), ``weathers`` a subset
    of each condition's (None: all), ``repetitions`` traffic seeds per episode."""

    tasks: tuple[str, ...] = TASKS
    conditions: tuple[str, ...] = CONDITION_NAMES
    routes: int = ROUTES
    repetitions: int = REPETITIONS
    split: str = "test"
    weathers: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(self.tasks))
        object.__setattr__(self, "conditions", tuple(self.conditions))
        if self.weathers is not None:
            object.__setattr__(self, "weathers", tuple(int(w) for w in self.weathers))
        bad = [t for t in self.tasks if t not in TASKS] + [c for c in self.conditions if c not in _CONDITION]
        if bad or not self.tasks or not self.conditions:
            raise ValueError(
                f"NoCrash tasks are {', '.join(TASKS)} and conditions {', '.join(ALL_CONDITION_NAMES)}; got {bad or 'none'}"
            )
        if self.split not in ROUTE_SEEDS:
            raise ValueError(f"unknown route set {self.split!r}: expected test or validation")
        if not 1 <= self.routes <= ROUTES:
            raise ValueError(f"routes per town must be in 1..{ROUTES}, got {self.routes}")
        if self.repetitions < 1:
            raise ValueError(f"repetitions must be >= 1, got {self.repetitions}")
        if self.weathers is not None and not any(
            w in _CONDITION[c].weathers for c in self.conditions for w in self.weathers
        ):
            raise ValueError(f"none of the weathers {list(self.weathers)} belongs to the chosen conditions")

    def condition_weathers(self, name: str) -> tuple[int, ...]:
        ws = _CONDITION[name].weathers
        return ws if self.weathers is None else tuple(w for w in ws if w in self.weathers)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(tasks=list(self.tasks), conditions=list(self.conditions))
        d["weathers"] = None if self.weathers is None else list(self.weathers)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> NoCrashProtocol:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def build_episodes(protocol: NoCrashProtocol) -> list[NoCrashSpec]:
    """Every episode of ``protocol``, in the order repetition, condition, task, weather, route."""
    out: list[NoCrashSpec] = []
    routes = {}
    for rep in range(protocol.repetitions):
        for cname in protocol.conditions:
            town = _CONDITION[cname].town
            if town not in routes:
                routes[town] = nocrash_routes(town, protocol.split, protocol.routes)
            for task in protocol.tasks:
                cars, peds = nocrash_traffic(town, task)
                for weather in protocol.condition_weathers(cname):
                    for i, r in enumerate(routes[town]):
                        base = _stable("nocrash", protocol.split, town, i) % (2**31 - 1000)
                        out.append(
                            NoCrashSpec(
                                id=f"{protocol.split}/r{rep}/{cname}/{task}/w{weather:02d}/e{i:03d}",
                                condition=cname,
                                task=task,
                                town=town,
                                weather=weather,
                                index=i,
                                start=r.start_index,
                                goal=r.goal_index,
                                seed=base + rep,
                                n_vehicles=cars,
                                n_pedestrians=peds,
                                route_length_m=round(r.length, 3),
                                n_turns=r.n_turns,
                                time_budget_s=round(time_out_s(r.length), 3),
                                split=protocol.split,
                                repetition=rep,
                            )
                        )
    return out


def nocrash_episode(spec, driver, scene, *, nocrash: bool = True):
    """One episode under NoCrash's rules (a collision above its kind's threshold fails it)."""
    return run_episode(spec, driver, scene, nocrash=True, thresholds=COLLISION_THRESHOLDS)


# -- summary ------------------------------------------------------------------------------------
def failure_kind(row: dict) -> str:
    """goal, timeout, or collision_<kind> (the collision that ended the episode)."""
    if row["ended"] == "collision":
        return "collision_" + str((row.get("impact") or {}).get("kind", "other"))
    return str(row["ended"])


ENDINGS = ("goal", "timeout", "collision_vehicle", "collision_pedestrian", "collision_other")


def _cell(rows: list[dict], repetitions: int) -> dict:
    per_rep = []
    for r in range(repetitions):
        mine = [x for x in rows if int(x.get("repetition") or 0) == r]
        if mine:
            per_rep.append(100.0 * sum(bool(x["success"]) for x in mine) / len(mine))
    km = sum(float(x["distance_m"]) for x in rows) / 1000.0
    veh = sum(int(x["collisions"].get("vehicle", 0)) for x in rows)
    speeds = [float(x["impact"]["speed_ms"]) for x in rows if x.get("impact")]
    return {
        "episodes": len(rows),
        "success": sum(bool(x["success"]) for x in rows),
        "success_pct_per_repetition": [round(v, 2) for v in per_rep],
        "success_pct_mean": round(float(np.mean(per_rep)), 2) if per_rep else None,
        "success_pct_sd": round(float(np.std(per_rep, ddof=1)), 2) if len(per_rep) > 1 else None,
        "endings": {k: sum(failure_kind(x) == k for x in rows) for k in ENDINGS},
        "km_driven": round(km, 3),
        "vehicle_collisions": veh,
        "km_per_vehicle_collision": round(km / veh, 3) if veh else None,
        "impact_speed_ms_median": round(float(np.median(speeds)), 2) if speeds else None,
    }


def summarise(rows: list[dict], protocol: NoCrashProtocol) -> dict:
    """Per task x condition: success mean ± sd over repetitions, endings, km per vehicle collision."""
    cells = {
        t: {
            c: _cell([r for r in rows if r["task"] == t and r["condition"] == c], protocol.repetitions)
            for c in protocol.conditions
        }
        for t in protocol.tasks
    }
    return {"cells": cells, "overall": _cell(rows, protocol.repetitions)}


def ratios(result: dict, expert: dict) -> dict:
    """Each cell's mean success as a share of the expert's in the same cell [%], the expert's taken
    over the repetitions this result has (its first k); None where the expert has no figure or 0."""
    out: dict = {}
    for t, by_c in result["summary"]["cells"].items():
        for c, cell in by_c.items():
            e = expert["summary"]["cells"].get(t, {}).get(c, {})
            m, k = cell.get("success_pct_mean"), len(cell.get("success_pct_per_repetition") or [])
            reps = (e.get("success_pct_per_repetition") or [])[: k or None]
            em = float(np.mean(reps)) if reps else e.get("success_pct_mean")
            out.setdefault(t, {})[c] = round(100.0 * m / em, 1) if m is not None and em else None
    return out


def check_same_episodes(result: dict, expert: dict) -> None:
    """The expert's result must cover this result's protocol (same routes, repetitions, weathers)."""
    a, b = result["protocol"], expert["protocol"]
    if a["split"] != b["split"] or a["routes"] != b["routes"] or a["repetitions"] > b["repetitions"]:
        raise ValueError(
            f"the expert's result was run on other episodes (routes {b['split']}/{b['routes']}, "
            f"{b['repetitions']} repetitions; this one {a['split']}/{a['routes']}, {a['repetitions']})"
        )


def _load(path: Path) -> dict:
    p = path / RESULT_FILE if path.is_dir() else path
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: cannot read a NoCrash results.json ({exc})") from None
    if doc.get("format") != RESULT_FORMAT:
        raise ValueError(
            f"{p}: not a NoCrash result (format {doc.get('format')!r}, expected {RESULT_FORMAT!r})"
        )
    return doc


def _pm(cell: dict) -> str:
    m, sd = cell.get("success_pct_mean"), cell.get("success_pct_sd")
    if m is None:
        return "–"
    return f"{m:.0f} ± {sd:.0f}" if sd is not None else f"{m:.0f}"


def markdown(result: dict) -> str:
    proto = result["protocol"]
    cells, conds = result["summary"]["cells"], proto["conditions"]
    labels = {c.name: c.label for c in ALL_CONDITIONS}
    lines = [
        f"# NoCrash: {result['policy'].get('name')}",
        "",
        f"{proto['split']} routes, {proto['routes']} per town, {proto['repetitions']} repetition(s)"
        + ("" if proto.get("weathers") is None else f", weathers {proto['weathers']} only")
        + f"; {result['finished']} of {result.get('episodes_total') or result['finished']} episodes. "
        "Success [%] as mean ± sd over repetitions (a collision above its threshold or the time-out fails an episode).",
        "",
        "| Task | " + " | ".join(labels[c] for c in conds) + " |",
        "|---|" + "---|" * len(conds),
    ]
    for t in proto["tasks"]:
        lines.append(f"| {TASK_LABELS[t]} | " + " | ".join(_pm(cells[t][c]) for c in conds) + " |")
    if result.get("ratio_to_expert"):
        lines += [
            "",
            f"Share of the expert's success [%] (expert: {result.get('expert', {}).get('source')}):",
            "",
        ]
        lines += ["| Task | " + " | ".join(labels[c] for c in conds) + " |", "|---|" + "---|" * len(conds)]
        for t in proto["tasks"]:
            vals = [result["ratio_to_expert"].get(t, {}).get(c) for c in conds]
            lines.append(
                f"| {TASK_LABELS[t]} | " + " | ".join("–" if v is None else f"{v:.0f}" for v in vals) + " |"
            )
    lines += [
        "",
        "How episodes ended (all repetitions), km per vehicle collision, median speed at impact [m/s]:",
        "",
    ]
    lines += [
        "| Task | Condition | goal | time-out | vehicle | pedestrian | other | km / vehicle coll. | impact speed |"
    ]
    lines += ["|---|---|---|---|---|---|---|---|---|"]
    for t in proto["tasks"]:
        for c in conds:
            m = cells[t][c]
            e = m["endings"]
            kpc = m["km_per_vehicle_collision"]
            kpc_s = f"{kpc:.2f}" if kpc is not None else f"none in {m['km_driven']:.1f} km"
            sp = "–" if m["impact_speed_ms_median"] is None else f"{m['impact_speed_ms_median']:.1f}"
            lines.append(
                f"| {TASK_LABELS[t]} | {labels[c]} | {e['goal']} | {e['timeout']} | {e['collision_vehicle']} | "
                f"{e['collision_pedestrian']} | {e['collision_other']} | {kpc_s} | {sp} |"
            )
    traffic = result.get("traffic")
    if traffic:
        lines += [
            "",
            "Traffic (vehicles / pedestrians; the reference's per-town density on the embedded road length):",
            "",
        ]
        for town, by in traffic.items():
            lines.append(
                f"- {town} ({by['road_km']:.2f} km of road): "
                + ", ".join(f"{t} {by[t][0]} / {by[t][1]}" for t in TASKS)
            )
    m = result.get("machine") or {}
    mach = f"{m.get('cpu')} ({m.get('cpu_class')}; {m.get('cores')} cores)" if m else "not recorded"
    commit = ((result.get("provenance") or {}).get("commit") or "?")[:10]
    lines += ["", f"Machine: {mach}; commit {commit}; wall {result.get('wall_s') or '–'} s."]
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    proto, cells = result["protocol"], result["summary"]["cells"]
    conds, tasks = proto["conditions"], proto["tasks"]
    labels = {c.name: c.label for c in ALL_CONDITIONS}
    fig, ax = plt.subplots(figsize=(1.6 + 1.7 * len(conds), 3.4))
    width = 0.8 / len(tasks)
    for k, t in enumerate(tasks):
        m = [cells[t][c]["success_pct_mean"] or 0.0 for c in conds]
        sd = [cells[t][c]["success_pct_sd"] or 0.0 for c in conds]
        ax.bar(
            np.arange(len(conds)) + (k - (len(tasks) - 1) / 2) * width,
            m,
            width,
            yerr=sd,
            capsize=3,
            label=TASK_LABELS[t],
        )
    ax.set_xticks(np.arange(len(conds)), [labels[c] for c in conds])
    ax.set_ylim(0, 105)
    ax.set_ylabel("success [%] (mean ± sd over repetitions)")
    ax.set_title(f"NoCrash ({proto['split']} routes): {result['policy'].get('name')}")
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(result: dict, out: Path) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / RESULT_FILE, "markdown": out / REPORT_FILE}
    paths["json"].write_text(json.dumps(result, indent=1))
    paths["markdown"].write_text(markdown(result))
    paths["png"] = plot(result, out / SUCCESS_PNG)
    return paths


def _traffic_table(protocol: NoCrashProtocol) -> dict:
    towns = sorted({_CONDITION[c].town for c in protocol.conditions})
    return {
        t: {"road_km": round(road_km(t), 3), **{k: list(nocrash_traffic(t, k)) for k in TASKS}} for t in towns
    }


def _with_expert(result: dict, expert_dir: Path | None) -> dict:
    if expert_dir is None:
        return result
    expert = _load(expert_dir)
    check_same_episodes(result, expert)
    return {
        **result,
        "ratio_to_expert": ratios(result, expert),
        "expert": {
            "source": provenance.local_path(expert_dir, Path.cwd()),
            "commit": (expert.get("provenance") or {}).get("commit"),
        },
    }


def nocrash(
    protocol: NoCrashProtocol,
    spec: DriverSpec,
    out: Path,
    *,
    info: dict | None = None,
    workers: int = 2,
    restart: bool = False,
    progress: bool = True,
    inputs: dict | None = None,
    command: list[str] | None = None,
    expert_dir: Path | None = None,
) -> dict:
    """Run (or resume) NoCrash with the driver ``spec``; write the records and the report to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    episodes_path = out / EPISODES_FILE
    if restart and episodes_path.exists():
        episodes_path.unlink()
    specs = build_episodes(protocol)
    prov = provenance.describe(base=out, command=command, inputs=inputs)
    key = run_key(spec, info, nocrash=COLLISION_THRESHOLDS, time_out=[TARGET_SPEED_KMH, EXTRA_S])
    t0 = time.perf_counter()
    rows, stats = run_episodes(
        specs,
        spec,
        policy=spec.name,
        results_path=episodes_path,
        workers=workers,
        nocrash=True,
        progress=progress,
        run_key=key,
        episode_fn=nocrash_episode,
        desc="nocrash",
    )
    info = {**(info or {"kind": spec.kind}), "name": spec.name}
    if info.get("bundle"):
        info["bundle"] = provenance.local_path(info["bundle"], out)
    result = {
        "format": RESULT_FORMAT,
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": machine.describe(),
        "provenance": {**prov, "wall_s": round(time.perf_counter() - t0, 2)},
        "policy": info,
        "protocol": protocol.to_dict(),
        "rules": {
            "time_out": f"route at {TARGET_SPEED_KMH:g} km/h + {EXTRA_S:g} s",
            "collision_thresholds_kg_m_s": COLLISION_THRESHOLDS,
            "goal_radius_m": 2.0,
        },
        "traffic": _traffic_table(protocol),
        "post_process": spec.post.to_dict() if spec.kind == "http" else None,
        "episodes_total": len(specs),
        "finished": len(rows),
        "resumed": stats.resumed,
        "workers": workers_label(workers),
        "wall_s": round(stats.wall_s, 2),
        "summary": summarise(rows, protocol),
    }
    result = _with_expert(result, expert_dir)
    write_outputs(result, out)
    return result


def rebuild_result(folder: Path, expert_dir: Path | None = None) -> dict:
    """``results.json`` recomputed from ``episodes.jsonl[.gz]`` in ``folder`` (its protocol picks the
    episodes by id and fingerprint)."""
    doc = _load(folder)
    rows = read_results(record_files.resolve(folder / EPISODES_FILE))
    protocol = NoCrashProtocol.from_dict(doc["protocol"])
    picked = record_files.belonging_to(rows, build_episodes(protocol))
    if not picked:
        raise ValueError(f"{folder}: none of the records belongs to the protocol of {RESULT_FILE}")
    doc = {**doc, "finished": len(picked), "summary": summarise(picked, protocol)}
    doc["rebuilt_from_records"] = record_files.resolve(folder / EPISODES_FILE).name
    return _with_expert(doc, expert_dir or None)


__all__ = [
    "ALL_CONDITIONS",
    "ALL_CONDITION_NAMES",
    "CONDITIONS",
    "NETWORK_CONDITIONS",
    "COLLISION_THRESHOLDS",
    "NoCrashProtocol",
    "NoCrashSpec",
    "build_episodes",
    "nocrash",
    "nocrash_routes",
    "nocrash_traffic",
    "road_km",
    "summarise",
    "time_out_s",
]
