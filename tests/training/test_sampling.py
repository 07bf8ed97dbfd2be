"""The data order is a function of (seed, step, rank): reproducible, epoch-complete, shardable."""

from __future__ import annotations

import numpy as np
import pytest

from sncm.training.sampling import StepBatchSampler


def test_same_seed_same_batches_any_start():
    a = StepBatchSampler(50, 8, seed=3, stop_step=20)
    b = StepBatchSampler(50, 8, seed=3, start_step=7, stop_step=20)
    assert list(a)[7:] == list(b) and len(b) == 13
    assert list(a) != list(StepBatchSampler(50, 8, seed=4, stop_step=20))


def test_every_frame_once_per_epoch():
    s = StepBatchSampler(40, 8, seed=0, stop_step=10)  # 2 epochs of 5 steps
    idx = np.concatenate([s.indices(k) for k in range(10)])
    assert sorted(idx[:40]) == list(range(40)) and sorted(idx[40:]) == list(range(40))
    assert not np.array_equal(idx[:40], idx[40:])  # a fresh permutation each epoch
    odd = StepBatchSampler(7, 3, seed=0, stop_step=7)  # batches straddle epoch ends
    flat = np.concatenate([odd.indices(k) for k in range(7)])
    assert all(sorted(flat[e * 7 : (e + 1) * 7]) == list(range(7)) for e in range(3))


def test_ranks_share_out_the_global_batch():
    one = StepBatchSampler(100, 8, seed=1, stop_step=5)
    ranks = [StepBatchSampler(100, 4, seed=1, stop_step=5, rank=r, world_size=2) for r in range(2)]
    for step in range(5):
        assert np.concatenate([r.indices(step) for r in ranks]).tolist() == one.indices(step).tolist()
    keys0, keys1 = ranks[0].keys(0), ranks[1].keys(0)
    assert len({k[1] for k in keys0 + keys1}) == 8  # augmentation seeds differ per rank and position


def test_balanced_batches_have_equal_counts_per_command():
    commands = np.array([0] * 70 + [1] * 10 + [2] * 15 + [3] * 5)  # unbalanced, as real data
    s = StepBatchSampler(100, 8, seed=0, stop_step=30, balanced=True, commands=commands)
    for step in range(30):
        assert np.bincount(commands[s.indices(step)], minlength=4).tolist() == [2, 2, 2, 2]
    seen = np.concatenate([s.indices(k) for k in range(5)])
    rare = seen[commands[seen] == 3]  # 10 picks of a 5-frame command: two of its epochs
    assert sorted(rare[:5]) == sorted(rare[5:]) == list(range(95, 100))


def test_balanced_spreads_quota_when_a_command_is_absent():
    commands = np.array([0] * 10 + [1] * 10 + [3] * 10)
    s = StepBatchSampler(30, 8, seed=0, stop_step=2, balanced=True, commands=commands)
    assert np.bincount(commands[s.indices(0)], minlength=4).tolist() == [3, 3, 0, 2]


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="rank"):
        StepBatchSampler(10, 2, seed=0, stop_step=1, rank=2, world_size=2)
    with pytest.raises(ValueError, match="command of every frame"):
        StepBatchSampler(10, 2, seed=0, stop_step=1, balanced=True)
