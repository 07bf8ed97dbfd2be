"""Inference backends of the runner and sncm-serve: onnxruntime (the reference) and OpenVINO.

Real sessions on the tiny bundle; the OpenVINO tests need the openvino package (installed by
``make test``'s ``.[all]``) and run on any CPU (f32 where the CPU has no BF16).
"""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from sncm import runtime
from sncm.errors import BundleError
from sncm.runtime import (
    PEDAL_TOLERANCE,
    STEER_TOLERANCE,
    BackendUnavailableError,
    BundleRunner,
    RuntimeOptions,
    backend_tolerances,
    parity_frames,
    resolve_backend,
)
from tests.service.conftest import serve, settings_for, val_frames

pytest.importorskip("openvino", reason="the openvino extra is part of make test's install")
OV_PRECISION = "bf16" if runtime.cpu_has_bf16() else "f32"


def test_auto_picks_openvino_only_with_bf16_and_the_package(monkeypatch):
    assert resolve_backend("onnxruntime") == "onnxruntime"
    assert resolve_backend("auto") == ("openvino" if runtime.cpu_has_bf16() else "onnxruntime")
    monkeypatch.setattr(runtime, "openvino_available", lambda: False)
    assert resolve_backend("auto") == "onnxruntime"
    with pytest.raises(BackendUnavailableError, match=r"pip install 'sncm\[openvino\]'"):
        resolve_backend("openvino")
    with pytest.raises(BackendUnavailableError, match="unknown backend 'tensorrt'"):
        resolve_backend("tensorrt")
    with pytest.raises(ValueError, match="backend must be one of"):
        RuntimeOptions(backend="tensorrt")


@pytest.mark.parametrize("int8", [False, True])
def test_openvino_runs_the_same_bundle_within_tolerance(tiny_int8_bundle, tiny_val_dir, int8):
    opts = RuntimeOptions(backend="openvino", openvino_precision=OV_PRECISION, int8=int8)
    ov = BundleRunner.load(tiny_int8_bundle, opts)
    ref = BundleRunner.load(tiny_int8_bundle, RuntimeOptions(int8=int8))
    assert ov.backend == "openvino" and ov.int8 == int8
    assert ov.describe()["backend"] == f"openvino {OV_PRECISION}"
    steer_tol, pedal_tol = backend_tolerances(ov.manifest, int8)
    assert (steer_tol, pedal_tol) == (STEER_TOLERANCE, PEDAL_TOLERANCE) or int8
    parity = ov.backend_parity
    assert parity["steer"] <= steer_tol and parity["throttle_brake"] <= pedal_tol
    images, speeds, commands = val_frames(tiny_val_dir)
    got, want = ov.act(images, speeds, commands), ref.act(images, speeds, commands)
    assert got.shape == want.shape == (len(images), 3)
    assert np.abs(got[:, 0] - want[:, 0]).max() <= steer_tol  # real frames too, not only the check's
    # batch-size independent: one frame at a time gives the batch's answers
    one = np.concatenate(
        [ov.act(images[i : i + 1], speeds[i : i + 1], commands[i : i + 1]) for i in range(4)]
    )
    assert np.allclose(one, got[:4], atol=1e-3)


def test_a_backend_that_disagrees_is_refused_or_falls_back(tiny_bundle, monkeypatch):
    monkeypatch.setattr(runtime, "STEER_TOLERANCE", -1.0)  # no backend can agree within a negative bound
    opts = RuntimeOptions(backend="openvino", openvino_precision=OV_PRECISION)
    with pytest.raises(BundleError, match="differs from onnxruntime .* not served on it"):
        BundleRunner.load(tiny_bundle, opts)
    if resolve_backend("auto") == "openvino":
        r = BundleRunner.load(tiny_bundle, RuntimeOptions(backend="auto"))
        assert r.backend == "onnxruntime" and any("serving on onnxruntime" in n for n in r.notes)


def test_parity_frames_are_deterministic_and_varied():
    a, sa = parity_frames(8)
    b, sb = parity_frames(8)
    assert np.array_equal(a, b) and np.array_equal(sa, sb)
    assert a.dtype == np.uint8 and a.shape[1:] == (88, 200, 3)
    assert len({x.tobytes() for x in a}) == 8 and a.std() > 10


def test_server_serves_on_openvino_and_says_so(tiny_bundle, direct):
    with serve(settings_for(tiny_bundle, backend="openvino", openvino_precision=OV_PRECISION)) as s:
        monitor = httpx.get(s.url + "/monitor").json()
        assert monitor["model"]["backend"] == f"openvino {OV_PRECISION}"
        images, speeds = parity_frames(3)
        for i, command in enumerate(["follow_lane", "left", "right"]):
            r = httpx.post(
                s.url + "/act",
                content=images[i].tobytes(),
                params={"speed": float(speeds[i]), "command": command},
                headers={"Content-Type": "application/octet-stream"},
            )
            assert r.status_code == 200, r.text
            want = direct.act(images[i : i + 1], speeds[i : i + 1], [i])[0]
            assert abs(r.json()["steer"] - want[0]) <= STEER_TOLERANCE
