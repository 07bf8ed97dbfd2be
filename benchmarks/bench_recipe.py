"""Recipe options measured side by side: the same data, the same time budget, two runs at a time.

    python benchmarks/bench_recipe.py --data runs/recipe/data/train --val runs/recipe/data/val \\
        --out runs/recipe/variants --minutes 8 --variants base,speed_head,dropout_pass,bw01

Each variant is the default preset (seed + CIL recipe, SNCM w_a = 0.1, bf16 where the CPU has it)
with one change. Runs go in pairs, one torch thread each, so both runs of a pair meet the same
machine; each ends at ``--minutes`` of training. The *decision* is read from validation data
(action MSE of best.pt, eval-mode D_B per command against the priors); the junction test of each
run's exported best.pt (``--junction-conditions``, weather 1, over /act) is printed beside it as
information, never used to choose. Finished variants are kept (rerun to resume).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
from pathlib import Path

from sncm import machine

VARIANTS = {
    "base": {},
    "speed_head": {"model": {"speed_head": True}},
    "dropout_pass": {"loss": {"matching_pass": "dropout"}},
    "bw01": {"loss": {"bandwidth": 0.01}},
    "bw03": {"loss": {"bandwidth": 0.03}},
    "cil": {"loss": {"matching_weight": 0.0}},
}
NAMES = ("follow_lane", "left", "right", "straight")


def _train(job: tuple[str, str, str, str, float, int]) -> str:
    import torch

    from sncm.training.checkpoint import best_or_latest, list_checkpoints
    from sncm.training.config import DataConfig, preset
    from sncm.training.trainer import train

    name, data, val, out, minutes, steps = job
    torch.set_num_threads(1)
    cfg = preset(
        "default",
        data=DataConfig(train_dir=data, val_dir=val, val_max_frames=1500),
        out_dir=out,
        steps=steps,
        max_minutes=minutes,
        threads=1,
        val_every=250,
        ckpt_every=250,
        log_every=50,
        progress=False,
    )
    change = VARIANTS[name]
    cfg = cfg.replace(
        model=dataclasses.replace(cfg.model, **change.get("model", {})),
        loss=dataclasses.replace(cfg.loss, **change.get("loss", {})),
    )
    if not (Path(out) / "done").exists():
        cfg = cfg.replace(resume=bool(list_checkpoints(out)))
        train(cfg)
        (Path(out) / "done").write_text("1")
    return str(best_or_latest(out))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--val", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--minutes", type=float, default=8.0, help="training budget of each run")
    p.add_argument(
        "--steps", type=int, default=100_000, help="step cap (the budget usually ends a run first)"
    )
    p.add_argument("--variants", default="base,speed_head,dropout_pass,bw01")
    p.add_argument("--junction-conditions", default="training,new_town")
    p.add_argument(
        "--no-junctions",
        action="store_true",
        help="validation figures only (no export, no junction test): a smoke run",
    )
    args = p.parse_args()
    print(f"machine: {machine.one_line()}", flush=True)
    names = [v.strip() for v in args.variants.split(",")]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}: choose from {', '.join(VARIANTS)}")
    jobs = [
        (n, str(args.data), str(args.val), str(args.out / n / "train"), args.minutes, args.steps)
        for n in names
    ]
    ctx = mp.get_context("spawn")
    best = {}
    for i in range(0, len(jobs), 2):  # pairs: both runs of a pair share the machine
        with ctx.Pool(min(2, len(jobs) - i)) as pool:
            for job, ckpt in zip(jobs[i : i + 2], pool.map(_train, jobs[i : i + 2]), strict=True):
                best[job[0]] = ckpt
    rows = [
        evaluate(n, best[n], args) if not args.no_junctions else validation_row(n, best[n]) for n in names
    ]
    (args.out / "variants.json").write_text(
        json.dumps({"machine": machine.describe(), "variants": rows}, indent=1)
    )
    print_table(rows)


def validation_row(n: str, checkpoint: str) -> dict:
    """Variant ``n``'s validation figures (what the decision is read from), without the junction test."""
    from sncm.training.checkpoint import load_checkpoint

    ck = load_checkpoint(checkpoint)
    val = ck.val_metrics
    return {
        "variant": n,
        "best_step": ck.step,
        "train_min": round(ck.extra["train_seconds"] / 60, 1),
        "val_action": val.get("action"),
        "val_db": {c: val.get(f"db_{c}") for c in NAMES},
        "val_std": {c: val.get(f"std_{c}") for c in NAMES},
        "junction_turns": None,
        "junction_ci": None,
        "lane_kept": None,
    }


def evaluate(n: str, checkpoint: str, args) -> dict:
    """Export variant ``n``'s best checkpoint, serve it, run the junction test; its table row."""
    from sncm.clients.serve import ServeProcess
    from sncm.evaluation.junction_bench import junction_test
    from sncm.evaluation.runner import DriverSpec
    from sncm.export import ExportConfig, export_bundle
    from sncm.training.checkpoint import load_checkpoint

    bundle = args.out / n / "bundle"
    if not (bundle / "manifest.json").exists():
        export_bundle(checkpoint, bundle, ExportConfig(val_dir=args.val, name=f"variant-{n}", force=True))
    with ServeProcess(
        bundle, log_path=args.out / n / "serve.log", extra_args=("--max-wait-ms", "0")
    ) as server:
        res = junction_test(
            DriverSpec("http", n, url=server.url),
            args.out / n / "junctions",
            conditions=tuple(args.junction_conditions.split(",")),
            weathers=(1,),
            workers=2,
            progress=False,
        )
    ck = load_checkpoint(checkpoint)
    val = ck.val_metrics
    turns = res["summary"]["all"]["turns"]
    return {
        "variant": n,
        "best_step": ck.step,
        "train_min": round(ck.extra["train_seconds"] / 60, 1),
        "val_action": val["action"],
        "val_db": {c: val[f"db_{c}"] for c in NAMES},
        "val_std": {c: val[f"std_{c}"] for c in NAMES},
        "junction_turns": turns["follow_rate"],
        "junction_ci": turns["follow_ci95"],
        "lane_kept": res["summary"]["all"]["overall"]["lane_kept_rate"],
    }


def print_table(rows: list[dict]) -> None:
    print(
        "| variant | best step | val action MSE | val D_B (fl / l / r / s) | eval std (fl / l / r / s) | "
        "junction turns followed [95 %] | lane kept |"
    )
    print("|---|---|---|---|---|---|---|")

    def num(v, fmt: str) -> str:
        return "–" if v is None else format(v, fmt)

    for r in rows:
        db = " / ".join(num(r["val_db"][c], ".3f") for c in NAMES)
        sd = " / ".join(num(r["val_std"][c], ".3f") for c in NAMES)
        if r["junction_turns"] is None:
            junctions, lane = "not run", "–"
        else:
            lo, hi = r["junction_ci"]
            junctions = f"{100 * r['junction_turns']:.0f} [{100 * lo:.0f}-{100 * hi:.0f}]"
            lane = f"{100 * r['lane_kept']:.0f} %"
        print(
            f"| {r['variant']} | {r['best_step']} | {num(r['val_action'], '.4f')} | {db} | {sd} | {junctions} | {lane} |"
        )


if __name__ == "__main__":
    main()
