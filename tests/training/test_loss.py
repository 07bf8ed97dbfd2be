"""SNCM loss parts: memory units, soft histogram, Bhattacharyya twin, matching gradient, action MSE."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sncm import steering
from sncm.commands import Command
from sncm.steering import BIN_CENTERS, N_BINS
from sncm.training.loss import (
    LossConfig,
    MemoryBank,
    MemoryUnit,
    SNCMLoss,
    action_loss,
    bhattacharyya_distance,
    smooth_distribution,
    soft_histogram,
)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_memory_unit_is_a_fifo():
    u = MemoryUnit(5)
    u.push(torch.tensor([1.0, 2.0, 3.0]))
    u.push(torch.tensor([4.0, 5.0, 6.0, 7.0]))
    assert u.values.tolist() == [3.0, 4.0, 5.0, 6.0, 7.0]  # oldest dropped first
    u.push(torch.arange(10.0, 18.0))
    assert u.values.tolist() == [13.0, 14.0, 15.0, 16.0, 17.0] and len(u) == 5
    s = u.sample(3, _gen())
    assert len(set(s.tolist())) == 3 and set(s.tolist()) <= set(u.values.tolist())  # without replacement
    assert sorted(u.sample(9, _gen()).tolist()) == u.values.tolist()
    assert MemoryUnit(3).sample(4, _gen()).numel() == 0
    with pytest.raises(ValueError):
        MemoryUnit(0)


def test_memory_bank_files_by_command_and_round_trips():
    bank = MemoryBank(capacity=3)
    bank.push(torch.tensor([0.1, -0.5, 0.4, -0.6, 0.0, -0.7]), torch.tensor([0, 1, 2, 1, 3, 1]))
    bank.push(torch.tensor([-0.8]), torch.tensor([1]))
    assert bank[Command.LEFT].values.tolist() == pytest.approx([-0.6, -0.7, -0.8])
    assert bank[Command.RIGHT].values.tolist() == pytest.approx([0.4])
    other = MemoryBank(capacity=99)
    other.load_state_dict(bank.state_dict())
    assert other.capacity == 3 and all(
        torch.equal(a.values, b.values) for a, b in zip(bank.units, other.units, strict=True)
    )


def test_soft_histogram_approaches_hard_histogram():
    x = torch.rand(500, generator=_gen(1), dtype=torch.float64) * 2 - 1
    hard = steering.histogram(x.numpy())
    errors = [
        float((soft_histogram(x, h) / 500 - torch.from_numpy(hard)).abs().sum())
        for h in (0.05, 0.01, 0.003, 1e-3, 1e-4)
    ]
    assert all(a > b for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[0] > 0.3 and errors[-1] < 0.02
    # values well inside their bins: exactly the hard histogram once the kernel is narrow
    inside = torch.from_numpy(
        BIN_CENTERS[[3, 3, 50, 199, 120]] + np.array([0.001, -0.002, 0.0, 0.003, -0.001])
    )
    assert torch.allclose(
        soft_histogram(inside, 1e-4), torch.from_numpy(steering.histogram(inside.numpy(), normalise=False))
    )


def test_soft_histogram_mass_and_gradient():
    x = torch.tensor([-0.999, -0.2, 0.0, 0.5, 0.999], requires_grad=True)
    h = soft_histogram(x, 0.02)
    assert h.shape == (N_BINS,) and float(h.detach().sum()) == pytest.approx(
        5.0
    )  # no mass lost at the range ends
    (h * torch.linspace(0, 1, N_BINS, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(x.grad).all() and (x.grad[1:4] > 0).all()  # mass moves right as x grows


def test_bhattacharyya_matches_numpy_twin():
    rng = np.random.default_rng(0)
    p, q = rng.random((3, N_BINS)), rng.random((3, N_BINS))
    p, q = p / p.sum(1, keepdims=True), q / q.sum(1, keepdims=True)
    q[2] = 0.0
    q[2, 0] = 1.0
    p[2] = 0.0
    p[2, -1] = 1.0  # disjoint: the floor
    got = bhattacharyya_distance(torch.from_numpy(p), torch.from_numpy(q)).numpy()
    assert got == pytest.approx(steering.bhattacharyya_distance(p, q), abs=1e-9)
    assert got[2] == pytest.approx(-math.log(steering.BC_FLOOR))


def test_smoothed_distribution_is_soft_histogram_at_centres():
    counts = np.zeros(N_BINS)
    counts[[10, 100, 101, 150]] = [1, 3, 2, 4]
    values = torch.from_numpy(np.repeat(BIN_CENTERS, counts.astype(int)))
    smooth = smooth_distribution(torch.from_numpy(counts / counts.sum()), 0.03)
    assert torch.allclose(smooth, soft_histogram(values, 0.03) / 10) and float(smooth.sum()) == pytest.approx(
        1.0
    )


def _priors_with_counts(counts_by_command: list[np.ndarray]) -> torch.Tensor:
    return torch.from_numpy(np.stack([c / c.sum() for c in counts_by_command]))


def test_matching_is_zero_for_identical_distributions():
    rng = np.random.default_rng(0)
    counts = [
        np.bincount(rng.integers(40 + 40 * c, 60 + 40 * c, 30), minlength=N_BINS).astype(float)
        for c in range(4)
    ]
    loss = SNCMLoss(LossConfig(memory_sample_size=0, bandwidth=0.02), _priors_with_counts(counts))
    steer = np.concatenate([np.repeat(BIN_CENTERS, c.astype(int)) for c in counts])  # the priors' own values
    command = np.concatenate([np.full(int(c.sum()), i) for i, c in enumerate(counts)])
    pred = torch.zeros(len(steer), 3, dtype=torch.float64)
    pred[:, 0] = torch.from_numpy(steer)
    value, per_command = loss.matching(pred[:, 0], torch.from_numpy(command), _gen())
    assert float(value) == pytest.approx(0.0, abs=1e-9) and torch.allclose(
        per_command, torch.zeros(4, dtype=torch.float64), atol=1e-9
    )
    shifted, _ = loss.matching(pred[:, 0] + 0.1, torch.from_numpy(command), _gen())
    assert float(shifted) > 0.3


def test_matching_gradient_moves_outputs_toward_the_prior():
    """Free parameters through tanh, trained on the matching term alone, end up following the prior.

    They start 0.2 (2.5 prior std) away: the kernel reaches that far (training/README.md "Kernel").
    """
    prior_values = np.random.default_rng(0).normal(-0.1, 0.08, 5000)
    priors = torch.from_numpy(np.stack([steering.smoothed_prior(prior_values)] * 4))
    loss = SNCMLoss(LossConfig(memory_capacity=256, memory_sample_size=64), priors)
    theta = torch.full((64,), 0.1).add_(torch.randn(64, generator=_gen(2)) * 0.03).requires_grad_()
    command = torch.full((64,), int(Command.LEFT))
    opt = torch.optim.Adam([theta], lr=0.005)
    start = float(loss.matching(torch.tanh(theta).detach(), command, _gen())[0])
    for step in range(150):
        value, per_command = loss.matching(torch.tanh(theta), command, _gen(step))
        opt.zero_grad()
        value.backward()
        opt.step()
    steer = torch.tanh(theta).detach().numpy()
    q25, q50, q75 = np.percentile(steer, [25, 50, 75])
    assert start > 1.0 and float(value.detach()) < 0.1 * start
    assert abs(q50 - (-0.1)) < 0.02 and 0.07 < q75 - q25 < 0.15  # the prior's median and IQR (0.108)
    before = steering.bhattacharyya_distance(priors[1].numpy(), steering.histogram(np.full(64, 0.1)))
    assert steering.bhattacharyya_distance(priors[1].numpy(), steering.histogram(steer)) < 0.5 * before
    assert math.isnan(float(per_command[0])) and not math.isnan(float(per_command[1]))


def test_absent_commands_are_left_out_and_memory_fills_after():
    priors = torch.from_numpy(
        np.stack([steering.smoothed_prior(np.random.default_rng(c).normal(0, 0.2, 500)) for c in range(4)])
    )
    loss = SNCMLoss(LossConfig(memory_sample_size=16), priors)
    steer, command = torch.tensor([0.1, -0.3, 0.2]), torch.tensor([2, 2, 2])
    value, per_command = loss.matching(steer, command, _gen())
    assert torch.isnan(per_command[[0, 1, 3]]).all() and float(value) == pytest.approx(float(per_command[2]))
    assert loss.memory[2].values.tolist() == pytest.approx([0.1, -0.3, 0.2]) and len(loss.memory[0]) == 0


def test_action_loss_weights_and_total():
    pred = torch.zeros(2, 3)
    assert float(action_loss(pred, torch.ones(2, 3))) == pytest.approx(1.0)  # 0.5 + 0.45 + 0.05
    assert float(action_loss(pred, torch.tensor([[1.0, 0, 0], [0, 0, 1.0]]))) == pytest.approx(
        (0.5 + 0.05) / 2
    )
    priors = torch.full((4, N_BINS), 1.0 / N_BINS, dtype=torch.float64)
    target = torch.tensor([[0.3, 0.5, 0.0], [-0.2, 0.5, 0.0]])
    for w in (0.0, 0.5):
        x = torch.tensor([[0.1, 0.4, 0.1], [0.0, 0.6, 0.0]], requires_grad=True)
        out = SNCMLoss(LossConfig(matching_weight=w), priors)(x, target, torch.tensor([0, 1]), _gen())
        assert float(out.total.detach()) == pytest.approx(
            float(out.action) + w * float(out.matching), rel=1e-6
        )
        out.total.backward()
        assert (x.grad[:, 1:] != 0).any() and (float(out.matching) > 0)


def test_loss_config_validation_names_the_field():
    for field, bad in [
        ("matching_weight", -1.0),
        ("memory_capacity", 0),
        ("bandwidth", 0.0),
        ("action_weights", (1, 2)),
    ]:
        with pytest.raises(ValueError, match=field):
            LossConfig(**{field: bad})
