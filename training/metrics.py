"""Metrics to CSV (``RUN/train.csv``, ``RUN/val.csv``) and TensorBoard (``RUN/tb``), rank 0 only.

On resume, rows after the resumed step (written after the last checkpoint, before the
interruption) are dropped from the CSVs and purged from TensorBoard, so the logs read as one run.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from sncm.tables import read_csv  # noqa: F401 (the one reader of these files lives in sncm/)

TRAIN_CSV, VAL_CSV, TB_DIR = "train.csv", "val.csv", "tb"


def _truncate_after(path: Path, step: int) -> None:
    if not path.is_file():
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    kept = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= step]
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(kept)


class MetricsLogger:
    """``log(split, step, metrics)`` appends a CSV row and TensorBoard scalars ``split/name``."""

    def __init__(self, run_dir: Path, *, enabled: bool, resume_step: int | None = None) -> None:
        self.enabled = enabled
        self.run_dir = Path(run_dir)
        self._columns: dict[str, list[str]] = {}
        self._tb = None
        if not enabled:
            return
        if resume_step is not None:
            for name in (TRAIN_CSV, VAL_CSV):
                _truncate_after(self.run_dir / name, resume_step)
        from torch.utils.tensorboard import SummaryWriter

        self._tb = SummaryWriter(
            str(self.run_dir / TB_DIR), purge_step=None if resume_step is None else resume_step + 1
        )

    def _csv(self, split: str) -> Path:
        return self.run_dir / (TRAIN_CSV if split == "train" else VAL_CSV)

    def log(self, split: str, step: int, metrics: dict[str, float]) -> None:
        if not self.enabled:
            return
        path = self._csv(split)
        if split not in self._columns:
            if path.is_file() and path.stat().st_size > 0:
                with open(path, newline="") as f:
                    self._columns[split] = next(csv.reader(f))[1:]
            else:
                self._columns[split] = sorted(metrics)
                with open(path, "w", newline="") as f:
                    csv.writer(f).writerow(["step", *self._columns[split]])
        with open(path, "a", newline="") as f:
            csv.writer(f).writerow([step, *(_fmt(metrics.get(k, math.nan)) for k in self._columns[split])])
        for k, v in metrics.items():
            if math.isfinite(v):
                self._tb.add_scalar(f"{split}/{k}", v, step)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.flush()
            self._tb.close()
            self._tb = None


def _fmt(v: float) -> str:
    return "" if not math.isfinite(v) else f"{v:.6g}"
