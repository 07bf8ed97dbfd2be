"""Progress bars that behave in log files: tqdm redraws at most every ``LOG_INTERVAL_S`` seconds
when stderr is not a terminal (a ``nohup ... > log`` run gets a line every half minute, not one per
step)."""

from __future__ import annotations

import sys
from typing import Any

LOG_INTERVAL_S = 30.0  # [s] between redraws into a file or pipe


def bar(**kwargs: Any):
    """``tqdm(**kwargs)`` with a long ``mininterval`` off a terminal (tqdm imported lazily)."""
    from tqdm import tqdm

    if not sys.stderr.isatty():
        kwargs.setdefault("mininterval", LOG_INTERVAL_S)
    return tqdm(**kwargs)
