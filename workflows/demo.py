"""``sncm demo``: the whole system end to end on one machine, every artefact in one run folder.

    collect (sncm-sim collect) -> train (sncm.training, the default recipe, SNCM loss, bf16 where the
      CPU has it) -> [DAgger rounds] -> export (sncm.export; the monitor's reference from the training
      demonstrations) -> serve (sncm-serve subprocess) -> drive a reduced benchmark, the junction test
      and NoCrash-regular (small scale) through /act -> serve the released policy and drive the same
      junction test -> report: both policies' junction tables and both monitors' verdicts

Two policies, so a newcomer sees what the product does: the one trained here in a few minutes, and
the **released best policy** (``benchmarks/results/nocrash/policy_v3/bundle``, in the repository: no
training needed), which drives the same junction test. The monitor should stay quiet on the
released one and judge every command of the trained one.

Training is a fixed number of steps (``train_steps``), not a time budget, so what the trained policy
reaches is the same on every CPU up to its float kernels (bf16 where the CPU has it); only the time
it takes differs (``train_minutes`` > 0 adds a budget that may stop it earlier, as before). The
default is sized for the 15 minutes of the slowest class (AVX2 only, ~2.7 fp32 steps/s at batch 64).

``dagger_rounds`` > 0 splits the steps evenly between the first training and the rounds that follow
it; then the last round's final checkpoint is exported, not ``best.pt``: the validation loss is
measured on expert frames and cannot see the states DAgger adds (decided before measuring, as for
``runs/dagger`` in benchmarks/results/recipe/). The expert's recordings are kept apart
(``data/train/expert``) so the monitor's reference is built from demonstrations only.

The run folder (``--out``) ends up holding::

    data/train/expert/        CIL HDF5 files recorded by the simulator's expert (with noise), which
                              also build the monitor's reference; data/val/: validation episodes
    data/train/dagger_k/      round k's frames: the policy drove, the expert labelled (DAgger)
    dagger_k/bundle/          the bundle that drove round k
    train/                    the trainer's run: checkpoints/, config.json, priors.png, train.csv, ...
    bundle/                   the exported bundle: manifest.json, perception.onnx, branch_*.onnx, ...
    bench/policy/             the served policy's benchmark: episodes.jsonl, results.json, report.md,
                              success.png, confusion.png, serve.log
    bench/expert/             the expert through the same harness (upper reference)
    bench/junctions/          the junction test of the served policy: probes.jsonl, junctions.json/.md/.png
    bench/nocrash_policy/     NoCrash-regular at a small scale (5 routes, training town, weather 1), and
    bench/nocrash_expert/     the expert on the same episodes (sncm-bench nocrash's records and report)
    bench/released/           the released policy's junction test (probes.jsonl, junctions.md, ...)
    compare.md                expert vs policy, cell by cell, and the NoCrash line
    monitor.json              the service's /monitor after the trained policy's drive (per command)
    released_monitor.json     the same for the released policy after its junction test
    demo.json                 settings, stage timings, paths

This is the one module of ``sncm.clients`` that imports torch (through ``sncm.training`` and
``sncm.export``), and only inside the stages that train and export.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from sncm import machine
from sncm.clients.client import ActClient
from sncm.clients.serve import ServeProcess
from sncm.commands import COMMAND_NAMES
from sncm.evaluation.bench import BENCH_SERVE_ARGS, benchmark, served_policy_info
from sncm.evaluation.nocrash import NoCrashProtocol
from sncm.evaluation.protocol import Protocol
from sncm.evaluation.report import compare
from sncm.evaluation.runner import DriverSpec

# The released best policy (NoCrash v3, the converged study's SNCM seed 0), kept in the repository.
RELEASED = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "nocrash" / "policy_v3" / "bundle"
MIN_VAL_FRAMES = 60  # per command: the export's drift calibration needs a few windows of them
MAX_VAL_PARTS = 6
VAL_SEED_OFFSET = 10_000
DAGGER_SEED_OFFSET = 20_000  # round k drives episodes from seed + 20 000 * k: new routes each round


@dataclass(frozen=True)
class DemoConfig:
    """What the demo does at each stage. Counts of episodes are simulator episodes."""

    train_episodes: int = 48  # expert episodes recorded for training (town01, training weathers): ~29k frames
    val_episodes: int = 6  # recorded for validation, best.pt, drift calibration and int8
    weathers: tuple[int, ...] = (1, 3, 6, 8)  # CoRL2017's training weathers
    town: str = "town01"
    train_steps: int = 800  # fixed: ~5 min of fp32 on an AVX2-only 2-core machine, ~3 min bf16 with AMX
    train_minutes: float = 0.0  # 0 = no time budget (one may stop training earlier on a slow CPU)
    batch_size: int = 64  # the default recipe's (seed: 64)
    preset: str = "default"  # the trainer's recipe: seed + CIL (balanced batches, augmentations, dropout)
    matching_weight: float | None = None  # None: the trainer's default
    dagger_rounds: int = 0  # rounds of DAgger collection after the first training (0 = plain imitation)
    dagger_episodes: int = 48  # episodes the policy drives per round
    bench: Protocol = field(default_factory=lambda: Protocol(episodes=1))
    # NoCrash-regular at the demo's small scale: 5 test routes, training town, weather 1, one repetition
    nocrash: NoCrashProtocol = field(
        default_factory=lambda: NoCrashProtocol(
            tasks=("regular",), conditions=("training",), routes=5, repetitions=1, weathers=(1,)
        )
    )
    junction_conditions: tuple[str, ...] = ("training", "new_town")  # the junction test, in weather 1 only
    junction_weathers: tuple[int, ...] = (1,)
    junction_kinds: tuple[str, ...] = ("X", "T_stem", "T_side", "corner")
    bench_workers: int = 2
    released: str | None = str(RELEASED)  # a bundle to serve beside the trained one (None: none)
    seed: int = 0
    threads: int = 2  # torch threads while training

    def __post_init__(self) -> None:
        for name in (
            "train_episodes",
            "val_episodes",
            "train_steps",
            "batch_size",
            "bench_workers",
            "threads",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"DemoConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.train_minutes < 0:
            raise ValueError(f"DemoConfig.train_minutes must be >= 0, got {self.train_minutes}")
        if self.dagger_rounds < 0 or self.dagger_episodes < 1:
            raise ValueError(
                f"DemoConfig.dagger_rounds must be >= 0 and dagger_episodes >= 1, got {self.dagger_rounds}, {self.dagger_episodes}"
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["bench"] = self.bench.to_dict()
        d["nocrash"] = self.nocrash.to_dict()
        d["released"] = None if self.released is None else _released_name(self.released)  # no host path
        return d


# A smoke run of about two minutes on 2 cores: every stage runs, on toy amounts.
QUICK = DemoConfig(
    train_episodes=2,
    val_episodes=2,
    weathers=(1,),
    train_steps=12,
    train_minutes=0.0,
    batch_size=8,
    dagger_rounds=1,  # the DAgger path stays exercised by the smoke run
    dagger_episodes=1,
    preset="tiny",
    bench=Protocol(tasks=("straight",), conditions=("new_town_weather",), episodes=1),
    nocrash=NoCrashProtocol(
        tasks=("regular",), conditions=("new_town",), routes=1, repetitions=1, weathers=(1,)
    ),
    bench_workers=1,
    junction_conditions=("new_town",),
    junction_kinds=("T_stem",),
)
DEFAULT = DemoConfig()


class Stages:
    """Numbered stage banners and timings (the stages' own progress bars run in between)."""

    def __init__(self, names: list[str]) -> None:
        self.names, self.times, self._k, self._t0 = names, {}, 0, time.perf_counter()

    def begin(self, name: str) -> None:
        self._k += 1
        self._start = time.perf_counter()
        print(f"\n== [{self._k}/{len(self.names)}] {name} ==", flush=True)

    def end(self, name: str, note: str = "") -> None:
        self.times[name] = round(time.perf_counter() - self._start, 1)
        print(f"   {name}: {self.times[name]:.1f} s{'  ' + note if note else ''}", flush=True)

    @property
    def total_s(self) -> float:
        return round(time.perf_counter() - self._t0, 1)


def command_counts(folder: Path) -> dict[str, int]:
    """Frames per command in the CIL files under ``folder``."""
    import h5py
    import numpy as np

    from sncm import cil
    from sncm.commands import from_cil_code

    counts = dict.fromkeys(COMMAND_NAMES, 0)
    for path in sorted(folder.rglob(cil.FILE_GLOB)):
        with h5py.File(path, "r") as f:
            codes, n = np.unique(f[cil.TARGETS_KEY][:, cil.COMMAND], return_counts=True)
        for code, k in zip(codes.tolist(), n.tolist(), strict=True):
            counts[from_cil_code(code).label] += k
    return counts


def collect(run: Path, cfg: DemoConfig) -> tuple[Path, Path]:
    """The simulator's noisy expert recorded as CIL HDF5 (``sncm.simulator.collect``, as ``sncm-sim collect``).

    Validation frames calibrate the drift thresholds per command, which needs every command in
    them: more validation episodes are recorded (in ``val/part_k``) until each command has
    ``MIN_VAL_FRAMES`` frames.
    """
    from sncm.simulator.collect import CollectConfig
    from sncm.simulator.collect import collect as record

    train_dir, val_dir = run / "data" / "train", run / "data" / "val"
    base = CollectConfig(
        town=cfg.town,
        weathers=cfg.weathers,
        episodes=cfg.train_episodes,
        seed=cfg.seed,
        workers=cfg.bench_workers,
    )
    record(base, train_dir / "expert")
    seed = cfg.seed + VAL_SEED_OFFSET  # other episodes than the training ones
    for part in range(MAX_VAL_PARTS):
        record(replace(base, episodes=cfg.val_episodes, seed=seed), val_dir / f"part_{part}")
        seed += cfg.val_episodes
        short = {c: n for c, n in command_counts(val_dir).items() if n < MIN_VAL_FRAMES}
        if not short:
            return train_dir, val_dir
        print(f"   validation frames short of {MIN_VAL_FRAMES} for {short}: recording more", flush=True)
    raise RuntimeError(f"after {MAX_VAL_PARTS} rounds the validation data still lacks frames: {short}")


def train(run: Path, cfg: DemoConfig, train_dir: Path, val_dir: Path, rounds=None) -> Path:
    """SNCM training with the trainer's Python API (``cfg.preset``, up to ``train_steps`` or
    ``train_minutes``) over everything under ``train_dir``. Without DAgger rounds it returns
    ``best.pt`` (lowest validation action MSE) where there is one; with them, each round exports the
    newest checkpoint, lets it drive (``dagger_round``), and training resumes over the new frames
    too, up to the next share of the budget; the last round's final checkpoint is returned."""
    import dataclasses

    from sncm.training.checkpoint import best_or_latest, latest_checkpoint
    from sncm.training.config import DataConfig, preset
    from sncm.training.trainer import train as run_training

    parts = cfg.dagger_rounds + 1
    every = max(min(cfg.train_steps // (2 * parts), 250), 1)
    tcfg = preset(
        cfg.preset,
        data=DataConfig(train_dir=train_dir, val_dir=val_dir, val_max_frames=600, num_workers=1),
        out_dir=run / "train",
        steps=cfg.train_steps,
        batch_size=cfg.batch_size,
        seed=cfg.seed,
        val_every=every,
        ckpt_every=every,
        log_every=max(min(25, cfg.train_steps // 4), 1),
        threads=cfg.threads,
        max_minutes=cfg.train_minutes,
    )
    if cfg.matching_weight is not None:
        tcfg = tcfg.replace(loss=dataclasses.replace(tcfg.loss, matching_weight=cfg.matching_weight))
    for k in range(parts):
        share = (k + 1) / parts
        run_training(
            tcfg.replace(
                steps=max(1, round(cfg.train_steps * share)),
                max_minutes=cfg.train_minutes * share,
                resume=k > 0,
            )
        )
        if k + 1 < parts:
            dagger_round(run, cfg, k + 1, latest_checkpoint(tcfg.out_dir), train_dir, val_dir, rounds)
    return best_or_latest(tcfg.out_dir) if cfg.dagger_rounds == 0 else latest_checkpoint(tcfg.out_dir)


def dagger_round(
    run: Path, cfg: DemoConfig, k: int, checkpoint: Path, train_dir: Path, val_dir: Path, rounds=None
) -> dict:
    """Export ``checkpoint``, let it drive ``cfg.dagger_episodes`` new episodes with the expert
    labelling every frame (``sncm-sim collect --policy``), into ``train_dir/dagger_k``."""
    from sncm.export import ExportConfig, export_bundle
    from sncm.simulator.collect import CollectConfig
    from sncm.simulator.collect import collect as record

    bundle = export_bundle(
        checkpoint,
        run / f"dagger_{k}" / "bundle",
        ExportConfig(val_dir=val_dir, name="sncm-demo", version=f"dagger-{k}", progress=False, force=True),
    )
    summary = record(
        CollectConfig(
            town=cfg.town,
            weathers=cfg.weathers,
            episodes=cfg.dagger_episodes,
            seed=cfg.seed + DAGGER_SEED_OFFSET * k,
            workers=cfg.bench_workers,
            policy=bundle,
        ),
        train_dir / f"dagger_{k}",
    )
    info = {
        "round": k,
        "checkpoint": in_run(run, checkpoint),
        "frames": summary.frames,
        "policy_frames": summary.policy_frames,
        "takeovers": summary.takeovers,
        "goals_reached": summary.goals_reached,
        "episodes": summary.episodes,
    }
    print(
        f"   DAgger round {k}: {summary.frames} frames, the policy drove {summary.policy_frames} "
        f"({summary.policy_frames / max(summary.frames, 1):.0%}), {summary.takeovers} take-overs, "
        f"goal reached {summary.goals_reached}/{summary.episodes}",
        flush=True,
    )
    if rounds is not None:
        rounds.append(info)
    return info


def export(run: Path, checkpoint: Path, val_dir: Path, cfg: DemoConfig) -> Path:
    from sncm.export import ExportConfig, export_bundle
    from sncm.training.checkpoint import load_checkpoint

    step = load_checkpoint(checkpoint).step
    ecfg = ExportConfig(
        val_dir=val_dir,
        reference_dir=run / "data" / "train" / "expert",  # every command's passages, demonstrations only
        name="sncm-demo",
        version=f"demo-step{step}",
        progress=True,
        force=True,
    )
    return export_bundle(checkpoint, run / "bundle", ecfg)


def drift_verdicts(monitor: dict) -> list[str]:
    """One line per command from ``GET /monitor``: the passage verdict and what it rests on."""
    cmds = monitor.get("commands", {})
    lines = [f"{'command':<12} {'passages':>8} {'needed':>7} {'unlike':>7} {'alarm':>6}  verdict"]
    for name in COMMAND_NAMES:
        c = cmds.get(name, {})
        st = c.get("steering", {})
        verdict = {
            "not_followed": "NOT FOLLOWED",
            "following": "following",
            "no_verdict": "no verdict yet",
            "uncalibrated": "uncalibrated (no passage reference)",
        }.get(c.get("verdict"), str(c.get("verdict")))
        lines.append(
            f"{name:<12} {int(st.get('passages', 0)):>8} {int(st.get('needed', 0)):>7} "
            f"{int(st.get('flagged', 0)):>7} {_num(st.get('alarm')):>6}  {verdict}"
        )
    return lines


def _num(v) -> str:
    return "–" if v is None else f"{float(v):.3f}"


def drive(run: Path, cfg: DemoConfig, bundle: Path, progress: bool) -> tuple[dict, dict, dict, dict, dict]:
    """Serve the bundle, drive the reduced benchmark, the junction test and NoCrash-regular through
    /act, read /monitor; the expert through the same benchmark and NoCrash episodes."""
    from sncm.evaluation.nocrash import nocrash

    bench = run / "bench"
    with ServeProcess(bundle, log_path=bench / "serve.log", extra_args=BENCH_SERVE_ARGS) as server:
        info = served_policy_info(server.url)
        name = f"SNCM demo ({info.get('model_version')})"
        spec = DriverSpec("http", name, url=server.url)
        policy = benchmark(
            cfg.bench, spec, bench / "policy", info=info, workers=cfg.bench_workers, progress=progress
        )
        junctions = _junction_test(cfg, spec, bench / "junctions", info, progress)
        nc_policy = nocrash(
            cfg.nocrash,
            spec,
            bench / "nocrash_policy",
            info=info,
            workers=cfg.bench_workers,
            progress=progress,
        )
        with ActClient(server.url) as client:
            monitor = client.monitor()  # after every drive: the junction test's passages judge the turns
    expert = benchmark(
        cfg.bench,
        DriverSpec("expert", "expert"),
        bench / "expert",
        workers=cfg.bench_workers,
        progress=progress,
    )
    nc_expert = nocrash(
        cfg.nocrash,
        DriverSpec("expert", "expert"),
        bench / "nocrash_expert",
        workers=cfg.bench_workers,
        progress=progress,
    )
    return policy, expert, monitor, junctions, {"policy": nc_policy, "expert": nc_expert}


def _junction_test(cfg: DemoConfig, spec: DriverSpec, out: Path, info: dict, progress: bool) -> dict:
    """The demo's junction test (its conditions, weathers and kinds) of a served policy."""
    from sncm.evaluation.junction_bench import junction_test

    return junction_test(
        spec,
        out,
        conditions=cfg.junction_conditions,
        weathers=cfg.junction_weathers,
        kinds=cfg.junction_kinds,
        info=info,
        workers=cfg.bench_workers,
        progress=progress,
    )


def check_released(cfg: DemoConfig) -> Path:
    """The released bundle's folder; a clear error, before any stage runs, when it is not there."""
    bundle = Path(cfg.released)
    if not (bundle / "manifest.json").exists():
        raise RuntimeError(
            f"the released bundle is not at {bundle} (a wheel install has no results tree): run from a "
            "checkout, `sncm results fetch`, or pass --released PATH / --no-released"
        )
    return bundle


def drive_released(run: Path, cfg: DemoConfig, progress: bool) -> tuple[dict, dict] | None:
    """Serve the released bundle and drive the same junction test through /act; its /monitor after."""
    if cfg.released is None:
        return None
    bundle = check_released(cfg)
    out = run / "bench" / "released"
    log = run / "bench" / "released_serve.log"
    with ServeProcess(bundle, log_path=log, extra_args=BENCH_SERVE_ARGS) as server:
        info = served_policy_info(server.url)
        spec = DriverSpec("http", f"released ({info.get('model_version')})", url=server.url)
        junctions = _junction_test(cfg, spec, out, info, progress)
        with ActClient(server.url) as client:
            monitor = client.monitor()
    return junctions, monitor


def verdicts(monitor: dict) -> dict[str, str]:
    """Each command's verdict in a /monitor answer."""
    return {name: str(monitor.get("commands", {}).get(name, {}).get("verdict")) for name in COMMAND_NAMES}


def monitor_line(who: str, monitor: dict) -> str:
    """One sentence on a monitor: which commands it judged, and which it flags."""
    v = verdicts(monitor)
    flagged = [c for c, x in v.items() if x == "not_followed"]
    unjudged = [f"{c} ({x})" for c, x in v.items() if x not in ("following", "not_followed")]
    judged = "every command judged" if not unjudged else "not judged: " + ", ".join(unjudged)
    said = (
        "quiet (every command followed)"
        if not flagged and not unjudged
        else ("flags " + ", ".join(flagged) + " as not followed" if flagged else "flags nothing")
    )
    return f"The monitor on the {who}: {said}; {judged}."


def _released_name(path: str) -> str:
    """The released bundle's path in the repository (no host path in the summary), else its name."""
    p, root = Path(path).resolve(), RELEASED.parents[4]
    return str(p.relative_to(root)) if p.is_relative_to(root) else p.name


def _pct(junctions: dict) -> str:
    t = junctions["summary"]["all"]["turns"]
    return f"{100 * t['follow_rate']:.0f} % ({t['followed']}/{t['probes']})"


def nocrash_line(nc: dict) -> str:
    """The report's NoCrash line: success of the policy and of the expert on the same episodes."""
    out = []
    for who in ("policy", "expert"):
        o = nc[who]["summary"]["overall"]
        out.append(f"{who} {o['success']}/{o['episodes']}")
    proto = nc["policy"]["protocol"]
    e = nc["policy"]["summary"]["overall"]["endings"]
    return (
        f"NoCrash-{'/'.join(proto['tasks'])} ({proto['routes']} test routes, {'/'.join(proto['conditions'])}, "
        f"weathers {proto['weathers']}, {proto['repetitions']} repetition; a small scale, not the benchmark): "
        + ", ".join(out)
        + f" reached the goal without a collision (the policy: {e['collision_vehicle']} vehicle, "
        f"{e['collision_pedestrian']} pedestrian, {e['collision_other']} other collisions, {e['timeout']} time-outs)."
    )


def prepare(out: Path, force: bool) -> Path:
    if out.exists() and any(out.iterdir()):
        if not force:
            raise FileExistsError(f"{out} is not empty: pass --force to start it afresh, or another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench").mkdir()
    return out


def run_demo(
    out: str | Path, cfg: DemoConfig = DEFAULT, *, force: bool = False, progress: bool = True
) -> dict:
    """Every stage, in order; returns (and writes to ``demo.json``) what it did and where."""
    if cfg.released is not None:
        check_released(cfg)  # before minutes of recording and training, not after them
    run = prepare(Path(out), force)
    stages = Stages(["collect", "train", "export", "serve and drive", "released policy", "report"])
    stages.begin("collect")
    train_dir, val_dir = collect(run, cfg)
    n_train = len(list((train_dir / "expert").glob("*.h5")))  # DAgger rounds add their own folders later
    stages.end("collect", f"{n_train} training files, {len(list(val_dir.rglob('*.h5')))} validation files")
    stages.begin("train")
    rounds: list[dict] = []
    ckpt = train(run, cfg, train_dir, val_dir, rounds)
    stages.end("train", str(ckpt))
    stages.begin("export")
    bundle = export(run, ckpt, val_dir, cfg)
    stages.end("export", str(bundle))
    stages.begin("serve and drive")
    policy, expert, monitor, junctions, nc = drive(run, cfg, bundle, progress)
    stages.end("serve and drive", f"{policy['finished']} + {expert['finished']} episodes")
    stages.begin("released policy")
    released = drive_released(run, cfg, progress)
    stages.end("released policy", "skipped" if released is None else f"{cfg.released}")
    stages.begin("report")
    trained = trained_as(bundle, monitor)
    lines = [monitor_line("policy trained here", monitor)]
    if released is not None:
        lines.append(monitor_line("released policy", released[1]))
        lines.append(
            "Junction test, turn commands followed: the released policy "
            f"{_pct(released[0])}, the policy trained here {_pct(junctions)}."
        )
    comparison = "\n\n".join(
        [provenance_line(trained), compare(expert, policy), nocrash_line(nc), "\n".join(lines)]
    )
    (run / "compare.md").write_text(comparison)
    (run / "monitor.json").write_text(json.dumps(monitor, indent=1))
    if released is not None:
        (run / "released_monitor.json").write_text(json.dumps(released[1], indent=1))
    print(comparison)
    from sncm.evaluation.junction_bench import markdown as junction_markdown

    print(junction_markdown(junctions))
    print("Drift verdicts of the service (/monitor) after the trained policy's drive:")
    print("\n".join(drift_verdicts(monitor)))
    if released is not None:
        print("\nDrift verdicts after the released policy's junction test:")
        print("\n".join(drift_verdicts(released[1])))
    stages.end("report")
    summary = {
        "machine": machine.describe(),
        "trained": trained,
        "config": cfg.to_dict(),
        "stages_s": stages.times,
        "dagger": rounds,
        "total_s": stages.total_s,
        "paths": {
            "train_data": in_run(run, train_dir),
            "val_data": in_run(run, val_dir),
            "checkpoint": in_run(run, ckpt),
            "bundle": in_run(run, bundle),
            "policy_results": in_run(run, run / "bench" / "policy" / "results.json"),
            "expert_results": in_run(run, run / "bench" / "expert" / "results.json"),
            "compare": in_run(run, run / "compare.md"),
            "monitor": in_run(run, run / "monitor.json"),
            "junctions": in_run(run, run / "bench" / "junctions" / "junctions.md"),
            "nocrash_policy": in_run(run, run / "bench" / "nocrash_policy" / "report.md"),
            "nocrash_expert": in_run(run, run / "bench" / "nocrash_expert" / "report.md"),
        },
        "success_pct": {
            "policy": policy["summary"]["overall"]["success_pct"],
            "expert": expert["summary"]["overall"]["success_pct"],
        },
        "mismatch_rate": {
            "policy": policy["summary"]["overall"]["mismatch_rate"],
            "expert": expert["summary"]["overall"]["mismatch_rate"],
        },
        "drifting": [n for n, c in monitor.get("commands", {}).items() if c.get("drifting")],
        "junction_follow_rate": junctions["summary"]["all"]["turns"]["follow_rate"],
        "verdicts": verdicts(monitor),
        "released": None
        if released is None
        else {
            "bundle": _released_name(cfg.released),
            "model_version": released[1].get("model", {}).get("model_version"),
            "junction_follow_rate": released[0]["summary"]["all"]["turns"]["follow_rate"],
            "junction_turns": released[0]["summary"]["all"]["turns"],
            "verdicts": verdicts(released[1]),
            "junctions": in_run(run, run / "bench" / "released" / "junctions.md"),
            "monitor": in_run(run, run / "released_monitor.json"),
        },
        "nocrash": {
            who: {k: nc[who]["summary"]["overall"][k] for k in ("episodes", "success", "endings")}
            for who in ("policy", "expert")
        },
    }
    (run / "demo.json").write_text(json.dumps(summary, indent=1))
    print(f"\nsncm demo: done in {stages.total_s:.0f} s; everything is in {run}")
    return summary


def in_run(run: Path, path: Path) -> str:
    """A path of the summary, relative to the run folder (no host path in a record that travels)."""
    return os.path.relpath(Path(path).resolve(), Path(run).resolve())


def trained_as(bundle: Path, monitor: dict) -> dict:
    """Steps, precision and seconds of training (from the bundle's manifest), and how it was served."""
    from sncm.manifest import load_bundle_manifest

    training = load_bundle_manifest(bundle).training
    model = monitor.get("model", {})
    return {
        "steps": training.get("step"),
        "precision": training.get("precision"),
        "train_seconds": training.get("train_seconds"),
        "served_backend": model.get("backend"),
        "served_int8": model.get("int8"),
    }


def provenance_line(trained: dict) -> str:
    """The report's first line: the CPU, and the steps and precision the figures below come from."""
    secs = trained.get("train_seconds")
    took = f" in {secs / 60:.1f} min" if isinstance(secs, int | float) else ""
    return (
        f"Machine: {machine.one_line()}. Trained {trained.get('steps')} steps, {trained.get('precision')}"
        f"{took}; served on {trained.get('served_backend')}, {'int8' if trained.get('served_int8') else 'fp32'}."
    )


def config_for(quick: bool, **overrides) -> DemoConfig:
    """``QUICK`` or ``DEFAULT`` with any given fields replaced (``None`` values are ignored)."""
    base = QUICK if quick else DEFAULT
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})
