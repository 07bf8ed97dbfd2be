"""Drift calibration: per command, a D_B threshold a healthy model's live histogram stays under.

The service keeps the last N steering values per command (N = memory capacity), histograms them
over the 200 bins and computes D_B against the prior. Even a healthy model's D_B is far from 0 at
N samples (sampling noise over 200 bins, and the model is not the expert), so the threshold is a
high quantile of the D_B a healthy stream produces at N samples:

* ``validation_outputs``: the healthy stream is the model's own steering on validation frames. Each
  trial is a two-level bootstrap: resample the n validation outputs (the validation set is itself a
  sample of the model's behaviour), then draw a window of N values from that resample. A window
  drawn from n < N values repeats values, which concentrates its histogram and raises D_B, so the
  thresholds err on the quiet side. (A kernel-smoothed bootstrap was tried and rejected: on a
  near-constant branch it spreads the windows over bins real traffic never reaches and sets the
  threshold below what fresh frames produce.)
* ``prior_sampling``: without validation frames, each trial draws N values from the prior itself.
  This only covers sampling noise: a model whose outputs differ from the prior will flag.

The false-alarm rate is measured on a second, independent set of trials and recorded as its
one-sided 95% Wilson upper bound, so the manifest's figure is one a check can hold it to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sncm.commands import COMMAND_NAMES
from sncm.export.errors import ExportError
from sncm.manifest import CommandThreshold, DriftCalibration
from sncm.stats import wilson_upper
from sncm.steering import N_BINS, bhattacharyya_distance, histogram, steer_to_bin


@dataclass(frozen=True)
class CalibrationConfig:
    """How thresholds are set; the defaults give a per-window false-alarm rate of about 0.1%."""

    trials: int = 10_000  # bootstrap windows used to set the threshold (and as many to measure it)
    quantile: float = 0.999
    # [D_B] added to the quantile: D_B of a near-constant branch barely varies between windows, and
    # a few samples crossing into a neighbouring bin must not flag it.
    margin: float = 0.02
    min_outputs: int = 20  # fewer validation frames of a command than this cannot describe it
    seed: int = 0

    def __post_init__(self) -> None:
        if self.trials < 100:
            raise ValueError(f"CalibrationConfig.trials must be >= 100, got {self.trials}")
        if not 0.5 < self.quantile < 1.0:
            raise ValueError(f"CalibrationConfig.quantile must be in (0.5, 1), got {self.quantile}")
        if self.margin < 0:
            raise ValueError(f"CalibrationConfig.margin must be >= 0, got {self.margin}")
        if self.min_outputs < 1:
            raise ValueError(f"CalibrationConfig.min_outputs must be >= 1, got {self.min_outputs}")


def window_distances(
    source: np.ndarray, prior: np.ndarray, window: int, trials: int, rng: np.random.Generator
) -> np.ndarray:
    """D_B to ``prior`` of ``trials`` histograms of ``window`` samples drawn from bin probabilities ``source``.

    Drawing a window's bin counts from a multinomial over ``source`` is the same as drawing the
    window's steering values with replacement from the values ``source`` histograms.
    """
    counts = rng.multinomial(window, source, size=trials).astype(np.float64)  # (trials, 200)
    return np.asarray(bhattacharyya_distance(counts / window, prior[None, :]))


def bootstrap_distances(
    values: np.ndarray,
    prior: np.ndarray,
    window: int,
    trials: int,
    rng: np.random.Generator,
    chunk: int = 500,
) -> np.ndarray:
    """D_B to ``prior`` of ``trials`` windows of ``window`` values, by the two-level bootstrap."""
    values = np.asarray(values, dtype=np.float64)
    n = len(values)
    out = np.empty(trials)
    for start in range(0, trials, chunk):
        t = min(chunk, trials - start)
        resample = rng.integers(0, n, size=(t, n))  # level 1: another validation set
        pick = np.take_along_axis(resample, rng.integers(0, n, size=(t, window)), axis=1)  # level 2: a window
        steers = values[pick]
        bins = steer_to_bin(steers) + N_BINS * np.arange(t)[:, None]
        counts = np.bincount(bins.ravel(), minlength=t * N_BINS).reshape(t, N_BINS)
        out[start : start + t] = bhattacharyya_distance(counts / window, prior[None, :])
    return out


@dataclass(frozen=True)
class CommandCalibration:
    """One command's threshold and the D_B samples behind it (kept for the PNG)."""

    threshold: float
    false_alarm_rate: float
    hits: int
    null_distances: np.ndarray  # the calibration trials' D_B
    source: np.ndarray  # what the windows were drawn from, as a 200-bin distribution (for the PNG)


def _calibrate_one(
    values: np.ndarray | None,
    prior: np.ndarray,
    window: int,
    cfg: CalibrationConfig,
    rng: np.random.Generator,
) -> CommandCalibration:
    """Threshold from one set of trials, false-alarm rate (margin included) from a second, independent set."""

    def trials() -> np.ndarray:
        if values is None:
            return window_distances(prior, prior, window, cfg.trials, rng)
        return bootstrap_distances(values, prior, window, cfg.trials, rng)

    null = trials()
    threshold = float(np.quantile(null, cfg.quantile)) + cfg.margin
    hits = int((trials() > threshold).sum())
    source = prior if values is None else histogram(values)
    return CommandCalibration(threshold, wilson_upper(hits, cfg.trials), hits, null, source)


def calibrate(
    priors: np.ndarray,
    window: int,
    cfg: CalibrationConfig,
    outputs: list[np.ndarray] | None = None,
) -> tuple[DriftCalibration, dict[str, CommandCalibration]]:
    """Thresholds per command: from the model's steering ``outputs`` per command when given, else the priors."""
    rng = np.random.default_rng(cfg.seed)
    results: dict[str, CommandCalibration] = {}
    for i, name in enumerate(COMMAND_NAMES):
        if outputs is not None and len(outputs[i]) < cfg.min_outputs:
            raise ExportError(
                f"only {len(outputs[i])} validation frames with command {name!r}; "
                f"calibration needs at least {cfg.min_outputs}",
                where="--val",
            )
        values = None if outputs is None else outputs[i]
        results[name] = _calibrate_one(values, priors[i], window, cfg, rng)
    method = "prior_sampling" if outputs is None else "validation_outputs"
    desc = _describe(method, window, cfg, results, None if outputs is None else [len(o) for o in outputs])
    calibration = DriftCalibration(
        method=method,
        window=window,
        min_samples=window,
        trials=cfg.trials,
        quantile=cfg.quantile,
        thresholds={
            k: CommandThreshold(threshold=r.threshold, false_alarm_rate=r.false_alarm_rate)
            for k, r in results.items()
        },
        description=desc,
    )
    return calibration, results


def _describe(
    method: str, window: int, cfg: CalibrationConfig, results: dict, counts: list[int] | None
) -> str:
    src = (
        f"the model's own steering on validation frames (per command {dict(zip(COMMAND_NAMES, counts, strict=True))})"
        if counts is not None
        else "the prior itself (sampling noise only; a model whose outputs differ from the prior will flag)"
    )
    measured = ", ".join(f"{k} {r.hits}/{cfg.trials}" for k, r in results.items())
    how = "two-level bootstrap" if counts is not None else "multinomial draws"
    return (
        f"Threshold = {cfg.quantile} quantile + {cfg.margin} of D_B(histogram of a window of {window} steering "
        f"values, prior) over {cfg.trials} windows ({how} from {src}). No verdict before min_samples = {window} samples. "
        f"false_alarm_rate = one-sided 95% upper bound of the rate on {cfg.trials} independent windows "
        f"(exceedances: {measured})."
    )
