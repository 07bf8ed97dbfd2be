"""The CIL reader against small hand-built HDF5 files with known values, quirks included."""

from __future__ import annotations

import pickle

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from sncm import cil
from sncm.commands import Command
from sncm.errors import DatasetError
from sncm.frame import FRAME_SHAPE
from sncm.training.augment import AugmentConfig, augment
from sncm.training.data import ACTION, COMMAND, IMAGE, SPEED, CILDataset
from sncm.training.reader import CILIndex, read_steer_by_command

# Per row: speed km/h, CIL command, steer/gas/brake (clean), steer/gas/brake (noise), noise flag
ROWS = [
    (-3.6, 2.0, -0.10, 0.50, 0.00, 0.70, 0.10, 0.90, 0.0),  # negative speed -> 0 m/s
    (36.0, 3.0, -0.40, 0.40, 0.00, -0.40, 0.40, 0.00, 0.0),  # 10 m/s, left
    (120.0, 4.0, 0.35, 0.20, 0.10, 0.35, 0.20, 0.10, 0.0),  # > 90 km/h -> 25 m/s, right
    (18.0, 5.0, 0.02, 0.60, 0.00, 0.30, 0.60, 0.00, 1.0),  # noise injected: label stays the clean one
    (7.2, 0.0, 0.05, 0.30, 0.00, 0.05, 0.30, 0.00, 0.0),  # REACH_GOAL -> follow_lane
]
SPEEDS_MS = [0.0, 10.0, 25.0, 5.0, 2.0]
COMMANDS = [0, 1, 2, 3, 0]


def _targets(rows) -> np.ndarray:
    t = np.zeros((len(rows), cil.N_TARGETS), dtype=np.float32)
    for i, (kmh, cmd, s, g, b, sn, gn, bn, noise) in enumerate(rows):
        t[i, cil.SPEED_KMH], t[i, cil.COMMAND], t[i, cil.NOISE_FLAG] = kmh, cmd, noise
        t[i, [cil.STEER, cil.GAS, cil.BRAKE]] = s, g, b
        t[i, [cil.STEER_NOISE, cil.GAS_NOISE, cil.BRAKE_NOISE]] = sn, gn, bn
    return t


def _frames(n: int, base: int) -> np.ndarray:
    """Frame i is filled with the value base + i, so a read can be traced to its row."""
    return np.stack([np.full(FRAME_SHAPE, base + i, dtype=np.uint8) for i in range(n)])


@pytest.fixture
def handmade(tmp_path):
    """Two files in nested folders: 5 rows of ROWS, then 3 rows (first three of ROWS)."""
    cil.write_cil_file(tmp_path / "a" / "data_00000.h5", _frames(5, 10), _targets(ROWS), allow_short=True)
    cil.write_cil_file(
        tmp_path / "b" / "deep" / "data_00001.h5", _frames(3, 100), _targets(ROWS[:3]), allow_short=True
    )
    (tmp_path / "a" / "notes.txt").write_text("not a CIL file, ignored")
    return tmp_path


def test_reads_known_values_with_quirks(handmade):
    ds = CILDataset(handmade)
    assert len(ds) == 8 and [p.name for p in ds.files] == ["data_00000.h5", "data_00001.h5"]
    for i in range(5):
        s = ds[i]
        assert s[IMAGE].dtype == torch.uint8 and tuple(s[IMAGE].shape) == FRAME_SHAPE
        assert int(s[IMAGE][0, 0, 0]) == 10 + i and int(s[IMAGE].min()) == int(s[IMAGE].max())
        assert s[SPEED].dtype == torch.float32 and s[SPEED].shape == (1,)
        assert float(s[SPEED]) == pytest.approx(SPEEDS_MS[i], abs=1e-5)
        assert int(s[COMMAND]) == COMMANDS[i]
        assert s[ACTION].tolist() == pytest.approx(list(ROWS[i][2:5]))  # clean columns 0-2, not 5-7
    assert int(ds[6][IMAGE][0, 0, 0]) == 101 and int(ds[7][COMMAND]) == int(Command.RIGHT)


def test_summary_counts_quirks(handmade):
    s = CILDataset(handmade).summary()
    assert s["frames"] == 8 and s["files"] == 2 and s["skipped_files"] == 0
    assert s["clamped_speeds"] == 4  # two negative, two above 90 km/h
    assert s["reach_goal_commands"] == 1 and s["noise_frames"] == 1  # noise frame kept, counted
    assert (s["frames_follow_lane"], s["frames_left"], s["frames_right"], s["frames_straight"]) == (
        3,
        2,
        2,
        1,
    )


def test_steer_by_command_reads_targets_only(handmade):
    steer = read_steer_by_command(handmade)
    assert sorted(steer[Command.FOLLOW_LANE].tolist()) == pytest.approx([-0.10, -0.10, 0.05])
    assert steer[Command.STRAIGHT].tolist() == pytest.approx([0.02])
    assert steer[Command.RIGHT].tolist() == pytest.approx([0.35, 0.35])


def test_worker_processes_read_the_same(handmade):
    ds = CILDataset(handmade)
    ds[0]  # opens a handle in this process: workers must not inherit it
    assert pickle.loads(pickle.dumps(ds.index))._handles == {}
    loader = DataLoader(ds, batch_size=4, num_workers=2)
    batches = list(loader)
    image = torch.cat([b[IMAGE] for b in batches])
    assert image.shape == (8, *FRAME_SHAPE) and image[:, 0, 0, 0].tolist() == [
        10,
        11,
        12,
        13,
        14,
        100,
        101,
        102,
    ]
    assert torch.cat([b[COMMAND] for b in batches]).tolist() == COMMANDS + COMMANDS[:3]


def test_handle_cache_is_bounded(handmade):
    index = CILIndex(handmade, max_open_files=1)
    for i in (0, 6, 1):
        index.read(i)
        assert len(index._handles) == 1


def _write_bad(path, rgb_shape=(4, *FRAME_SHAPE), targets_shape=(4, cil.N_TARGETS), keys=("rgb", "targets")):
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        if "rgb" in keys:
            f.create_dataset("rgb", data=np.zeros(rgb_shape, dtype=np.uint8))
        if "targets" in keys:
            f.create_dataset("targets", data=np.zeros(targets_shape, dtype=np.float32))


@pytest.mark.parametrize(
    "kind, message",
    [
        ("corrupt", "cannot read as HDF5"),
        ("truncated", "cannot read as HDF5"),
        ("narrow_rgb", "rgb must be"),
        ("short_targets", "targets must be"),
        ("no_targets", "missing dataset 'targets'"),
    ],
)
def test_bad_file_named_or_skipped(handmade, kind, message):
    bad = handmade / "c" / "data_00002.h5"
    if kind == "corrupt":
        bad.parent.mkdir()
        bad.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(range(256)) * 8)
    elif kind == "truncated":
        cil.write_cil_file(bad, _frames(5, 0), _targets(ROWS), allow_short=True)
        bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])
    elif kind == "narrow_rgb":
        _write_bad(bad, rgb_shape=(4, 88, 100, 3))
    elif kind == "short_targets":
        _write_bad(bad, targets_shape=(4, 27))
    else:
        _write_bad(bad, keys=("rgb",))
    with pytest.raises(DatasetError) as err:
        CILDataset(handmade)
    assert str(bad) in str(err.value) and message in str(err.value)
    ds = CILDataset(handmade, skip_bad_files=True)
    assert len(ds) == 8 and [b.path for b in ds.skipped] == [bad] and message in ds.skipped[0].reason
    assert ds.summary()["skipped_files"] == 1


def test_unknown_command_names_file_and_row(tmp_path):
    rows = list(ROWS)
    rows[2] = (10.0, 7.0, 0, 0, 0, 0, 0, 0, 0)
    path = cil.write_cil_file(tmp_path / "data_00000.h5", _frames(5, 0), _targets(rows), allow_short=True)
    ds = CILDataset(tmp_path)
    with pytest.raises(DatasetError, match=r"data_00000\.h5\[2\].*unknown CIL command code 7"):
        ds[2]
    with pytest.raises(DatasetError, match="row 2: unknown CIL command code 7") as err:
        ds.targets()
    assert str(path) in str(err.value)


def test_empty_or_missing_folder(tmp_path):
    with pytest.raises(DatasetError, match="no data_\\*.h5 files"):
        CILDataset(tmp_path)
    with pytest.raises(DatasetError, match="no such file"):
        CILDataset(tmp_path / "nope")


def test_augmentation_is_seeded_and_keeps_labels(handmade):
    plain = CILDataset(handmade)
    aug = CILDataset(handmade, augment=AugmentConfig(p_brightness=1, p_contrast=1, p_noise=1, p_dropout=1))
    a1, a2, b = aug[(1, 123)], aug[(1, 123)], aug[(1, 124)]
    assert torch.equal(a1[IMAGE], a2[IMAGE]) and not torch.equal(a1[IMAGE], b[IMAGE])
    assert not torch.equal(a1[IMAGE], plain[1][IMAGE]) and a1[IMAGE].dtype == torch.uint8
    assert torch.equal(a1[ACTION], plain[1][ACTION]) and torch.equal(a1[SPEED], plain[1][SPEED])


def test_each_augmentation_changes_a_frame():
    rng = np.random.default_rng(0)
    frame = np.random.default_rng(1).integers(60, 200, FRAME_SHAPE).astype(np.uint8)
    off = {
        k: 0.0 for k in ("p_brightness", "p_contrast", "p_blur", "p_noise", "p_dropout", "p_coarse_dropout")
    }
    for op in off:
        out = augment(frame, rng, AugmentConfig(**{**off, op: 1.0}))
        assert out.shape == FRAME_SHAPE and out.dtype == np.uint8 and not np.array_equal(out, frame), op
    assert np.array_equal(augment(frame, rng, AugmentConfig(**off)), frame)
    with pytest.raises(ValueError, match="p_noise"):
        AugmentConfig(p_noise=1.5)
