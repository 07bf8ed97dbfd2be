"""Per-command steering priors: from the training set or a file; a PNG a person can look at.

A prior is a 200-bin histogram of the expert steer for one command, smoothed by a pseudo-count
(``sncm.steering.smoothed_prior``) so no bin is empty; rows follow the branch order
(follow_lane, left, right, straight), float64, each summing to 1 -- the checkpoint's ``priors``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from sncm.commands import COMMAND_NAMES, COMMANDS, N_COMMANDS, Command
from sncm.errors import InvalidInputError
from sncm.steering import BIN_EDGES, N_BINS, normalise, smoothed_prior

log = logging.getLogger(__name__)

PRIOR_PSEUDO_COUNT = 1e-3  # as sncm.steering.smoothed_prior's default


def priors_from_steers(
    steers: dict[Command, np.ndarray], pseudo_count: float = PRIOR_PSEUDO_COUNT
) -> np.ndarray:
    """(4, 200) priors from expert steering values per command.

    A command with no frames gets a uniform prior, with a warning: its matching term then only
    asks the outputs to spread, which is the honest statement of knowing nothing about it.
    """
    rows = []
    for c in COMMANDS:
        values = np.asarray(steers.get(c, ()), dtype=np.float64)
        if values.size == 0:
            log.warning("no training frames for command %s: its prior is uniform", c.label)
        rows.append(smoothed_prior(values, pseudo_count))
    return np.stack(rows)


def validate_priors(priors: np.ndarray, where: str) -> np.ndarray:
    """Return ``priors`` as float64 (4, 200) rows that each sum to 1, or raise ``InvalidInputError``."""
    arr = np.asarray(priors, dtype=np.float64)
    if arr.shape != (N_COMMANDS, N_BINS):
        raise InvalidInputError(
            f"priors must have shape ({N_COMMANDS}, {N_BINS}), got {arr.shape}", where=where
        )
    try:
        return np.stack([normalise(row) for row in arr])
    except ValueError as exc:
        raise InvalidInputError(f"bad prior: {exc}", where=where) from None


def load_priors(path: str | Path) -> np.ndarray:
    """Priors from ``.npy`` ((4, 200) array) or ``.json`` (a list of 4 rows, or a dict by command
    name, e.g. the ``priors.json`` a run writes); rows are re-normalised."""
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise InvalidInputError("priors file not found", where=where)
    try:
        if path.suffix == ".npy":
            raw = np.load(path, allow_pickle=False)
        elif path.suffix == ".json":
            data = json.loads(path.read_text())
            raw = [data[name] for name in COMMAND_NAMES] if isinstance(data, dict) else data
        else:
            raise InvalidInputError(f"priors file must be .npy or .json, got {path.suffix!r}", where=where)
    except KeyError as exc:
        raise InvalidInputError(
            f"priors JSON lacks command {exc}; needs {list(COMMAND_NAMES)}", where=where
        ) from None
    except (ValueError, OSError) as exc:
        raise InvalidInputError(f"cannot read priors: {exc}", where=where) from None
    return validate_priors(raw, where)


def save_priors_json(priors: np.ndarray, path: str | Path) -> Path:
    """Write priors as ``{command name: [200 floats]}`` (readable by ``load_priors``)."""
    path = Path(path)
    path.write_text(
        json.dumps({name: [float(x) for x in row] for name, row in zip(COMMAND_NAMES, priors, strict=True)})
    )
    return path


def plot_priors(
    priors: np.ndarray, path: str | Path, outputs: np.ndarray | None = None, title: str = ""
) -> Path:
    """Four panels, one per command: the prior as bars; ``outputs`` (4, 200) drawn over it if given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, N_COMMANDS, figsize=(14, 3.2), sharex=True)
    for c, ax in zip(COMMANDS, axes, strict=True):
        ax.stairs(priors[c], BIN_EDGES, fill=True, color="tab:blue", alpha=0.5, label="prior")
        top = 2.5 * priors[c].max()
        label = c.label
        if outputs is not None:
            ax.stairs(outputs[c], BIN_EDGES, color="tab:red", lw=1.2, label="model output")
            if outputs[c].max() > top:  # a collapsed output would flatten the prior to nothing
                label += f" (output peak {outputs[c].max():.2f}, clipped)"
        ax.set_ylim(0, top)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("steer (negative = left)")
        ax.set_xlim(-1, 1)
    axes[0].set_ylabel("probability per bin")
    axes[0].legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
