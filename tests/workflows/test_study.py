"""``sncm study`` end to end on a tiny config (2 arms x 1 seed, a few steps, a few probes), killed
and resumed; the report's layout and intervals; ``sncm-visualize`` on a checkpoint and a bundle."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sncm.workflows.cli import main as sncm_main
from sncm.workflows.study import Arm, StudySettings, init_study, parse_only
from sncm.workflows.study_report import (
    _boot,
    _boot_paired,
    _case_figures,
    _md_completeness,
    _md_curve,
    _md_nocrash,
    _nocrash,
    _route_of,
    _verdict,
    completeness,
    fig6_cases,
    learning_curve,
    primary_endpoint,
)
from sncm.workflows.visualize import heatmaps, load_frames
from sncm.workflows.visualize import main as visualize

STUDY = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "study_converged"


def _study_args(out, data, val):
    return [
        "study",
        "--out",
        str(out),
        "--preset",
        "tiny",
        "--seeds",
        "1",
        "--steps",
        "4",
        "--train-minutes",
        "0",
        "--batch-size",
        "8",
        "--data",
        str(data),
        "--val",
        str(val),
        "--junction-conditions",
        "new_town",
        "--junction-weathers",
        "1",
        "--junction-kinds",
        "T_stem",
        "--bench-episodes",
        "1",
        "--bench-tasks",
        "straight",
        "--bench-conditions",
        "new_town_weather",
        "--jobs",
        "1",
        "--workers",
        "1",
        "--no-progress",
    ]


def test_arms_and_settings(tmp_path):
    assert Arm.parse("cil").loss == {"matching_weight": 0.0} and Arm.parse("sncm").loss == {}
    arm = Arm.parse("sncm:w=1,bw=0.01,pass=dropout")
    assert (
        arm.loss == {"matching_weight": 1.0, "bandwidth": 0.01, "matching_pass": "dropout"}
        and ":" not in arm.name
    )
    with pytest.raises(ValueError, match="base must be"):
        Arm.parse("bc")
    with pytest.raises(ValueError, match="options are"):
        Arm.parse("sncm:lr=1")
    with pytest.raises(ValueError, match="go together"):
        StudySettings(data="x")
    st = init_study(tmp_path, StudySettings(seeds=2))
    assert parse_only("arm=cil,seed=1", st) == (Arm.parse("cil"), 1)
    with pytest.raises(ValueError, match="seed=<0..1>"):
        parse_only("arm=cil,seed=2", st)
    with pytest.raises(ValueError, match="other settings"):  # the settings are fixed once the study exists
        init_study(tmp_path, StudySettings(seeds=3))


def test_bootstrap_intervals():
    rng = np.random.default_rng(0)
    m, lo, hi = _boot([np.ones(20), np.ones(20)], rng)
    assert (m, lo, hi) == (1.0, 1.0, 1.0)
    a = [rng.random(200) < 0.5 for _ in range(3)]
    b = [rng.random(200) < 0.9 for _ in range(3)]
    d = _boot_paired(a, b, rng)
    assert 0.3 < d[0] < 0.5 and d[1] > 0 and "x: sncm is ahead by" in _verdict(d, "x", "sncm - cil")
    # a rate where lower is better (mismatch): the same positive difference puts the other arm ahead
    assert "x: cil is ahead by" in _verdict(d, "x", "sncm - cil", lower_is_better=True)
    neg = tuple(-v for v in reversed(d))
    assert "x: sncm is ahead by" in _verdict(neg, "x", "sncm - cil", lower_is_better=True)
    assert "x: cil is ahead by" in _verdict(neg, "x", "sncm - cil")
    same = _boot_paired(a, a, rng)
    assert same == (0.0, 0.0, 0.0) and "no measurable difference" in _verdict(same, "x", "sncm - cil")


def test_nocrash_rows_pair_the_same_episodes_and_say_who_is_ahead():
    rng = np.random.default_rng(1)

    def run(p_regular, seed):
        r = np.random.default_rng(seed)
        eps = {
            f"r/{t}/e{i:03d}": {"task": t, "success": bool(r.random() < p)}
            for t, p in (("regular", p_regular), ("dense", 0.2))
            for i in range(100)
        }
        return {"nocrash": eps}

    runs = {"cil": {s: run(0.4, s) for s in range(3)}, "sncm": {s: run(0.9, 10 + s) for s in range(3)}}
    nc = _nocrash(runs, ["cil", "sncm"], rng)
    assert nc["episodes"] == 200 and nc["tasks"] == ["regular", "dense"]
    assert nc["routes"] == {"regular": 100, "dense": 100}  # per task (no weathers in these ids)
    assert 0.3 < nc["success"]["regular"]["cil"][0] < 0.5 and nc["success"]["regular"]["sncm"][0] > 0.8
    reg, dense = nc["paired"]["sncm - cil"]["regular"], nc["paired"]["sncm - cil"]["dense"]
    assert reg[1] > 0 and dense[1] < 0 < dense[2]  # ahead on regular; dense alike (both 20 %)
    text = "\n".join(_md_nocrash({"arms": ["cil", "sncm"], "nocrash": nc}))
    assert "NoCrash regular, paired sncm - cil: sncm is ahead" in text and "NoCrash dense" in text
    # seed by seed: each seed's own paired difference (the seeds a three-seed bootstrap hides)
    per = nc["per_seed"]["sncm - cil"]["regular"]

    def rate(arm, s):
        return np.mean([e["success"] for e in runs[arm][s]["nocrash"].values() if e["task"] == "regular"])

    assert sorted(per) == [0, 1, 2]
    assert all(abs(per[s] - (rate("sncm", s) - rate("cil", s))) < 1e-12 for s in per)
    assert "sncm ahead on 3 of 3 seeds, behind on 0" in text
    # a run without NoCrash records: left out of the rows (completeness names it), its pair with it
    runs["cil"][0]["nocrash"] = {}
    part = _nocrash(runs, ["cil", "sncm"], rng)
    assert sorted(part["per_seed"]["sncm - cil"]["regular"]) == [1, 2]
    bare = {"done": {}, "episodes": {}, "probes": {}, "curve": {}}
    gaps = completeness(
        {a: {s: {**bare, **r} for s, r in runs[a].items()} for a in runs}, {}, list(runs), 3, None
    )
    assert "cil-s0: 0 NoCrash episodes of the 200 other runs have" in gaps["gaps"]
    for s in range(3):
        runs["cil"][s]["nocrash"] = {}
    assert _nocrash(runs, ["cil", "sncm"], rng) == {}  # an arm without any: no NoCrash section


def _full_runs(n_nocrash=100):
    def run(seed):
        return {
            "done": {"best_step": 11438},
            "episodes": {"e1": {}},
            "probes": {"p1": {}},
            "nocrash": {f"n{i}": {} for i in range(n_nocrash)},
            "curve": {1800: {}, 3600: {}, 7200: {}},
        }

    curve_only = {
        a: {s: {"done": {"best_step": 1800}, "curve": {1800: {}}} for s in (3, 4)} for a in ("cil", "sncm")
    }
    return {a: {s: run(s) for s in range(3)} for a in ("cil", "sncm")}, curve_only


def test_completeness_names_every_gap_and_the_primary_verdict_waits_for_none(tmp_path):
    protocol = json.loads((STUDY / "protocol.json").read_text())  # the converged study's own
    runs, curve_only = _full_runs()
    full = completeness(runs, curve_only, ["cil", "sncm"], 3, protocol)
    assert full["gaps"] == [] and full["counts"]["nocrash"]["sncm-s2"] == 100
    assert "Every job the study set out to run has finished" in "\n".join(
        _md_completeness({"completeness": full})
    )
    del runs["sncm"][2]
    del curve_only["cil"][4]
    runs["cil"][1]["nocrash"] = {f"n{i}": {} for i in range(40)}  # cut short
    del runs["cil"][0]["curve"][3600]
    curve_only["sncm"][3]["curve"] = {}
    runs["sncm"][4] = runs["sncm"][0]  # a seed in both runs/ and curve_runs/
    gaps = completeness(runs, curve_only, ["cil", "sncm"], 3, protocol)["gaps"]
    assert gaps == [
        "not finished: sncm-s2, cil-s4 (curve only)",
        "in both runs/ and curve_runs/: sncm-s4",
        "cil-s1: 40 NoCrash episodes of the 100 other runs have",
        "learning-curve point missing: cil-s0 step 3600, sncm-s3 (curve only) step 1800",
    ]
    (tmp_path / "protocol.json").write_text(json.dumps(protocol))
    res = {
        "arms": ["cil", "sncm"],
        "nocrash": {"paired": {"sncm - cil": {"regular": (0.2, 0.1, 0.3)}}},
        "completeness": {"gaps": gaps},
    }
    verdict = primary_endpoint(tmp_path, res)["verdict"]
    assert (
        verdict.startswith("No verdict: the study is not complete (not finished: sncm-s2")
        and "ahead" not in verdict
    )
    res["completeness"] = full
    assert "At convergence sncm is ahead of cil by 20.0 points" in primary_endpoint(tmp_path, res)["verdict"]


def test_route_clusters_widen_the_interval_where_a_routes_weathers_agree():
    rng = np.random.default_rng(0)
    routes = [f"test/r0/training/regular/e{i:03d}" for i in range(25) for _ in range(4)]
    ids = [f"test/r0/training/regular/w{w:02d}/e{i:03d}" for i in range(25) for w in (1, 3, 6, 8)]
    assert [_route_of(i) for i in ids] == routes
    # each route's four weathers end alike: 25 independent outcomes, not 100 (one seed, so the
    # interval is all the second level's: about twice as wide with routes drawn, sqrt(4))
    values = [np.repeat((rng.random(25) < 0.5).astype(float), 4)]
    episodes = _boot(values, np.random.default_rng(1))
    clusters = _boot(values, np.random.default_rng(1), clusters=routes)
    assert clusters[0] == episodes[0]
    assert (clusters[2] - clusters[1]) > 1.6 * (episodes[2] - episodes[1])
    # routes of one episode each: the same draws as items, the same interval
    assert _boot(values, np.random.default_rng(1), clusters=ids) == _boot(values, np.random.default_rng(1))


def test_the_primary_endpoint_named_in_protocol_json_gets_its_sentence(tmp_path):
    assert primary_endpoint(tmp_path, {"arms": ["cil", "sncm"]}) is None  # a study that named none
    (tmp_path / "protocol.json").write_text(json.dumps({"primary_endpoint": "NoCrash regular success, test"}))
    for ci, words in (
        ((0.12, 0.05, 0.2), "sncm is ahead of cil by 12.0 points [5.0, 20.0]"),
        ((0.02, -0.04, 0.09), "sncm is neither measurably ahead of nor behind cil: +2.0 points [-4.0, 9.0]"),
        ((-0.1, -0.2, -0.01), "sncm is behind cil by 10.0 points"),
    ):
        res = {"arms": ["cil", "sncm"], "nocrash": {"paired": {"sncm - cil": {"regular": ci}}}}
        assert words in primary_endpoint(tmp_path, res)["verdict"]
    assert "no verdict" in primary_endpoint(tmp_path, {"arms": ["cil", "sncm"], "nocrash": {}})["verdict"]


def test_learning_curve_counts_every_seed_at_its_steps_and_the_end_on_the_curves_probes():
    def probes(p_turn, seed, n=40):
        r = np.random.default_rng(seed)
        cmds = ["left", "right", "straight", "follow_lane"]
        return {f"p{i}": {"command": cmds[i % 4], "followed": bool(r.random() < p_turn)} for i in range(n)}

    end_only = {f"q{i}": {"command": "left", "followed": False} for i in range(10)}  # not a curve probe
    runs = {
        arm: {
            s: {
                "done": {"best_step": 11438},
                "curve": {1800: probes(p0, s), 7200: probes(p1, 10 + s)},
                "probes": {**probes(p1, 20 + s), **end_only},
            }
            for s in range(3)
        }
        for arm, p0, p1 in (("cil", 0.3, 0.5), ("sncm", 0.7, 0.9))
    }
    curve_only = {arm: {s: {"curve": {1800: probes(0.5, 30 + s)}} for s in (3, 4)} for arm in ("cil", "sncm")}
    lc = learning_curve(runs, curve_only, ["cil", "sncm"], np.random.default_rng(0))
    assert sorted(lc["sncm"]) == [1800, 7200, 11438]
    assert lc["sncm"][1800]["seeds"] == 5 and lc["sncm"][7200]["seeds"] == 3  # 5 seeds at the first point
    assert lc["sncm"][11438]["probes"] == 40  # the end point on the curve's probes only
    assert lc["sncm"][11438]["turn_follow"][0] > lc["cil"][11438]["turn_follow"][0]
    table = "\n".join(_md_curve({"learning_curve": lc}))
    assert "| sncm, turns |" in table and "step 11438" in table and "(n=5)" in table


@pytest.mark.slow
def test_fig6_cases_rank_probes_by_seeds_and_keep_to_the_seeds_with_bundles():
    def probes(wrong):  # two turn probes and a follow-lane one; ``wrong``: the ones not followed
        cmds = {"p/a": "left", "p/b": "right", "p/c": "follow_lane"}
        return {pid: {"command": c, "followed": pid not in wrong} for pid, c in cmds.items()}

    runs = {
        "cil": {0: {"probes": probes({"p/a", "p/c"})}, 1: {"probes": probes({"p/a", "p/b"})}},
        "sncm": {0: {"probes": probes(set())}, 1: {"probes": probes({"p/b"})}},
    }
    # p/a: cil wrong and sncm right at both seeds, first; p/c is lane following, never a case
    assert fig6_cases(runs, "cil", "sncm") == [("p/a", 0)]
    assert fig6_cases(runs, "sncm", "cil") == []
    assert fig6_cases(runs, "cil", "sncm", seeds=[1]) == [("p/a", 1)]  # only the seed with bundles
    assert fig6_cases(runs, "cil", "sncm", seeds=[]) == []


def test_case_figures_come_from_the_seeds_whose_two_bundles_are_there(tmp_path, tiny_bundle):
    pid = "training/town01/w01/A1/from_east/left"
    runs = {arm: {} for arm in ("cil", "sncm")}
    for arm in runs:
        for seed in (0, 1):
            folder = tmp_path / f"{arm}-s{seed}"
            folder.mkdir()
            if seed == 1:  # seed 0's bundles are gone (a packed copy); seed 1 keeps both arms'
                (folder / "bundle").symlink_to(tiny_bundle)
            probes = {pid: {"command": "left", "followed": arm == "sncm"}}
            runs[arm][seed] = {"folder": folder, "probes": probes}
    figs = _case_figures(runs, "cil", "sncm", tmp_path)
    assert figs["Fig. 6 style (cil wrong, sncm right; seed 1 only)"] == "fig6_cases.png"
    # Fig. 7 takes frames 2 and 4 of the strips; the tiny policy's probe may end before them
    assert set(figs) - {"Fig. 6 style (cil wrong, sncm right; seed 1 only)"} <= {
        "Fig. 7 style first-layer heatmaps (seed 1)"
    }
    assert (tmp_path / "fig6_cases.png").stat().st_size > 10_000
    (runs["sncm"][1]["folder"] / "bundle").unlink()  # no seed with both: nothing to re-drive
    assert _case_figures(runs, "cil", "sncm", tmp_path / "none") == {}


def test_study_end_to_end_killed_and_resumed(tmp_path, tiny_data_dir, tiny_val_dir):
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "sncm.workflows.cli", *_study_args(out, tiny_data_dir, tiny_val_dir)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    first = out / "runs" / "cil-s0" / "done.json"
    deadline = time.monotonic() + 240
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.5)
    assert first.exists(), "the first job did not finish"
    os.killpg(proc.pid, signal.SIGKILL)  # the study dies in the middle of its second job
    proc.wait()
    stamp = first.stat().st_mtime_ns
    assert not (out / "report.md").exists()

    assert sncm_main(_study_args(out, tiny_data_dir, tiny_val_dir)) == 0  # the same command continues
    assert first.stat().st_mtime_ns == stamp  # the finished job was kept, not rerun
    for job in ("cil-s0", "sncm-s0"):
        d = out / "runs" / job
        assert (d / "bundle" / "manifest.json").exists() and (d / "monitor.json").exists()
        assert (d / "junctions" / "junctions.json").exists() and (d / "bench" / "results.json").exists()
    res = json.loads((out / "results.json").read_text())
    assert res["arms"] == ["cil", "sncm"] and res["probes"] == 8 and res["episodes"] == 2
    assert "sncm - cil" in res["paired"]
    md = (out / "report.md").read_text()
    assert "## Table 2 layout" in md and "| Method | New town & weather T1 |" in md
    assert "## Paired difference sncm - cil" in md and "95 % interval" in md
    assert (out / "training_curves.png").stat().st_size > 10_000 and (out / "summary.png").exists()
    # the report merges run folders: the same folder again gives the same tables
    assert sncm_main(["study", "report", str(out), "--out", str(tmp_path / "merged"), "--no-figures"]) == 0
    assert json.loads((tmp_path / "merged" / "results.json").read_text())["success"] == res["success"]


def test_visualize_checkpoint_and_bundle(tmp_path, tiny_checkpoint, tiny_bundle, tiny_val_dir, capsys):
    h5 = sorted(tiny_val_dir.rglob("*.h5"))[0]
    frames = load_frames(h5, count=3)
    assert frames.shape == (3, 88, 200, 3) and frames.dtype == np.uint8
    out = tmp_path / "heat.png"
    assert (
        visualize(
            [
                "--checkpoint",
                str(tiny_checkpoint),
                "--bundle",
                str(tiny_bundle),
                "--frames",
                str(h5),
                "--count",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert out.stat().st_size > 10_000
    from sncm.workflows.visualize import bundle_activations, checkpoint_activations

    a_b, a_c = bundle_activations(tiny_bundle, frames), checkpoint_activations(tiny_checkpoint, frames)
    assert a_b.shape == a_c.shape and a_b.shape[:2] == (3, 32)  # the first conv block's 32 channels
    assert np.allclose(a_b, a_c, atol=1e-3)  # BN folded into the ONNX conv: the same activations
    m = heatmaps(a_b)
    assert m.shape == (3, 88, 200) and m.min() >= 0 and m.max() <= 1
    capsys.readouterr()
    assert (
        visualize(["--bundle", str(tiny_bundle), "--frames", str(tmp_path / "none.npy"), "--out", str(out)])
        == 2
    )
    assert "sncm-visualize: error" in capsys.readouterr().err
