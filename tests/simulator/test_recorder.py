"""Recorded files are the CIL format and read back through the training reader with the right values."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from sncm import cil
from sncm.commands import from_cil_code
from sncm.simulator.collect import CollectConfig, collect, run_episode
from sncm.simulator.expert import NoiseConfig

CFG = CollectConfig(
    town="town02",
    weathers=(1, 14),
    episodes=2,
    seed=3,
    n_vehicles=5,
    n_pedestrians=10,
    noise=NoiseConfig(rate=0.5),
    min_route_length=80.0,
    max_frames=260,
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("cil")
    return out, collect(CFG, out, progress=False)


def test_files_hold_200_frames_except_the_last(recorded):
    out, summary = recorded
    sizes = []
    for path in summary.files:
        with h5py.File(path) as f:
            assert f[cil.RGB_KEY].dtype == np.uint8 and f[cil.TARGETS_KEY].dtype == np.float32
            assert f[cil.RGB_KEY].shape[1:] == (88, 200, 3) and f[cil.TARGETS_KEY].shape[1] == cil.N_TARGETS
            sizes.append(len(f[cil.RGB_KEY]))
    assert sizes[:-1] == [cil.FRAMES_PER_FILE] * (len(sizes) - 1) and 0 < sizes[-1] <= cil.FRAMES_PER_FILE
    assert sum(sizes) == summary.frames
    assert [p.name for p in summary.files] == [cil.file_name(i) for i in range(len(sizes))]


def test_training_reader_reads_the_right_values(recorded):
    from sncm.training.data import CILDataset

    out, summary = recorded
    ds = CILDataset(out)
    assert len(ds) == summary.frames
    targets = np.concatenate([h5py.File(p)[cil.TARGETS_KEY][:] for p in summary.files])
    frames = np.concatenate([h5py.File(p)[cil.RGB_KEY][:] for p in summary.files])
    for i in (0, 57, 203, summary.frames - 1):
        item = ds[i]
        assert np.array_equal(item["image"].numpy(), frames[i])
        assert item["speed"].item() == pytest.approx(targets[i, cil.SPEED_KMH] / 3.6, abs=1e-5)
        assert int(item["command"]) == int(from_cil_code(targets[i, cil.COMMAND]))
        assert item["action"].numpy() == pytest.approx(targets[i, [cil.STEER, cil.GAS, cil.BRAKE]])
    counts = ds.summary()
    assert counts["noise_frames"] == int(targets[:, cil.NOISE_FLAG].sum()) > 0


def test_columns_match_what_the_simulator_did():
    ep = run_episode(CFG, 0)  # the same episode collect() records first
    t = ep.targets
    noisy = t[:, cil.NOISE_FLAG] == 1
    assert noisy.any() and not noisy.all()
    # without noise the applied action is the expert's; with noise the steer differs (bar where a
    # triangular pulse starts at zero)
    assert np.array_equal(t[~noisy][:, list(cil.NOISY_ACTION)], t[~noisy][:, list(cil.EXPERT_ACTION)])
    assert np.mean(t[noisy, cil.STEER_NOISE] != t[noisy, cil.STEER]) > 0.8
    assert np.array_equal(t[:, [cil.GAS_NOISE, cil.BRAKE_NOISE]], t[:, [cil.GAS, cil.BRAKE]])
    # speed [km/h] agrees with the distance between recorded positions at 10 Hz
    step = np.linalg.norm(np.diff(t[:, [cil.POSITION_X, cil.POSITION_Y]], axis=0), axis=1)  # [m] per 0.1 s
    mean_speed = (t[:-1, cil.SPEED_KMH] + t[1:, cil.SPEED_KMH]) / 2
    assert np.allclose(step * 36.0, mean_speed, atol=0.05)
    # the orientation is the unit forward vector and the times are 100 ms apart
    assert np.allclose(np.hypot(t[:, cil.ORIENT_X], t[:, cil.ORIENT_Y]), 1.0, atol=1e-6)
    assert np.allclose(np.diff(t[:, cil.GAME_TIME]), 100.0, atol=1e-3)
    assert set(np.unique(t[:, cil.COMMAND])) <= {2.0, 3.0, 4.0, 5.0} and 2.0 in t[:, cil.COMMAND]
    assert np.all(t[:, cil.CAMERA] == 1.0) and np.all(t[:, [cil.HAND_BRAKE, cil.REVERSE]] == 0)
    assert np.all((t[:, cil.OPPOSITE_LANE] >= 0) & (t[:, cil.SIDEWALK] <= 1))
    assert ep.weather == 1 and ep.rgb.shape == (len(t), 88, 200, 3)


def test_collect_is_the_same_with_more_workers(recorded, tmp_path):
    out, summary = recorded
    again = collect(CollectConfig(**{**CFG.__dict__, "workers": 2}), tmp_path, progress=False)
    assert [p.name for p in again.files] == [p.name for p in summary.files]
    for a, b in zip(summary.files, again.files, strict=True):
        with h5py.File(a) as fa, h5py.File(b) as fb:
            assert np.array_equal(fa[cil.RGB_KEY][:], fb[cil.RGB_KEY][:])
            assert np.array_equal(fa[cil.TARGETS_KEY][:], fb[cil.TARGETS_KEY][:])
