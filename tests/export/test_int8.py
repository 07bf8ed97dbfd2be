"""--int8: static quantization calibrated on validation frames, its error against fp32 in the manifest."""

import numpy as np
import pytest

from sncm.export.frames import read_validation_frames
from sncm.manifest import GRAPH_KEYS, graph_file, load_bundle_manifest, verify_bundle_files
from sncm.runtime import BundleRunner, RuntimeOptions

pytestmark = pytest.mark.slow  # end-to-end: `make test-fast` leaves this module out


def test_int8_graphs_are_verified_and_close_to_fp32(tiny_int8_bundle, tiny_val_dir):
    m = load_bundle_manifest(tiny_int8_bundle)
    assert m.int8 is not None and set(m.int8.graphs) == set(GRAPH_KEYS)
    verify_bundle_files(tiny_int8_bundle, m, int8=True)
    for key, spec in m.int8.graphs.items():
        assert spec.file == graph_file(key, int8=True)
        # int8 weights: the file is much smaller than its fp32 twin
        assert (tiny_int8_bundle / spec.file).stat().st_size < 0.5 * (
            tiny_int8_bundle / graph_file(key)
        ).stat().st_size
    val = read_validation_frames(tiny_val_dir)
    fp32 = BundleRunner.load(tiny_int8_bundle)
    int8 = BundleRunner.load(tiny_int8_bundle, RuntimeOptions(int8=True))
    n = m.int8.calibration_frames
    a32 = fp32.act_batched(val.images[:n], val.speeds[:n], val.commands[:n])
    a8 = int8.act_batched(val.images[:n], val.speeds[:n], val.commands[:n])
    steer_err = float(np.abs(a8[:, 0] - a32[:, 0]).max())
    assert (
        steer_err == np.float32(m.int8.steer_max_abs_diff)
        or abs(steer_err - m.int8.steer_max_abs_diff) < 1e-6
    )
    assert 0 < steer_err < 0.1  # quantized (not a copy), and still steering like the fp32 model
    assert float(np.abs(a8 - a32).max()) <= m.int8.action_max_abs_diff + 1e-6
