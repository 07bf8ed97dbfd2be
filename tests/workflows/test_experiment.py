"""Experiments declared as data (``sncm experiment run``): stage keys follow their inputs, a changed
setting redoes only what depends on it, a frozen experiment refuses changed settings after its first
result, and the default recipe's QUICK variant runs end to end, killed and resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sncm.workflows import experiment as ex

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "experiments" / "default_recipe.toml"


def keys(exp: ex.Experiment) -> dict[str, str]:
    """Every stage's key as the runner computes it, with a made-up digest per finished stage."""
    done: dict[str, dict] = {}
    for s in exp.stages:
        k = ex.stage_key(s, exp.settings, done)
        done[s.name] = {"key": k, "digest": "d-" + s.name}
    return {n: v["key"] for n, v in done.items()}


def test_a_changed_setting_changes_only_the_keys_that_depend_on_it():
    base = keys(ex.load(RECIPE, quick=True))
    steps = keys(ex.load(RECIPE, quick=True, changes={"steps": "5"}))
    assert {n for n in base if base[n] != steps[n]} == {"train", "bundle", "junctions", "corl"}
    town = keys(ex.load(RECIPE, quick=True, changes={"town": "curves01"}))
    assert all(base[n] != town[n] for n in base)  # every stage records or drives in the town
    assert keys(ex.load(RECIPE, quick=True)) == base  # the same file, the same keys
    with pytest.raises(ex.ExperimentError, match="no such setting"):
        ex.load(RECIPE, changes={"stpes": "5"})
    with pytest.raises(ex.ExperimentError, match="not a int"):
        ex.load(RECIPE, changes={"steps": "many"})


MATRIX = """
name = "m"
[settings]
matching_weight = 0.1
steps = 10
[matrix.jobs]
arm = [{arm = "cil", matching_weight = 0.0}, {arm = "sncm", matching_weight = 0.1}]
seed = [0, 1]
[matrix.curve]
arm = [{arm = "sncm"}]
seed = [3]
[[stage]]
name = "data"
run = "sncm-sim collect --out {out}"
[[stage]]
name = "train"
foreach = ["jobs", "curve"]
needs = ["data"]
run = "sncm-train --data {data} --out {out} --seed {seed} --matching-weight {matching_weight} --steps {steps}"
[[stage]]
name = "bundle"
foreach = "jobs"
needs = ["train"]
run = "sncm-export {last:train:checkpoints/step_*.pt} --out {out}"
[[stage]]
name = "report"
needs = ["bundle"]
run = "sncm study report {bundle} --out {out}"
"""


def test_until_keeps_the_named_stages_and_what_they_need_with_the_whole_runs_keys(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(MATRIX)
    exp = ex.load(f)
    whole = keys(exp)
    part = ex.upto(exp.stages, ["bundle@sncm-seed1"])
    assert [s.name for s in part] == ["data", "train@sncm-seed1", "bundle@sncm-seed1"]
    exp.stages = part
    assert keys(exp) == {n: whole[n] for n in keys(exp)}  # a later full run finds these folders done
    every = [s.name for s in ex.upto(ex.load(f).stages, ["train"])]  # a matrix stage: all its cells
    assert every == ["data"] + [n for n in whole if n.startswith("train@")]
    with pytest.raises(ex.ExperimentError, match="names no stage"):
        ex.upto(ex.load(f).stages, ["trian"])


def test_a_matrix_repeats_stages_per_cell_and_joins_them_where_one_stage_needs_all(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(MATRIX)
    exp = ex.load(f)
    names = [s.name for s in exp.stages]
    assert names == [
        "data",
        "train@cil-seed0",
        "train@cil-seed1",
        "train@sncm-seed0",
        "train@sncm-seed1",
        "train@sncm-seed3",
        "bundle@cil-seed0",
        "bundle@cil-seed1",
        "bundle@sncm-seed0",
        "bundle@sncm-seed1",
        "report",
    ]
    by = {s.name: s for s in exp.stages}
    assert by["bundle@sncm-seed1"].needs == ("train@sncm-seed1",)  # the same cell's
    assert by["report"].needs == tuple(n for n in names if n.startswith("bundle@"))  # every cell's
    folders = {n: tmp_path / n for n in names}
    cmd = ex.command(by["train@cil-seed1"], exp.settings, tmp_path / "o", folders)
    assert cmd[cmd.index("--matching-weight") + 1] == "0.0" and cmd[cmd.index("--seed") + 1] == "1"
    assert cmd[cmd.index("--data") + 1] == str(tmp_path / "data")
    curve = ex.command(by["train@sncm-seed3"], exp.settings, tmp_path / "o", folders)
    assert curve[curve.index("--matching-weight") + 1] == "0.1"  # the setting, where the cell has none
    report = ex.command(by["report"], exp.settings, tmp_path / "o", folders)
    assert report[3:7] == [str(folders[n]) for n in names if n.startswith("bundle@")]
    k = keys(exp)
    assert len({k[n] for n in names}) == len(names)  # every cell its own key
    assert keys(ex.load(f, changes={"steps": "11"}))["data"] == k["data"]
    other = MATRIX.replace("[matrix.curve]", '[matrix.other]\narm = [{arm = "x"}]\n[matrix.curve]')
    f.write_text(other.replace('foreach = "jobs"', 'foreach = "other"'))
    with pytest.raises(ex.ExperimentError, match="no cell 'x'"):
        ex.load(f)
    f.write_text(MATRIX.replace('foreach = "jobs"', 'foreach = "nope"'))
    with pytest.raises(ex.ExperimentError, match="no such matrix"):
        ex.load(f)


def test_bad_files_are_refused_with_the_reason(tmp_path):
    cases = {
        'name = "x"\n[[stage]]\nname = "a"\nrun = "rm -rf /"\n': "one of",
        'name = "x"\n[[stage]]\nname = "a"\nneeds = ["b"]\nrun = "sncm-sim collect --out {out}"\n': "not a stage listed before",
        'name = "x"\n[[stage]]\nname = "a"\nrun = "sncm-sim collect --out {out} --episodes {n}"\n': "neither out",
        'name = "x"\n[[stage]]\nname = "a"\nrun = "sncm-sim"\nbogus = 1\n': "unknown or missing field",
    }
    for text, why in cases.items():
        f = tmp_path / "e.toml"
        f.write_text(text)
        with pytest.raises(ex.ExperimentError, match=why):
            ex.load(f)


def test_a_frozen_experiments_settings_cannot_change_after_its_first_result(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text(
        'name = "s"\nfrozen = true\n[settings]\nseed = 1\n[[stage]]\nname = "a"\nrun = "sncm-sim collect --seed {seed} --out {out}"\nresult = true\n'
    )
    exp = ex.load(f)
    out = tmp_path / "run" / "a"
    out.mkdir(parents=True)
    ex._record(
        exp, tmp_path / "run", exp.stages[0], out, "k", {"command": ["sncm-sim"], "wall_s": 0, "digest": "d"}
    )
    ex._check_frozen(exp, tmp_path / "run")  # the same settings: fine
    with pytest.raises(ex.ExperimentError, match="changed after its first result"):
        ex._check_frozen(ex.load(f, changes={"seed": "2"}), tmp_path / "run")
    # a matrix is fixed too: the arms' weights and the seeds of a frozen study
    m = tmp_path / "m.toml"
    m.write_text(
        MATRIX.replace('name = "m"', 'name = "m"\nfrozen = true').replace(
            'run = "sncm-sim collect --out {out}"', 'run = "sncm-sim collect --out {out}"\nresult = true'
        )
    )
    fixed = ex.load(m)
    (tmp_path / "mrun").mkdir()
    ex._record(
        fixed,
        tmp_path / "mrun",
        fixed.stages[0],
        out,
        "k",
        {"command": ["sncm-sim"], "wall_s": 0, "digest": "d"},
    )
    ex._check_frozen(fixed, tmp_path / "mrun")
    m.write_text(m.read_text().replace("seed = [0, 1]", "seed = [0, 1, 2]"))
    with pytest.raises(ex.ExperimentError, match="changed after its first result"):
        ex._check_frozen(ex.load(m), tmp_path / "mrun")


TINY = Path(__file__).with_name("tiny_experiment.toml")


@pytest.mark.slow
def test_an_experiment_runs_end_to_end_killed_and_resumed(tmp_path):
    """Killed during its second stage, run again: the first stage is kept (same key), the rest run,
    the result's report rebuilds from its records alone; a third run does nothing."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sncm.workflows.cli", "experiment", "run", str(TINY), "--out", str(out)]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.time() + 600
    while not list(out.glob("more-*/stage.log")) and time.time() < deadline:
        time.sleep(0.2)
    os.killpg(first.pid, signal.SIGKILL)  # killed while the second stage runs
    first.wait()
    assert {p.parent.name.split("-")[0] for p in out.glob("*/done.json")} == {"demonstrations"}
    kept = next(out.glob("demonstrations-*/done.json")).read_text()
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert second.returncode == 0, second.stdout[-2000:] + second.stderr[-2000:]
    assert "[demonstrations] done before" in second.stdout
    assert next(out.glob("demonstrations-*/done.json")).read_text() == kept
    done = {p.parent.name.split("-")[0]: json.loads(p.read_text()) for p in out.glob("*/done.json")}
    assert set(done) == {"demonstrations", "more", "corl"}
    assert all(len(d["digest"]) == 64 and d["commit"] for d in done.values())
    corl = next(out.glob("corl-*"))
    rebuilt = tmp_path / "rebuilt"
    rc = subprocess.run(
        [sys.executable, "-m", "sncm.evaluation.bench", "report", str(corl), "--out", str(rebuilt)],
        capture_output=True,
    ).returncode
    assert rc == 0
    summary = lambda d: json.loads((d / "results.json").read_text())["summary"]  # noqa: E731
    assert summary(rebuilt) == summary(corl)
    third = subprocess.run(cmd, capture_output=True, text=True, timeout=300)  # everything done: nothing runs
    assert third.returncode == 0 and third.stdout.count("done before") == 3
