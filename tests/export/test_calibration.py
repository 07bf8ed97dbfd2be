"""Drift thresholds: the false-alarm rate a simulation measures is at most what the manifest says,
and a mismatched stream does flag."""

import math

import numpy as np
import pytest

from sncm.commands import COMMAND_NAMES, Command
from sncm.export import ExportError
from sncm.export.calibration import CalibrationConfig, calibrate, window_distances
from sncm.export.frames import read_validation_frames
from sncm.manifest import load_bundle_manifest
from sncm.runtime import BundleRunner
from sncm.stats import wilson_upper
from sncm.steering import bhattacharyya_distance, histogram
from sncm.training.synthetic import SyntheticSpec, write_synthetic_dataset

WINDOWS = 2000


def allowed_hits(n: int, rate: float, alpha: float = 1e-3) -> int:
    """Largest exceedance count still consistent (one-sided, level ``alpha``) with a true rate <= ``rate``."""
    tail, k = 1.0, 0
    while k <= n:
        tail -= math.comb(n, k) * rate**k * (1 - rate) ** (n - k)  # P(X > k)
        if tail < alpha:
            return k
        k += 1
    return n


@pytest.fixture(scope="module")
def fresh_outputs(tiny_bundle, tmp_path_factory):
    """The bundle's steering on fresh frames (seed 7, 400 per command), by frame command."""
    folder = tmp_path_factory.mktemp("fresh")
    write_synthetic_dataset(folder, SyntheticSpec(n_files=8, frames_per_file=200, seed=7))
    val = read_validation_frames(folder, max_frames=1600)
    runner = BundleRunner.load(tiny_bundle)
    return val, runner


def _window_hits(values, prior, window, threshold, rng):
    d = np.array(
        [
            bhattacharyya_distance(histogram(rng.choice(values, window, replace=False)), prior)
            for _ in range(WINDOWS)
        ]
    )
    return int((d > threshold).sum())


def test_healthy_fresh_traffic_false_alarms_within_the_manifest(tiny_bundle, fresh_outputs):
    m = load_bundle_manifest(tiny_bundle)
    val, runner = fresh_outputs
    steer = runner.act_batched(val.images, val.speeds, val.commands)[:, 0]
    rng = np.random.default_rng(11)
    for i, name in enumerate(COMMAND_NAMES):
        values = steer[val.commands == i]
        assert len(values) > m.drift.window
        t = m.drift.thresholds[name]
        hits = _window_hits(values, np.asarray(m.priors[name]), m.drift.window, t.threshold, rng)
        assert hits <= allowed_hits(WINDOWS, t.false_alarm_rate), (name, hits, t)


def test_mismatched_traffic_flags(tiny_bundle, fresh_outputs):
    """Told "straight", the car turns right: the straight monitor sees right-turn steering and flags."""
    m = load_bundle_manifest(tiny_bundle)
    val, runner = fresh_outputs
    right_frames = val.commands == int(Command.RIGHT)
    steer = runner.act(val.images[right_frames], val.speeds[right_frames], val.commands[right_frames])[:, 0]
    t = m.drift.thresholds["straight"]
    hits = _window_hits(
        steer, np.asarray(m.priors["straight"]), m.drift.window, t.threshold, np.random.default_rng(5)
    )
    assert hits == WINDOWS


def test_prior_sampling_false_alarms_within_what_it_claims():
    rng = np.random.default_rng(0)
    priors = np.stack(
        [histogram(rng.normal(mu, 0.1, 5000)) * 0.999 + 0.001 / 200 for mu in (0, -0.4, 0.4, 0)]
    )
    cal, _ = calibrate(priors, window=150, cfg=CalibrationConfig(trials=4000, seed=1))
    assert cal.method == "prior_sampling"
    sim = np.random.default_rng(99)
    for i, name in enumerate(COMMAND_NAMES):
        t = cal.thresholds[name]
        d = window_distances(priors[i], priors[i], 150, WINDOWS, sim)
        assert int((d > t.threshold).sum()) <= allowed_hits(WINDOWS, t.false_alarm_rate), name


def test_too_few_validation_outputs_is_an_error():
    priors = np.full((4, 200), 1 / 200)
    outputs = [np.zeros(50), np.zeros(50), np.zeros(3), np.zeros(50)]
    with pytest.raises(ExportError, match="only 3 validation frames with command 'right'"):
        calibrate(priors, window=100, cfg=CalibrationConfig(), outputs=outputs)


def test_wilson_upper_bounds_the_rate():
    assert 0 < wilson_upper(0, 10_000) < 5e-4
    assert wilson_upper(10, 10_000) > 1e-3
    assert wilson_upper(10_000, 10_000) == 1.0


@pytest.mark.parametrize("bad", [{"trials": 10}, {"quantile": 1.0}, {"margin": -1}, {"min_outputs": 0}])
def test_calibration_config_names_the_bad_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        CalibrationConfig(**bad)
