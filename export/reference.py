"""The monitor's reference at export: the demonstrations' passages (``sncm.monitor``).

The reference describes what *following* looks like, so it comes from recorded expert episodes (a
CIL folder, normally the training data: the validation folder alone holds too few passages per
command for the intervals and rates), never from the exported model's own outputs: a branch that
never turns must not set its own bar. Only the ``targets`` of each file are read (no images).
"""

from __future__ import annotations

from pathlib import Path

from sncm.errors import DatasetError
from sncm.export.errors import ExportError
from sncm.monitor import MonitorReference, PassageRules, ReferenceConfig
from sncm.monitor.demonstrations import reference_from


def monitor_reference(
    folder: Path, rules: PassageRules | None = None, cfg: ReferenceConfig | None = None
) -> MonitorReference:
    """``Manifest.monitor`` built from the demonstrations in ``folder``; a command with fewer than
    ``2 * folds`` judged passages there gets no bounds (its verdict is "uncalibrated")."""
    try:
        return reference_from(folder, rules, cfg)
    except DatasetError as exc:
        raise ExportError(str(exc), where="--reference") from None
