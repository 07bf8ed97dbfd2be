"""The bundle's PNG: per command, the prior against the model's validation steering (top) and the
healthy D_B distribution at N samples with the calibrated threshold (bottom)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sncm.commands import COMMAND_NAMES  # noqa: E402
from sncm.manifest import Manifest  # noqa: E402
from sncm.steering import BIN_CENTERS, BIN_WIDTH  # noqa: E402


def plot_calibration(path: Path, manifest: Manifest, details: dict) -> Path:
    """Write the calibration figure to ``path`` (PNG) and return it."""
    fig, axes = plt.subplots(2, len(COMMAND_NAMES), figsize=(16, 6.5), constrained_layout=True)
    drift = manifest.drift
    for col, name in enumerate(COMMAND_NAMES):
        d = details[name]
        thr = drift.thresholds[name]
        top, bottom = axes[0, col], axes[1, col]
        density = 1.0 / BIN_WIDTH  # probability per bin -> density, so shapes compare across bin counts
        top.fill_between(
            BIN_CENTERS,
            np.asarray(manifest.priors[name]) * density,
            step="mid",
            alpha=0.35,
            color="tab:blue",
            label="prior (training data)",
        )
        if drift.method == "validation_outputs":
            top.step(
                BIN_CENTERS,
                d.source * density,
                where="mid",
                color="tab:orange",
                lw=1.2,
                label="model on validation frames",
            )
        top.set_title(f"{name}")
        top.set_xlim(-1, 1)
        top.set_xlabel("steer (−1 left … +1 right)")
        if col == 0:
            top.set_ylabel("density")
        top.legend(fontsize=7, loc="upper right")
        bottom.hist(
            d.null_distances, bins=60, color="tab:green", alpha=0.7, label=f"healthy D_B, N={drift.window}"
        )
        bottom.axvline(thr.threshold, color="tab:red", lw=2, label=f"threshold {thr.threshold:.3f}")
        bottom.set_title(f"false alarms ≤ {thr.false_alarm_rate:.2%} per window", fontsize=9)
        bottom.set_xlabel("D_B(live histogram, prior)")
        if col == 0:
            bottom.set_ylabel("windows")
        bottom.legend(fontsize=7, loc="upper right")
    fig.suptitle(
        f"{manifest.model_name} {manifest.model_version}: drift thresholds ({drift.method}, "
        f"{drift.trials} windows, quantile {drift.quantile})"
    )
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
