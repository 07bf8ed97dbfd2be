"""The trainer: exact resume, checkpoint contents and failures, config checks, validation metrics."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from sncm.errors import CheckpointError
from sncm.steering import N_BINS
from sncm.training.augment import AugmentConfig
from sncm.training.checkpoint import Checkpoint, list_checkpoints, load_checkpoint, model_from_checkpoint
from sncm.training.cli import build_parser, config_from_args
from sncm.training.config import OptimConfig, TrainConfig
from sncm.training.metrics import read_csv
from sncm.training.priors import save_priors_json
from sncm.training.trainer import train

CKPT_KEYS = {
    "format",
    "version",
    "model",
    "model_config",
    "priors",
    "memory",
    "config",
    "step",
    "optimizer",
    "rng",
    "metrics",
}


def _same_state(a: Checkpoint, b: Checkpoint) -> None:
    assert a.step == b.step
    assert a.model.keys() == b.model.keys()
    for k in a.model:
        assert torch.equal(a.model[k], b.model[k]), k
    for name, t in a.memory["units"].items():
        assert torch.equal(t, b.memory["units"][name]), name
    for pid, st in a.optimizer["state"].items():
        assert torch.equal(st["exp_avg"], b.optimizer["state"][pid]["exp_avg"])


@pytest.mark.slow
def test_resume_equals_one_run(synth_train, tmp_path, make_config):
    """Balanced batches, augmentation, dropout, the matching loss, a worker process: interrupted + resumed == one run, bitwise."""
    extra = dict(steps=6, ckpt_every=3)
    one = make_config(synth_train, tmp_path / "one", **extra)
    one = one.replace(data=dataclasses.replace(one.data, balanced=True, augment=AugmentConfig()))
    full = load_checkpoint(train(one))
    part = one.replace(out_dir=tmp_path / "two", steps=3)
    assert load_checkpoint(train(part)).step == 3
    # the second leg reads through a worker process: the order (and augmentation) must not change
    resumed = load_checkpoint(
        train(part.replace(steps=6, resume=True, data=dataclasses.replace(part.data, num_workers=1)))
    )
    _same_state(full, resumed)
    rows_one, rows_two = read_csv(tmp_path / "one" / "train.csv"), read_csv(tmp_path / "two" / "train.csv")
    assert [r["step"] for r in rows_one] == [2, 4, 6] and [r["step"] for r in rows_two] == [
        2,
        3,
        4,
        6,
    ]  # 3: end of leg 1
    assert [r["loss"] for r in rows_two if r["step"] != 3] == [r["loss"] for r in rows_one]


def test_init_from_over_several_folders_equals_a_resume_over_a_grown_folder(
    synth_train, tmp_path, make_config
):
    """DAgger as an experiment: a fresh run folder started from another run's checkpoint
    (``init_from``) over the folders listed (``extra_dirs``) computes what resuming the first run
    in place over one folder that grew computes, bitwise."""
    first = make_config(synth_train / "town1", tmp_path / "first", steps=3)
    start = train(first)
    grown = make_config(
        synth_train, tmp_path / "grown", steps=3
    )  # the first leg's twin, then resumed in place
    train(grown.replace(data=dataclasses.replace(grown.data, train_dir=synth_train / "town1")))
    in_place = load_checkpoint(train(grown.replace(steps=6, resume=True)))
    data = dataclasses.replace(first.data, extra_dirs=(synth_train / "town2",))
    fresh = first.replace(out_dir=tmp_path / "next", steps=6, init_from=start, data=data)
    continued = load_checkpoint(train(fresh))
    assert continued.step == 6
    _same_state(in_place, continued)
    assert load_checkpoint(start).step == 3  # the run it started from is untouched
    with pytest.raises(CheckpointError, match="batch_size: checkpoint 4, now 8"):
        train(fresh.replace(out_dir=tmp_path / "other", batch_size=8))


@pytest.mark.slow
def test_interrupted_by_signal_then_resumed(synth_train, tmp_path):
    """A real sncm-train process stopped by SIGTERM checkpoints where it is; resuming gives the one-run weights."""
    argv = [
        "--data",
        str(synth_train),
        "--config",
        "tiny",
        "--steps",
        "20",
        "--batch-size",
        "4",
        "--ckpt-every",
        "2",
        "--keep-checkpoints",
        "0",
        "--log-every",
        "2",
        "--val-every",
        "0",
        "--no-progress",
        "--threads",
        "1",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "sncm.training.cli", *argv, "--out", str(tmp_path / "cut")], env=env
    )
    deadline = time.monotonic() + 60
    while not list_checkpoints(tmp_path / "cut") and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 0
    stopped_at = list_checkpoints(tmp_path / "cut")[-1][0]
    assert 2 <= stopped_at < 20  # it really was interrupted
    cfg = config_from_args(build_parser().parse_args([*argv, "--out", str(tmp_path / "cut"), "--resume"]))
    cfg = cfg.replace(ckpt_every=0)  # 40 MB a checkpoint: only the final one from here
    resumed = load_checkpoint(train(cfg))
    full = load_checkpoint(train(cfg.replace(out_dir=tmp_path / "full", resume=False)))
    _same_state(full, resumed)


def test_checkpoint_contract(synth_train, synth_val, tmp_path, make_config):
    path = train(make_config(synth_train, tmp_path / "run", val_dir=synth_val))
    raw = torch.load(path, weights_only=True)  # plain types and tensors only
    assert CKPT_KEYS <= raw.keys() and raw["format"] == "sncm-checkpoint" and raw["step"] == 4
    assert raw["priors"].dtype == torch.float64 and raw["priors"].shape == (4, N_BINS)
    assert torch.allclose(raw["priors"].sum(1), torch.ones(4, dtype=torch.float64))
    assert raw["config"]["loss"]["matching_weight"] == 0.1 and raw["config"]["data"]["train_dir"] == str(
        synth_train
    )
    assert TrainConfig.from_dict(raw["config"]).to_dict() == raw["config"]
    held = sum(t.numel() for t in raw["memory"]["units"].values())
    assert raw["memory"]["capacity"] == 16 and 0 < held <= 4 * 16
    assert set(raw["metrics"]["val"]) >= {"action", "matching", "mse_left", "db_right", "db_expert_straight"}
    ckpt = Checkpoint.from_dict(raw)
    assert ckpt.config == TrainConfig.from_dict(raw["config"]) and ckpt.memory_capacity == 16
    assert ckpt.to_dict().keys() >= CKPT_KEYS - {"format", "version"}
    model = model_from_checkpoint(ckpt)
    out = model(torch.zeros(2, 88, 200, 3, dtype=torch.uint8), torch.ones(2, 1), torch.tensor([1, 2]))
    assert out.shape == (2, 3) and (out[:, 1:] >= 0).all()
    rows = read_csv(tmp_path / "run" / "val.csv")
    assert rows[-1]["step"] == 4 and np.isfinite(rows[-1]["mse_follow_lane"]) and rows[-1]["db_left"] >= 0


def test_truncated_checkpoint_is_a_clear_error(synth_train, tmp_path, make_config):
    path = train(make_config(synth_train, tmp_path / "run"))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated") as err:
        load_checkpoint(path)
    assert str(path) in str(err.value)
    with pytest.raises(CheckpointError, match="truncated"):  # resume reads the newest one
        train(make_config(synth_train, tmp_path / "run", steps=6, resume=True))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt")


def test_resume_refuses_changed_settings_and_fresh_run_refuses_old_folder(synth_train, tmp_path, make_config):
    cfg = make_config(synth_train, tmp_path / "run", steps=2)
    train(cfg)
    with pytest.raises(CheckpointError, match="batch_size: checkpoint 4, now 8"):
        train(cfg.replace(steps=4, batch_size=8, resume=True))
    with pytest.raises(CheckpointError, match="already holds checkpoints"):
        train(cfg)
    with pytest.raises(CheckpointError, match="beyond the requested 1 steps"):
        train(cfg.replace(steps=1, resume=True))
    with pytest.raises(CheckpointError, match="no checkpoints"):
        train(cfg.replace(out_dir=tmp_path / "empty", resume=True))


def test_priors_from_file_travel_in_the_checkpoint(synth_train, tmp_path, make_config):
    priors = np.random.default_rng(0).random((4, N_BINS)) + 0.01
    priors /= priors.sum(1, keepdims=True)
    save_priors_json(priors, tmp_path / "p.json")
    ckpt = load_checkpoint(
        train(make_config(synth_train, tmp_path / "run", steps=2, priors_file=tmp_path / "p.json"))
    )
    assert np.allclose(ckpt.priors.numpy(), priors)


def test_config_validation_and_lr_decay():
    with pytest.raises(ValueError, match="TrainConfig.steps"):
        TrainConfig(data=None, out_dir="x", steps=0)
    with pytest.raises(ValueError, match="lr_decay_factor"):
        OptimConfig(lr_decay_factor=0)
    opt = OptimConfig(lr=1e-4, lr_decay_every=10)
    assert [opt.lr_at(s) for s in (0, 9, 10, 25)] == pytest.approx([1e-4, 1e-4, 5e-5, 2.5e-5])


def test_keep_steps_are_checkpointed_off_the_grid_and_never_pruned(synth_train, tmp_path, make_config):
    cfg = make_config(synth_train, tmp_path / "run", steps=5, keep_checkpoints=1, keep_steps=(3, 2))
    assert cfg.keep_steps == (2, 3)  # sorted, as the checkpoint stores them
    train(cfg)
    assert [k for k, _ in list_checkpoints(tmp_path / "run")] == [2, 3, 5]  # 5: the newest, kept by N=1
    args = build_parser().parse_args(["--data", "d", "--val", "v", "--out", "o", "--keep-steps", "1800,3600"])
    assert config_from_args(args).keep_steps == (1800, 3600)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--data", "d", "--out", "o", "--keep-steps", "0,5"])
    with pytest.raises(ValueError, match="keep_steps"):
        cfg.replace(keep_steps=(0,))
