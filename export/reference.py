"""The monitor's reference at export: the demonstrations' passages (``sncm.passages``).

The reference describes what *following* looks like, so it comes from recorded expert episodes (a
CIL folder, normally the training data: the validation folder alone holds too few passages per
command for the intervals and rates), never from the exported model's own outputs: a branch that
never turns must not set its own bar. Only the ``targets`` of each file are read (no images).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from sncm import cil
from sncm.export.errors import ExportError
from sncm.passages import PassageRules, ReferenceConfig, build_reference, episodes_from_targets


def read_targets(folder: Path) -> tuple[np.ndarray, list[str]]:
    """Every ``data_*.h5`` file's targets under ``folder`` in name order (recursively), and the files."""
    files = sorted(Path(folder).rglob(cil.FILE_GLOB))
    if not files:
        raise ExportError(f"no {cil.FILE_GLOB} files under {folder}", where="--reference")
    parts = []
    for f in files:
        try:
            with h5py.File(f, "r") as h:
                parts.append(np.asarray(h[cil.TARGETS_KEY][:], dtype=np.float32))
        except (OSError, KeyError) as exc:
            raise ExportError(
                f"cannot read {cil.TARGETS_KEY!r} of {f.name}: {exc}", where="--reference"
            ) from None
    return np.concatenate(parts), [str(f.relative_to(folder)) for f in files]


def monitor_reference(
    folder: Path, rules: PassageRules | None = None, cfg: ReferenceConfig | None = None
) -> dict:
    """``Manifest.monitor`` built from the demonstrations in ``folder``; a command with fewer than
    ``2 * folds`` judged passages there gets no bounds (its verdict is "uncalibrated")."""
    targets, files = read_targets(folder)
    episodes = episodes_from_targets(targets)
    ref = build_reference(episodes, rules or PassageRules(), cfg or ReferenceConfig())
    ref["source"] = {
        "folder": Path(folder).name,
        "files": len(files),
        "frames": int(len(targets)),
        "episodes": len(episodes),
    }
    return ref
