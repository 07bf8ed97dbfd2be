"""Metrics tables on disk: the trainer's ``train.csv`` / ``val.csv`` read back as rows of floats.

One torch-free reader for the trainer's own checks, the study's training curves and anyone who reads
a run folder (``sncm.training.metrics`` writes these files)."""

from __future__ import annotations

import csv
import math
from pathlib import Path


def read_csv(path: str | Path, *, missing_ok: bool = False) -> list[dict[str, float]]:
    """Rows of a metrics CSV as dicts of floats (empty cells NaN); ``missing_ok``: ``[]`` for no file."""
    path = Path(path)
    if missing_ok and not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) if v != "" else math.nan for k, v in row.items()} for row in csv.DictReader(f)]
