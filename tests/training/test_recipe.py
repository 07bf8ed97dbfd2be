"""The training recipe: CIL's dropout pattern, the default preset, the dropout-free matching pass,
the speed head, bf16 autocast, best.pt and the time budget."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from sncm.commands import N_COMMANDS
from sncm.steering import N_BINS
from sncm.training.checkpoint import (
    best_checkpoint_path,
    best_or_latest,
    load_checkpoint,
    model_from_checkpoint,
)
from sncm.training.cli import build_parser, config_from_args
from sncm.training.config import CIL_LR_DECAY_EVERY, DataConfig, preset
from sncm.training.loss import LossConfig, SNCMLoss
from sncm.training.metrics import read_csv
from sncm.training.model import ModelConfig, SNCMPolicy
from sncm.training.trainer import cpu_has_bf16, resolve_precision, train, train_step


def _drop_ps(module: nn.Module) -> list[float]:
    return [m.p for m in module.modules() if isinstance(m, nn.Dropout)]


def _batch(n: int = 16, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "image": torch.randint(0, 256, (n, 88, 200, 3), dtype=torch.uint8, generator=g),
        "speed": torch.rand(n, 1, generator=g) * 10,
        "command": torch.arange(n) % N_COMMANDS,
        "action": torch.rand(n, 3, generator=g) * torch.tensor([2.0, 1.0, 1.0])
        - torch.tensor([1.0, 0.0, 0.0]),
    }


def _uniform_priors() -> torch.Tensor:
    return torch.full((N_COMMANDS, N_BINS), 1.0 / N_BINS, dtype=torch.float64)


def test_default_dropout_is_cils_released_network():
    m = SNCMPolicy(ModelConfig())
    assert _drop_ps(m.perception.backbone) == []  # no dropout in the convs
    assert _drop_ps(m.perception.image_fc) == [0.3, 0.3]
    assert _drop_ps(m.perception.speed_fc) == [0.5, 0.5]
    assert _drop_ps(m.perception.join) == [0.5]
    for b in m.branches:
        assert _drop_ps(b) == [0.5, 0.0]  # none right before the output layer
        assert isinstance(b.body[-1][-1], nn.Dropout) and b.body[-1][-1].p == 0.0
    assert m.speed_head is None


def test_dropout_configurable_and_legacy_checkpoints_read():
    cfg = ModelConfig(dropout_image_fc=0.1, dropout_branch=(0.2, 0.3), dropout_conv=0.05)
    m = SNCMPolicy(cfg)
    assert _drop_ps(m.perception.backbone) == [0.05] * 4
    assert _drop_ps(m.branches[0]) == [0.2, 0.3]
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    legacy = ModelConfig.from_dict({"feature_dim": 64, "dropout": 0.5, "batch_norm": True})
    assert (
        legacy.dropout_branch == (0.5, 0.5) and legacy.dropout_image_fc == 0.5 and legacy.dropout_conv == 0.0
    )
    with pytest.raises(ValueError, match="dropout_join"):
        ModelConfig(dropout_join=1.0)


def test_default_preset_is_seed_plus_cil_recipe(tmp_path):
    cfg = preset("default", data=DataConfig(train_dir=tmp_path), out_dir=tmp_path / "run")
    assert (cfg.batch_size, cfg.optim.lr, cfg.loss.memory_capacity) == (64, 1e-4, 1000)  # the seed's
    assert cfg.data.balanced and cfg.data.augment is not None  # CIL's
    assert cfg.optim.lr_decay_every == CIL_LR_DECAY_EVERY and cfg.optim.lr_at(CIL_LR_DECAY_EVERY) == 5e-5
    assert cfg.precision == "auto" and cfg.loss.matching_pass == "clean" and cfg.model.speed_head
    # the CLI can switch the recipe's parts off again
    args = build_parser().parse_args(
        [
            "--data",
            str(tmp_path),
            "--out",
            str(tmp_path / "r"),
            "--no-balanced",
            "--no-augment",
            "--no-speed-head",
            "--dropout",
            "0,0,0,0.5,0",
            "--precision",
            "fp32",
        ]
    )
    c = config_from_args(args)
    assert not c.data.balanced and c.data.augment is None and not c.model.speed_head and c.precision == "fp32"
    assert c.model.dropout_image_fc == 0.0 and c.model.dropout_branch == (0.5, 0.0)


def test_clean_pass_is_the_eval_policy_and_carries_the_matching_gradient():
    torch.manual_seed(0)
    model = SNCMPolicy(
        ModelConfig(feature_dim=64, batch_norm=False)
    )  # no BN: train/eval differ by dropout alone
    batch = _batch()
    model.train()
    out = model(batch["image"], batch["speed"], batch["command"], clean=True)
    with torch.no_grad():
        ref = model.eval()(batch["image"], batch["speed"], batch["command"])
    model.train()
    assert torch.allclose(out.clean, ref, atol=1e-6)  # the dropout-free pass is what gets deployed
    assert not torch.allclose(out.action, ref, atol=1e-3)  # the action pass keeps dropout
    assert all(m.training for m in model.modules())  # dropout_off restored train mode
    loss = SNCMLoss(LossConfig(memory_capacity=32, memory_sample_size=8), _uniform_priors())
    match, _ = loss.matching(out.clean[:, 0], batch["command"], torch.Generator().manual_seed(0))
    match.backward()
    for b in model.branches:  # the matching gradient reaches every branch through the clean pass
        assert b.out.weight.grad is not None and b.out.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("matching_pass", ["clean", "dropout"])
def test_memory_units_hold_the_outputs_the_matching_term_saw(matching_pass):
    torch.manual_seed(1)
    model = SNCMPolicy(ModelConfig(feature_dim=64, batch_norm=False))
    batch = _batch(seed=2)
    with torch.no_grad():
        eval_steer = model.eval()(batch["image"], batch["speed"], batch["command"])[:, 0]
    loss = SNCMLoss(
        LossConfig(memory_capacity=64, memory_sample_size=8, matching_pass=matching_pass), _uniform_priors()
    )
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    train_step(model, batch, loss, opt, lr=1e-4, generator=torch.Generator().manual_seed(0))
    held = torch.cat([loss.memory[c].values for c in range(N_COMMANDS)])
    want = torch.cat([eval_steer[batch["command"] == c] for c in range(N_COMMANDS)])
    same = torch.allclose(held, want, atol=1e-5)
    assert same if matching_pass == "clean" else not same


def test_speed_head_trains_and_is_not_needed_for_serving(tmp_path, synth_train, make_config):
    cfg = make_config(
        synth_train, tmp_path / "run", steps=2, model=ModelConfig(feature_dim=64, speed_head=True)
    )
    ckpt = load_checkpoint(train(cfg))
    assert any(k.startswith("speed_head.") for k in ckpt.model)
    assert "speed" in read_csv(tmp_path / "run" / "train.csv")[-1]
    model = model_from_checkpoint(ckpt)
    out = model(torch.zeros(2, 88, 200, 3, dtype=torch.uint8), torch.zeros(2, 1), torch.tensor([0, 1]))
    assert out.shape == (2, 3)  # the served forward pass never touches the speed head


def test_precision_resolution():
    cpu = torch.device("cpu")
    assert resolve_precision("auto", cpu) == ("bf16" if cpu_has_bf16() else "fp32")
    assert resolve_precision("fp32", cpu) == "fp32" and resolve_precision("bf16", cpu) == "bf16"
    with pytest.raises(ValueError, match="fp16 needs a CUDA"):
        resolve_precision("fp16", cpu)


def test_bf16_step_matches_fp32_within_tolerance():
    batch = _batch(n=16, seed=3)
    results = {}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        model = SNCMPolicy(ModelConfig.no_dropout(feature_dim=64))
        loss = SNCMLoss(LossConfig(memory_capacity=32, memory_sample_size=8), _uniform_priors())
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        rows = [
            train_step(
                model,
                batch,
                loss,
                opt,
                lr=1e-3,
                generator=torch.Generator().manual_seed(0),
                precision=precision,
            )
            for _ in range(3)
        ]
        assert all(p.dtype == torch.float32 for p in model.parameters())  # weights and optimizer stay fp32
        results[precision] = (rows, model.branches[0].out.weight.detach().clone())
    (r32, w32), (r16, w16) = results["fp32"], results["bf16"]
    # the first forward pass (same weights) agrees to bf16's precision; after two Adam steps of lr 1e-3 on
    # random frames the trajectories may drift apart a little, but not far
    assert r16[0]["action"] == pytest.approx(r32[0]["action"], rel=0.02)
    assert r16[0]["matching"] == pytest.approx(r32[0]["matching"], rel=0.02, abs=0.005)
    for a, b in zip(r32[1:], r16[1:], strict=True):
        assert b["action"] == pytest.approx(a["action"], rel=0.15)
    assert r16[-1]["action"] < r16[0]["action"]  # bf16 steps still descend
    assert (w16 - w32).abs().max() < 5e-3  # Adam's steps (lr 1e-3) agree in sign and size


def test_best_checkpoint_is_the_lowest_validation_action(tmp_path, synth_train, synth_val, make_config):
    cfg = make_config(synth_train, tmp_path / "run", synth_val, steps=6, val_every=2)
    train(cfg)
    rows = read_csv(tmp_path / "run" / "val.csv")
    assert [r["step"] for r in rows] == [2, 4, 6]
    best = load_checkpoint(best_checkpoint_path(tmp_path / "run"))
    want = min(rows, key=lambda r: r["action"])
    assert best.step == want["step"] and best.extra["best"]["action"] == pytest.approx(want["action"])
    assert best_or_latest(tmp_path / "run") == best_checkpoint_path(tmp_path / "run")
    for c in ("follow_lane", "left", "right", "straight"):  # per-command eval spread is logged
        assert f"std_{c}" in rows[-1] and np.isfinite(rows[-1][f"std_{c}"])


def test_time_budget_stops_the_run_with_a_checkpoint(tmp_path, synth_train, make_config):
    cfg = make_config(synth_train, tmp_path / "run", steps=10_000, max_minutes=0.002)  # 0.12 s
    ckpt = load_checkpoint(train(cfg))
    assert ckpt.extra["stopped_by_budget"] and 1 <= ckpt.step < 10_000
    assert ckpt.extra["train_seconds"] >= 0.12
    with pytest.raises(ValueError, match="max_minutes"):
        dataclasses.replace(cfg, max_minutes=-1)
