"""sncm-train end to end on small generated CIL files: files written, baseline, help, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from sncm.training.checkpoint import load_checkpoint
from sncm.training.cli import main
from sncm.training.metrics import read_csv


def _args(train, val, out, *extra):
    return [
        "--data",
        str(train),
        "--val",
        str(val),
        "--out",
        str(out),
        "--steps",
        "4",
        "--config",
        "tiny",
        "--batch-size",
        "4",
        "--log-every",
        "2",
        "--no-progress",
        "--threads",
        "1",
        *extra,
    ]


def test_writes_checkpoint_priors_png_and_logs(synth_train, synth_val, tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(
            _args(
                synth_train,
                synth_val,
                out,
                *("--matching-weight", "0.3", "--balanced", "--augment", "--action-weights", "0.5,0.25,0.25"),
            )
        )
        == 0
    )
    assert "checkpoint:" in capsys.readouterr().out
    ckpt = load_checkpoint(out / "checkpoints" / "step_0000004.pt")
    assert ckpt.config.loss.matching_weight == 0.3 and ckpt.config.data.balanced is True
    assert ckpt.config.loss.action_weights == (0.5, 0.25, 0.25)
    for png in ("priors.png", "val_steering.png"):
        with Image.open(out / png) as im:
            assert im.format == "PNG" and im.width > 800 and im.height > 200
    rows = read_csv(out / "train.csv")
    assert [r["step"] for r in rows] == [2, 4] and all(r["loss"] > r["action"] > 0 for r in rows)
    assert read_csv(out / "val.csv")[-1]["step"] == 4
    assert list((out / "tb").glob("events.out.tfevents.*"))
    summary = json.loads((out / "data_summary.json").read_text())
    assert summary["frames"] == 128 and summary["clamped_speeds"] == 4 and summary["reach_goal_commands"] == 2
    priors = json.loads((out / "priors.json").read_text())
    assert np.allclose(np.array(priors["left"]), ckpt.priors[1].numpy())


def test_matching_weight_zero_is_the_cil_baseline(synth_train, synth_val, tmp_path):
    out = tmp_path / "cil"
    assert main(_args(synth_train, synth_val, out, "--matching-weight", "0")) == 0
    rows = read_csv(out / "train.csv")
    assert all(r["loss"] == r["action"] for r in rows)  # the matching term is not in the loss ...
    assert all(r["matching"] > 0 for r in rows)  # ... but is still measured, for comparison
    assert load_checkpoint(out / "checkpoints" / "step_0000004.pt").config.loss.matching_weight == 0.0


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    assert main(["--data", str(tmp_path / "missing"), "--out", str(tmp_path / "run"), "--steps", "1"]) == 2
    err = capsys.readouterr().err
    assert "sncm-train: error" in err and str(tmp_path / "missing") in err
    assert (
        main(
            [
                "--data",
                str(tmp_path),
                "--out",
                str(tmp_path / "run"),
                "--steps",
                "1",
                "--matching-weight",
                "-1",
            ]
        )
        == 2
    )
    assert "matching_weight must be >= 0" in capsys.readouterr().err


def test_help_is_documented():
    script = Path(sys.executable).with_name("sncm-train")  # the console script the install declares
    res = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0
    for option in (
        "--data",
        "--val",
        "--out",
        "--steps",
        "--matching-weight",
        "--resume",
        "--config",
        "--priors",
        "--balanced",
    ):
        assert option in res.stdout


def test_data_repeats_and_init_from_reach_the_config(tmp_path):
    from sncm.training.cli import build_parser, config_from_args

    a = build_parser().parse_args(
        ["--data", "d/expert", "--data", "d/r1", "--out", str(tmp_path), "--init-from", "x/step_0000010.pt"]
    )
    cfg = config_from_args(a)
    assert cfg.data.train_dir == Path("d/expert") and cfg.data.extra_dirs == (Path("d/r1"),)
    assert cfg.init_from == Path("x/step_0000010.pt")
    assert config_from_args(build_parser().parse_args(["--data", "d", "--out", "o"])).data.extra_dirs == ()


def test_every_flag_sets_its_config_field_and_its_help_shows_the_presets_value(tmp_path):
    """sncm-train's parser is a table over TrainConfig's fields (training/cli.py OPTIONS): each
    numeric flag lands in its field, and the default its help shows is the presets' own value."""
    import functools

    from sncm.training.cli import OPTIONS, build_parser, config_from_args, default_text, preset_values

    parser = build_parser()
    helps = {a.option_strings[0]: a.help for a in parser._actions if a.option_strings}
    checked = 0
    for o in OPTIONS:
        assert default_text(o) in helps[o.flag], o.flag
        if o.path is None or o.kwargs.get("type") not in (int, float):
            continue
        given = o.kwargs["type"]("70" if o.kwargs["type"] is int else "0.25")
        assert given not in preset_values(o.path).values(), o.flag  # it must change something
        args = parser.parse_args(
            ["--data", str(tmp_path), "--out", str(tmp_path / "run"), o.flag, str(given)]
        )
        cfg = config_from_args(args)
        assert functools.reduce(getattr, o.path.split("."), cfg) == given, o.flag
        checked += 1
    assert checked >= 15
    default = preset_values("batch_size")
    assert default == {"default": 64, "tiny": 16} and "64 with --config default" in helps["--batch-size"]
