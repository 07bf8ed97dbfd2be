"""``sncm-sim`` end to end: collect with several processes, show writes pictures, towns lists."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from PIL import Image

from sncm import cil
from sncm.simulator.cli import main


def test_collect_writes_cil_files_with_two_workers(tmp_path, capsys):
    rc = main(
        [
            "collect",
            "--town",
            "town02",
            "--weathers",
            "1,3",
            "--episodes",
            "2",
            "--out",
            str(tmp_path),
            "--workers",
            "2",
            "--max-frames",
            "120",
            "--min-route-length",
            "60",
            "--vehicles",
            "3",
            "--pedestrians",
            "5",
            "--no-progress",
        ]
    )
    assert rc == 0
    files = sorted(tmp_path.glob("data_*.h5"))
    assert files and "wrote" in capsys.readouterr().out
    with h5py.File(files[0]) as f:
        assert f[cil.RGB_KEY].shape[1:] == (88, 200, 3)
        assert np.all(f[cil.TARGETS_KEY][:, cil.CAMERA] == 1.0)


@pytest.mark.slow
def test_show_writes_strip_map_and_gif(tmp_path, capsys):
    rc = main(
        [
            "show",
            "--town",
            "town01",
            "--weather",
            "8",
            "--seed",
            "1",
            "--steps",
            "60",
            "--task",
            "one_turn",
            "--every",
            "6",
            "--gif",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    pngs = sorted(tmp_path.glob("*.png"))
    assert {p.name for p in pngs} == {"town01_w8_s1_frames.png", "town01_w8_s1_map.png"}
    for p in pngs:
        with Image.open(p) as im:
            assert im.size[0] > 400 and im.size[1] > 200
    with Image.open(tmp_path / "town01_w8_s1.gif") as gif:
        assert gif.n_frames == 60 and gif.size == (600, 264)
    assert "60 steps" in out


def test_towns_lists_towns_and_weathers(capsys):
    assert main(["towns"]) == 0
    out = capsys.readouterr().out
    assert "town01" in out and "town02" in out and "Soft Rain Sunset" in out


def test_bad_arguments_give_a_clear_error(tmp_path, capsys):
    assert (
        main(["collect", "--town", "town09", "--episodes", "1", "--out", str(tmp_path), "--no-progress"]) == 2
    )
    assert "town09" in capsys.readouterr().err
    assert main(["collect", "--weathers", "1,99", "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert "unknown weather" in capsys.readouterr().err
