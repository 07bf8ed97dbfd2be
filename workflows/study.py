"""``sncm study``: SNCM against CIL, trained alike and driven alike, in one run folder.

    sncm study --out runs/study --seeds 3 --train-minutes 30 --jobs 2          # record, train, evaluate, report
    sncm study --out runs/study --data CIL/train --val CIL/val ...             # on CIL HDF5 files instead
    sncm study --out runs/study --only arm=sncm,seed=2                         # one (arm, seed) job (a shard)
    sncm study report runs/study [more/run/folders ...] [--out DIR]            # merge finished runs, write the report

Layout of ``--out``::

    study.json                the settings, fixed when the study is created (a rerun must agree), and
                              the git commit they were fixed at: jobs refuse to run from another commit
                              unless --allow-other-commit (run a study from a git worktree of it)
    data/train, data/val      the shared demonstrations (unless --data/--val)
    runs/<arm>-s<seed>/       one job: train/ (trainer run), bundle/ (best.pt exported), junctions/,
                              bench/ (CoRL2017), monitor.json (the service's D_B after the drive),
                              done.json, log.txt
    report.md, results.json, *.png   from ``sncm study report`` (run at the end of a full study)

Every (arm, seed) job is independent: same data, steps or minutes, batch and seed in every arm;
only the arm's loss settings differ. Killing the study and running the same command again
continues: a finished stage is kept (training resumes from its newest checkpoint; the junction
test and the benchmark resume from their episode files). ``--jobs J`` runs J jobs at once as
``sncm study --only`` subprocesses, each with ``cpus // J`` torch threads; a cluster scheduler can
run the same ``--only`` commands on many machines and ``sncm study report`` merges the folders.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from sncm import machine, provenance
from sncm.cli import RawHelpFormatter
from sncm.evaluation.junction_bench import int_list
from sncm.evaluation.junctions import DEFAULT_CONDITIONS, KINDS
from sncm.evaluation.protocol import CONDITION_NAMES, TASKS

STUDY_FORMAT = "sncm-study/1"
SETTINGS_FILE, DONE_FILE = "study.json", "done.json"
PIN_KEYS = ("commit", "dirty")  # written beside the settings when the study is created; not settings
ARM_KEYS = {"w": "matching_weight", "pass": "matching_pass", "bw": "bandwidth"}


@dataclass(frozen=True)
class Arm:
    """A named set of loss settings: ``cil`` (w_a = 0), ``sncm`` (the default w_a), ``name:w=1,bw=0.01``."""

    name: str
    loss: dict = field(default_factory=dict)

    @classmethod
    def parse(cls, text: str) -> Arm:
        text = text.strip()
        base, _, opts = text.partition(":")
        if base not in ("cil", "sncm"):
            raise ValueError(
                f"arm {text!r}: the base must be 'cil' or 'sncm' (options after ':', e.g. sncm:w=1)"
            )
        loss: dict = {"matching_weight": 0.0} if base == "cil" else {}
        for item in filter(None, (o.strip() for o in opts.split(","))):
            key, eq, value = item.partition("=")
            if not eq or key not in ARM_KEYS:
                raise ValueError(
                    f"arm {text!r}: options are {', '.join(f'{k}=...' for k in ARM_KEYS)}, got {item!r}"
                )
            loss[ARM_KEYS[key]] = value if key == "pass" else float(value)
        return cls(text.replace(":", "_").replace("=", "").replace(",", "_"), loss)


@dataclass(frozen=True)
class StudySettings:
    """Everything that decides what the study computes (saved in ``study.json``)."""

    arms: tuple[str, ...] = ("cil", "sncm")
    seeds: int = 3
    steps: int = 100_000  # upper bound; ``train_minutes`` usually ends a run first
    train_minutes: float = 30.0
    batch_size: int = 64
    data: str | None = None  # CIL folder; None = record in the simulator
    val: str | None = None
    episodes: int = 100  # recorded training episodes
    val_episodes: int = 12
    town: str = "town01"
    weathers: tuple[int, ...] = (1, 3, 6, 8)
    data_seed: int = 0
    junction_conditions: tuple[str, ...] = DEFAULT_CONDITIONS
    junction_weathers: tuple[int, ...] | None = None  # None: every weather of each condition
    junction_kinds: tuple[str, ...] = KINDS
    bench_episodes: int = 5  # CoRL2017 episodes per task and weather
    bench_conditions: tuple[str, ...] = CONDITION_NAMES
    bench_tasks: tuple[str, ...] = TASKS
    device: str = "cpu"
    preset: str = "default"

    def __post_init__(self) -> None:
        for name in (
            "arms",
            "weathers",
            "junction_conditions",
            "junction_kinds",
            "bench_conditions",
            "bench_tasks",
        ):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.junction_weathers is not None:
            object.__setattr__(self, "junction_weathers", tuple(self.junction_weathers))
        names = [Arm.parse(a).name for a in self.arms]
        if len(set(names)) != len(names) or not names:
            raise ValueError(f"arms must be distinct and at least one, got {self.arms}")
        for name in ("seeds", "steps", "batch_size", "episodes", "val_episodes", "bench_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.train_minutes < 0:
            raise ValueError(f"train_minutes must be >= 0, got {self.train_minutes}")
        if (self.data is None) != (self.val is None):
            raise ValueError(
                "--data and --val go together (a held-out folder is needed for best.pt and calibration)"
            )

    def to_dict(self) -> dict:
        return {"format": STUDY_FORMAT, **asdict(self)}

    @classmethod
    def from_dict(cls, d: dict) -> StudySettings:
        d = {k: v for k, v in d.items() if k not in ("format", "created_at", *PIN_KEYS)}
        return cls(**d)

    def jobs(self) -> list[tuple[Arm, int]]:
        return [(Arm.parse(a), s) for s in range(self.seeds) for a in self.arms]


def job_name(arm: Arm, seed: int) -> str:
    return f"{arm.name}-s{seed}"


def load_settings(out: Path) -> StudySettings:
    path = out / SETTINGS_FILE
    try:
        return StudySettings.from_dict(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable study settings file ({exc})") from None


def init_study(out: Path, settings: StudySettings) -> StudySettings:
    """Write ``study.json``, or check that an existing study has the same settings."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / SETTINGS_FILE
    if path.exists():
        old = load_settings(out)
        if old != settings:
            diff = [k for k in asdict(settings) if getattr(old, k) != getattr(settings, k)]
            raise ValueError(
                f"{path} was created with other settings ({', '.join(diff)} differ): the study's settings "
                "are fixed when it starts; use another --out"
            )
        return old
    commit, dirty = provenance.source_commit()
    path.write_text(
        json.dumps(
            {
                **settings.to_dict(),
                "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "commit": commit,  # the code the study is fixed at: its jobs refuse another (check_commit)
                "dirty": dirty,
            },
            indent=1,
        )
    )
    return settings


def check_commit(out: Path, allow_other: bool = False) -> str | None:
    """Refuse to train or evaluate from another commit than the one ``study.json`` was fixed at
    (unless ``allow_other``): run a study from a ``git worktree`` of its commit. Returns the commit."""
    path = out / SETTINGS_FILE
    try:
        fixed = json.loads(path.read_text()).get("commit")
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable study settings file ({exc})") from None
    now, _ = provenance.source_commit()
    if fixed and now and fixed != now and not allow_other:
        raise ValueError(
            f"{path} was fixed at commit {fixed[:12]}; this code is at {now[:12]}. Run the study from a "
            f"worktree of its commit (git worktree add ../study-{fixed[:8]} {fixed[:12]}), or pass "
            "--allow-other-commit to run it from this one (recorded in each run's done.json)"
        )
    return fixed


def data_dirs(out: Path, st: StudySettings, workers: int = 2) -> tuple[Path, Path]:
    """The shared demonstrations: ``--data/--val``, or recorded once into ``out/data``."""
    if st.data is not None:
        return Path(st.data), Path(st.val)
    marker = out / "data" / "done"
    if not marker.exists():
        import shutil

        from sncm.workflows.demo import DemoConfig
        from sncm.workflows.demo import collect as record

        shutil.rmtree(out / "data", ignore_errors=True)  # an interrupted recording starts over
        record(
            out,
            DemoConfig(
                train_episodes=st.episodes,
                val_episodes=st.val_episodes,
                weathers=st.weathers,
                town=st.town,
                seed=st.data_seed,
                bench_workers=workers,
            ),
        )
        marker.write_text("1")
    return out / "data" / "train", out / "data" / "val"


# -- one job ---------------------------------------------------------------------------------------
def _log(folder: Path, text: str) -> None:
    with open(folder / "log.txt", "a") as f:
        f.write(f"{time.strftime('%H:%M:%S')} {text}\n")


def train_job(
    st: StudySettings, arm: Arm, seed: int, train_dir: Path, val_dir: Path, folder: Path, threads: int
) -> Path:
    from sncm.training.checkpoint import best_or_latest, list_checkpoints
    from sncm.training.config import DataConfig, preset
    from sncm.training.trainer import train

    out = folder / "train"
    if not (out / DONE_FILE).exists():
        cfg = preset(
            st.preset,
            data=DataConfig(train_dir=train_dir, val_dir=val_dir, val_max_frames=1500),
            out_dir=out,
            steps=st.steps,
            batch_size=st.batch_size,
            seed=seed,
            max_minutes=st.train_minutes,
            threads=threads,
            device=st.device,
            val_every=500,
            ckpt_every=500,
            progress=False,
        )
        cfg = cfg.replace(loss=dataclasses.replace(cfg.loss, **arm.loss), resume=bool(list_checkpoints(out)))
        _log(folder, f"train {arm.name} seed {seed} (resume={cfg.resume})")
        train(cfg)
        (out / DONE_FILE).write_text("1")
    return best_or_latest(out)


def evaluate_job(st: StudySettings, arm: Arm, seed: int, bundle: Path, folder: Path, workers: int) -> dict:
    from sncm.clients.client import ActClient
    from sncm.clients.serve import ServeProcess
    from sncm.evaluation.bench import BENCH_SERVE_ARGS, benchmark, served_policy_info
    from sncm.evaluation.junction_bench import junction_test
    from sncm.evaluation.protocol import Protocol
    from sncm.evaluation.runner import DriverSpec

    protocol = Protocol(tasks=st.bench_tasks, conditions=st.bench_conditions, episodes=st.bench_episodes)
    with ServeProcess(bundle, log_path=folder / "serve.log", extra_args=BENCH_SERVE_ARGS) as server:
        info = served_policy_info(server.url)
        spec = DriverSpec("http", arm.name, url=server.url)
        _log(folder, "junction test")
        junctions = junction_test(
            spec,
            folder / "junctions",
            conditions=st.junction_conditions,
            weathers=st.junction_weathers,
            kinds=st.junction_kinds,
            info=info,
            workers=workers,
            progress=False,
        )
        _log(folder, "CoRL2017 benchmark")
        bench = benchmark(protocol, spec, folder / "bench", info=info, workers=workers, progress=False)
        with ActClient(server.url) as client:
            monitor = client.monitor()
    (folder / "monitor.json").write_text(json.dumps(monitor, indent=1))
    return {
        "junction_turns_followed": junctions["summary"]["all"]["turns"]["follow_rate"],
        "success_pct": bench["summary"]["overall"]["success_pct"],
    }


def run_job(
    out: Path, arm: Arm, seed: int, *, threads: int, workers: int, allow_other_commit: bool = False
) -> dict:
    """Train, export and evaluate one (arm, seed); each stage is skipped when already finished."""
    from sncm.export import ExportConfig, export_bundle
    from sncm.training.checkpoint import load_checkpoint

    st = load_settings(out)
    fixed = check_commit(out, allow_other_commit)
    train_dir, val_dir = data_dirs(out, st)
    folder = out / "runs" / job_name(arm, seed)
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / DONE_FILE).exists():
        return json.loads((folder / DONE_FILE).read_text())
    best = train_job(st, arm, seed, train_dir, val_dir, folder, threads)
    bundle = folder / "bundle"
    if not (bundle / "manifest.json").exists():
        _log(folder, f"export {best}")
        export_bundle(
            best,
            bundle,
            ExportConfig(val_dir=val_dir, name=f"study-{arm.name}", version=f"s{seed}", force=True),
        )
    summary = evaluate_job(st, arm, seed, bundle, folder, workers)
    ck = load_checkpoint(best)
    done = {
        "arm": arm.name,
        "seed": seed,
        "best_step": ck.step,
        "train_seconds": ck.extra.get("train_seconds"),
        "precision": ck.extra.get("precision"),
        "val_action": ck.val_metrics.get("action"),
        "machine": machine.describe(),
        "settings_commit": fixed,
        "provenance": provenance.describe(base=folder, inputs={"bundle": bundle, "checkpoint": best}),
        **summary,
    }
    (folder / DONE_FILE).write_text(json.dumps(done, indent=1))
    _log(folder, f"done: {done}")
    return done


def parse_only(text: str, st: StudySettings) -> tuple[Arm, int]:
    parts = dict(p.split("=", 1) for p in text.split(",") if "=" in p)
    arms = {Arm.parse(a).name: Arm.parse(a) for a in st.arms}
    name, seed = parts.get("arm"), parts.get("seed")
    if name not in arms or seed is None or not seed.isdigit() or int(seed) >= st.seeds:
        raise ValueError(f"--only {text!r}: expected arm=<one of {', '.join(arms)}>,seed=<0..{st.seeds - 1}>")
    return arms[name], int(seed)


def run_study(
    out: Path, st: StudySettings, *, jobs: int = 1, progress: bool = True, allow_other_commit: bool = False
) -> list[dict]:
    """Every job of the study, ``jobs`` at a time as ``--only`` subprocesses; returns their done.json."""
    from sncm.progress import bar

    st = init_study(out, st)
    check_commit(out, allow_other_commit)
    data_dirs(out, st)  # recorded once, before the jobs share it
    todo = [(a, s) for a, s in st.jobs() if not (out / "runs" / job_name(a, s) / DONE_FILE).exists()]
    threads = max(1, (os.cpu_count() or 2) // jobs)
    pbar = bar(
        total=len(st.jobs()),
        initial=len(st.jobs()) - len(todo),
        desc="sncm study",
        unit="run",
        disable=not progress,
    )
    running: list[tuple[subprocess.Popen, str]] = []
    failed = []
    while todo or running:
        while todo and len(running) < jobs:
            arm, seed = todo.pop(0)
            name = job_name(arm, seed)
            (out / "runs" / name).mkdir(parents=True, exist_ok=True)
            log = open(out / "runs" / name / "stdout.txt", "ab")  # noqa: SIM115 (closed by the child's exit)
            cmd = [
                sys.executable,
                "-m",
                "sncm.workflows.cli",
                "study",
                "--out",
                str(out),
                "--only",
                f"arm={arm.name},seed={seed}",
                "--threads",
                str(threads),
                "--workers",
                "1" if jobs > 1 else "2",
                *(["--allow-other-commit"] if allow_other_commit else []),
            ]
            running.append((subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), name))
        time.sleep(2.0)
        for proc, name in list(running):
            if proc.poll() is not None:
                running.remove((proc, name))
                pbar.update(1)
                if proc.returncode != 0:
                    failed.append(
                        f"{name} (exit {proc.returncode}; see {out / 'runs' / name / 'stdout.txt'})"
                    )
    pbar.close()
    if failed:
        raise RuntimeError(
            "study jobs failed: " + "; ".join(failed) + " (run the same command again to resume)"
        )
    return [json.loads((out / "runs" / job_name(a, s) / DONE_FILE).read_text()) for a, s in st.jobs()]


# -- CLI -------------------------------------------------------------------------------------------
def _strs(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def add_parser(sub) -> None:
    p = sub.add_parser(
        "study",
        help="SNCM against CIL, trained and driven alike; report with intervals",
        description=__doc__,
        formatter_class=RawHelpFormatter,
    )
    p.add_argument("--out", type=Path, required=True, help="study folder")
    p.add_argument(
        "--arms", type=_strs, default="cil,sncm", help="comma list: cil, sncm, sncm:w=1,bw=0.01 ..."
    )
    p.add_argument("--seeds", type=int, default=3, help="seeds per arm")
    p.add_argument("--steps", type=int, default=100_000, help="training steps at most")
    p.add_argument(
        "--train-minutes", type=float, default=30.0, help="training budget per run (0 = steps only)"
    )
    p.add_argument("--batch-size", type=int, default=64, help="training batch per step")
    p.add_argument("--data", default=None, help="CIL training folder (default: record in the simulator)")
    p.add_argument("--val", default=None, help="CIL validation folder (with --data)")
    p.add_argument("--episodes", type=int, default=100, help="recorded training episodes")
    p.add_argument("--val-episodes", type=int, default=12, help="recorded validation episodes")
    p.add_argument("--town", default="town01", help="recording town (the training town)")
    p.add_argument(
        "--weathers", type=int_list, default=(1, 3, 6, 8), help="recording weathers (the training ones)"
    )
    p.add_argument(
        "--junction-conditions",
        type=_strs,
        default=",".join(DEFAULT_CONDITIONS),
        help="the junction test's conditions, comma separated",
    )
    p.add_argument(
        "--junction-weathers", type=int_list, default=None, help="limit the junction test to these weathers"
    )
    p.add_argument(
        "--junction-kinds", type=_strs, default=KINDS, help=f"junction kinds probed ({', '.join(KINDS)})"
    )
    p.add_argument("--bench-episodes", type=int, default=5, help="CoRL2017 episodes per task and weather")
    p.add_argument(
        "--bench-conditions",
        type=_strs,
        default=",".join(CONDITION_NAMES),
        help="CoRL2017 conditions, comma separated",
    )
    p.add_argument(
        "--bench-tasks", type=_strs, default=",".join(TASKS), help="CoRL2017 tasks, comma separated"
    )
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="training device")
    p.add_argument("--preset", choices=("default", "tiny"), default="default", help=argparse.SUPPRESS)
    p.add_argument(
        "--jobs", type=int, default=1, help="training runs at once (2 on 2 cores halves each one's threads)"
    )
    p.add_argument("--only", default=None, help="arm=NAME,seed=K: run one job of an existing study (a shard)")
    p.add_argument("--threads", type=int, default=None, help="torch threads of a job (default: cpus / jobs)")
    p.add_argument("--workers", type=int, default=2, help="simulator worker processes of a job's evaluation")
    p.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    p.add_argument(
        "--allow-other-commit",
        action="store_true",
        help="run jobs although this code is not the commit study.json was fixed at",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def settings_from_args(a: argparse.Namespace) -> StudySettings:
    return StudySettings(
        arms=a.arms,
        seeds=a.seeds,
        steps=a.steps,
        train_minutes=a.train_minutes,
        batch_size=a.batch_size,
        data=a.data,
        val=a.val,
        episodes=a.episodes,
        val_episodes=a.val_episodes,
        town=a.town,
        weathers=a.weathers,
        junction_conditions=a.junction_conditions,
        junction_weathers=a.junction_weathers,
        junction_kinds=a.junction_kinds,
        bench_episodes=a.bench_episodes,
        bench_conditions=a.bench_conditions,
        bench_tasks=a.bench_tasks,
        device=a.device,
        preset=a.preset,
    )


def main(a: argparse.Namespace) -> int:
    if a.only:
        st = load_settings(a.out)
        arm, seed = parse_only(a.only, st)
        run_job(
            a.out,
            arm,
            seed,
            threads=a.threads or os.cpu_count() or 1,
            workers=a.workers,
            allow_other_commit=a.allow_other_commit,
        )
        return 0
    if a.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {a.jobs}")
    run_study(
        a.out,
        settings_from_args(a),
        jobs=a.jobs,
        progress=not a.no_progress,
        allow_other_commit=a.allow_other_commit,
    )
    if not a.no_report:
        from sncm.workflows.study_report import write_report

        paths = write_report([a.out], a.out)
        print(Path(paths["markdown"]).read_text())
    return 0
