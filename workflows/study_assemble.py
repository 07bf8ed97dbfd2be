"""A study run as an experiment (experiments/study_converged.toml), laid out for ``sncm study report``.

The experiment engine keeps each stage's output in its own folder, keyed by its inputs; the report
reads a study folder (``study.json``, ``protocol.json``, ``runs/<arm>-s<seed>/``, ``curve_runs/``).
Two commands join the two without copying any record:

    sncm study job --out DIR --arm sncm --seed 0 --kind end --train T1 --train T2 --train T3 \
        --bundle B --junctions J --corl C --nocrash N --curve 1800=J1 --curve 3600=J2 ...
    sncm study assemble --out DIR --job-dirs DIR ... --curve-job-dirs DIR ... --steps 11438 ...

``job`` writes one job's ``done.json`` (as the converged study's shell script wrote it: arm, seed,
kind, final step, training time, precision, validation action MSE, machine, the recipe's settings),
its training curves (``train/train.csv``, ``train/val.csv``: the training stages' rows in step
order) and links to the evaluation stages' folders (``junctions``, ``bench``, ``nocrash``,
``curve/<step>/junctions``, ``bundle``). ``assemble`` writes ``study.json`` and ``protocol.json``
from its arguments (the experiment's settings) and the jobs' own records (seeds, matching weights,
curve steps), and links every job under ``runs/`` or ``curve_runs/``. A study folder made this way
is read, packed (``sncm study pack`` follows the links) and reported as one the script made.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sncm import machine, provenance
from sncm.cli import ArgumentParser
from sncm.workflows.study import DONE_FILE, SETTINGS_FILE, StudySettings

PROTOCOL_FILE = "protocol.json"


def _link(target: Path | None, at: Path) -> None:
    if target is None:
        return
    at.parent.mkdir(parents=True, exist_ok=True)
    if at.is_symlink() or at.exists():
        at.unlink()
    at.symlink_to(Path(target).resolve(), target_is_directory=True)


def _merged_csv(folders: list[Path], name: str, out: Path) -> None:
    """The training stages' rows of ``name`` in step order, one row per step (a later stage's wins)."""
    from sncm.training.metrics import read_csv  # torch-free, but training's: lazily (tests/test_layout.py)

    rows: dict[int, dict] = {}
    for f in folders:
        for r in read_csv(f / name, missing_ok=True):
            rows[int(r["step"])] = r
    if not rows:
        return
    cols = list(next(iter(rows.values())))
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w") as fh:
        fh.write(",".join(cols) + "\n")
        for step in sorted(rows):
            fh.write(",".join(str(rows[step].get(c, "")) for c in cols) + "\n")


def write_job(a: argparse.Namespace) -> Path:
    from sncm.training.checkpoint import list_checkpoints, load_checkpoint

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    trains = [Path(t) for t in a.train]
    found = [c for t in trains for c in list_checkpoints(t)]
    if not found:
        raise ValueError(f"no checkpoints in {', '.join(map(str, trains))}")
    _step, last = max(found)
    ck = load_checkpoint(last)
    for name in ("train.csv", "val.csv"):
        _merged_csv(trains, name, out / "train" / name)
    _link(a.bundle, out / "bundle")
    _link(a.junctions, out / "junctions")
    _link(a.corl, out / "bench")
    _link(a.nocrash, out / "nocrash")
    for item in a.curve:
        step, _, folder = item.partition("=")
        _link(Path(folder), out / "curve" / str(int(step)) / "junctions")
    done = {
        "arm": a.arm,
        "seed": a.seed,
        "kind": a.kind,
        "best_step": ck.step,
        "final_checkpoint": last.name,
        "train_seconds": ck.extra.get("train_seconds"),
        "precision": ck.extra.get("precision"),
        "val_action": ck.val_metrics.get("action"),
        "matching_weight": ck.config.loss.matching_weight if ck.config else None,
        "machine": machine.describe(),
        "recipe_settings": a.recipe_settings,
    }
    (out / DONE_FILE).write_text(json.dumps(done, indent=1) + "\n")
    return out


def study_documents(a: argparse.Namespace, jobs: list[dict], curve_jobs: list[dict]) -> tuple[dict, dict]:
    """(study.json, protocol.json) of a study from ``assemble``'s arguments and its jobs' records."""
    arms = tuple(dict.fromkeys(j["arm"] for j in jobs))
    seeds = sorted({int(j["seed"]) for j in jobs})
    st = StudySettings(
        arms=arms,
        seeds=len(seeds),
        steps=a.steps,
        train_minutes=0.0,
        data=",".join(a.data),
        val=a.val,
        episodes=sum(a.episodes),
        val_episodes=a.val_episodes,
        junction_weathers=None,
        bench_episodes=a.bench_episodes,
        preset=a.preset,
    )
    weights = {}
    for j in jobs:
        weights.setdefault(j["arm"], j.get("matching_weight"))
    protocol = {
        "recipe": a.recipe,
        "matching_weight": weights,
        "seeds": seeds,
        "curve_steps": sorted({int(s) for s in a.curve_steps.split(",")} | {a.steps}),
        "curve_junction_weathers": [int(w) for w in a.curve_weathers.split(",")],
        "curve_only_seeds": sorted({int(j["seed"]) for j in curve_jobs}),
        "primary_endpoint": a.primary_endpoint,
        "secondary": [s.strip() for s in a.secondary.split(";") if s.strip()],
        "serving": a.serving,
        "adopted_sncm_s0": False,
    }
    commit, dirty = provenance.source_commit()
    study = {**st.to_dict(), "commit": commit, "dirty": bool(dirty)}
    return json.loads(json.dumps(study)), protocol  # as the files hold them (lists, not tuples)


def _job(folder: str) -> tuple[Path, dict]:
    """A job's folder and its done.json: an experiment stage's folder holds it as ``job/`` (the
    stage's own done.json is the engine's record), a plain folder is the job itself."""
    folder = Path(folder)
    if (folder / "job" / DONE_FILE).exists():
        folder = folder / "job"
    return folder, json.loads((folder / DONE_FILE).read_text())


def assemble(a: argparse.Namespace) -> Path:
    out = Path(a.out)
    jobs = [_job(j) for j in a.job_dirs]
    curve_jobs = [_job(j) for j in a.curve_job_dirs]
    study, protocol = study_documents(a, [d for _, d in jobs], [d for _, d in curve_jobs])
    out.mkdir(parents=True, exist_ok=True)
    (out / SETTINGS_FILE).write_text(json.dumps(study, indent=1) + "\n")
    (out / PROTOCOL_FILE).write_text(json.dumps(protocol, indent=1) + "\n")
    for sub, group in (("runs", jobs), ("curve_runs", curve_jobs)):
        for folder, done in group:
            _link(folder, out / sub / f"{done['arm']}-s{done['seed']}")
    return out


def parsers() -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    j = ArgumentParser(prog="sncm study job", description="One study job's folder (see the module).")
    j.add_argument("--out", type=Path, required=True, help="the job's folder to write")
    j.add_argument("--arm", required=True, help="the arm's name (cil, sncm)")
    j.add_argument("--seed", type=int, required=True, help="the training seed")
    j.add_argument(
        "--kind", choices=("end", "curve"), required=True, help="an end-point job or a curve-only one"
    )
    j.add_argument("--train", action="append", required=True, help="a training stage's folder (repeat)")
    for name in ("bundle", "junctions", "corl", "nocrash"):
        j.add_argument(f"--{name}", type=Path, default=None, help=f"the {name} stage's folder")
    j.add_argument(
        "--curve", action="append", default=[], metavar="STEP=FOLDER", help="a curve point's junction test"
    )
    j.add_argument("--recipe-settings", default="", help="the recipe's settings as the study records them")
    s = ArgumentParser(
        prog="sncm study assemble", description="A study folder from its jobs (see the module)."
    )
    s.add_argument("--out", type=Path, required=True, help="the study folder to write")
    s.add_argument("--job-dirs", nargs="+", required=True, help="the end-point jobs' folders")
    s.add_argument("--curve-job-dirs", nargs="*", default=[], help="the curve-only jobs' folders")
    for name in ("steps", "val-episodes", "bench-episodes"):
        s.add_argument(f"--{name}", type=int, required=True, help=f"the study's {name.replace('-', ' ')}")
    s.add_argument(
        "--episodes", type=int, action="append", required=True, help="a recording's episodes (repeat: summed)"
    )
    s.add_argument("--data", action="append", required=True, help="a training recording's folder (repeat)")
    for name in ("val", "preset", "recipe", "curve-steps", "curve-weathers", "primary-endpoint", "serving"):
        s.add_argument(f"--{name}", required=True, help=f"the study's {name.replace('-', ' ')} (recorded)")
    s.add_argument("--secondary", default="", help="secondary endpoints, separated by ';'")
    return j, s


def main(argv: list[str]) -> int:
    job, asm = parsers()
    try:
        if argv[:1] == ["job"]:
            print(write_job(job.parse_args(argv[1:])))
        elif argv[:1] == ["assemble"]:
            print(assemble(asm.parse_args(argv[1:])))
        else:
            print("usage: sncm study job ... | sncm study assemble ...", file=sys.stderr)
            return 2
    except (OSError, ValueError, KeyError) as exc:
        print(f"sncm study {argv[0]}: error: {exc}", file=sys.stderr)
        return 2
    return 0
