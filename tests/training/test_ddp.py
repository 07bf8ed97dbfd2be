"""A real 2-process torchrun (DDP, gloo) run equals one process with the same global batch.

With dropout and batch norm off the forward pass does not depend on how the batch is split, so
two ranks of batch 4 must reproduce one process of batch 8: same weights (to float rounding),
same memory units. That checks the sharding, the gathered memory units and the world-size
scaling of the matching gradient together.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sncm.training.checkpoint import load_checkpoint
from sncm.training.config import DataConfig, TrainConfig
from sncm.training.loss import LossConfig
from sncm.training.metrics import read_csv
from sncm.training.model import ModelConfig
from sncm.training.trainer import train

SCRIPT = """
import sys
from sncm.training.config import DataConfig, TrainConfig
from sncm.training.loss import LossConfig
from sncm.training.model import ModelConfig
from sncm.training.trainer import train
train(TrainConfig(
    data=DataConfig(train_dir=sys.argv[1]), out_dir=sys.argv[2], steps=3, batch_size=int(sys.argv[3]), log_every=1,
    ckpt_every=0, progress=False, threads=1, precision="fp32", model=ModelConfig.no_dropout(batch_norm=False),
    loss=LossConfig(matching_weight=1.0, memory_capacity=20, memory_sample_size=6),
))
"""


def _config(train_dir: Path, out: Path, batch: int) -> TrainConfig:
    return TrainConfig(
        data=DataConfig(train_dir=train_dir),
        out_dir=out,
        steps=3,
        batch_size=batch,
        log_every=1,
        ckpt_every=0,
        progress=False,
        threads=1,
        precision="fp32",
        model=ModelConfig.no_dropout(batch_norm=False),
        loss=LossConfig(matching_weight=1.0, memory_capacity=20, memory_sample_size=6),
    )


@pytest.mark.slow
def test_two_process_torchrun_equals_one_process(synth_train, tmp_path):
    script = tmp_path / "ddp_train.py"
    script.write_text(SCRIPT)
    torchrun = Path(sys.executable).with_name("torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        str(torchrun),
        "--standalone",
        "--nproc_per_node",
        "2",
        str(script),
        str(synth_train),
        str(tmp_path / "ddp"),
        "4",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    ddp = load_checkpoint(tmp_path / "ddp" / "checkpoints" / "step_0000003.pt")
    assert ddp.extra["world_size"] == 2 and ddp.config.batch_size == 4
    one = load_checkpoint(train(_config(synth_train, tmp_path / "one", 8)))
    diff = torch.cat([(v - ddp.model[k]).abs().reshape(-1) for k, v in one.model.items()])
    # Float rounding differs between the split and the whole batch; Adam turns a near-zero gradient's
    # rounding into a full step of up to lr for that element, so allow a handful of such elements.
    assert int((diff > 1e-6).sum()) <= diff.numel() * 1e-5, f"{int((diff > 1e-6).sum())} elements differ"
    assert float(diff.max()) < 3 * 1e-4  # 3 Adam steps of lr 1e-4 at most
    for name, mem in one.memory["units"].items():  # every rank's steering, gathered in rank order
        assert mem.shape == ddp.memory["units"][name].shape and torch.allclose(
            mem, ddp.memory["units"][name], atol=1e-6
        )
    rows_ddp, rows_one = read_csv(tmp_path / "ddp" / "train.csv"), read_csv(tmp_path / "one" / "train.csv")
    assert [r["step"] for r in rows_ddp] == [1, 2, 3]  # rank 0 alone wrote the log
    for a, b in zip(rows_ddp, rows_one, strict=True):
        assert abs(a["action"] - b["action"]) < 1e-5 and abs(a["matching"] - b["matching"]) < 1e-5
