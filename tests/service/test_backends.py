"""Inference backends of the runner and sncm-serve: onnxruntime (the reference) and OpenVINO, and the
int8 check every serving CPU runs at load.

Real sessions on the tiny bundle; the OpenVINO tests need the openvino package (installed by
``make test``'s ``.[all]``) and run on any CPU (f32 where the CPU has no BF16). What depends on the
CPU is asserted as the documented behaviour for it, with the CPU in the failure message.
"""

from __future__ import annotations

import json
import re

import httpx
import numpy as np
import pytest

from sncm import machine, runtime
from sncm.errors import BundleError
from sncm.manifest import INT8_CHECK_FILE, MANIFEST_FILE, load_bundle_manifest, sha256_file
from sncm.runtime import (
    PEDAL_TOLERANCE,
    STEER_TOLERANCE,
    BackendUnavailableError,
    BundleRunner,
    RuntimeOptions,
    parity_frames,
    resolve_backend,
)
from tests.service.conftest import copy_bundle, serve, settings_for, val_frames

pytest.importorskip("openvino", reason="the openvino extra is part of make test's install")
# What auto picks on this CPU. The tests that assert serving within tolerance use f32: whether bf16
# is within it depends on the CPU's bf16 kernels (the AMX Xeon's were; an AMD EPYC with AVX-512-BF16
# differed by 0.0128 in steer on the tiny bundle), which the load check decides (tested below).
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


def test_openvino_runs_the_same_fp32_bundle_within_tolerance(tiny_bundle, tiny_val_dir):
    opts = RuntimeOptions(backend="openvino", openvino_precision="f32")
    ov = BundleRunner.load(tiny_bundle, opts)
    ref = BundleRunner.load(tiny_bundle)
    assert ov.backend == "openvino" and not ov.int8
    assert ov.describe()["backend"] == "openvino f32"
    parity = ov.backend_parity
    assert parity["steer"] <= STEER_TOLERANCE and parity["throttle_brake"] <= PEDAL_TOLERANCE
    images, speeds, commands = val_frames(tiny_val_dir)
    got, want = ov.act(images, speeds, commands), ref.act(images, speeds, commands)
    assert got.shape == want.shape == (len(images), 3)
    assert np.abs(got[:, 0] - want[:, 0]).max() <= STEER_TOLERANCE  # real frames too, not only the check's
    # batch-size independent: one frame at a time gives the batch's answers
    one = np.concatenate(
        [ov.act(images[i : i + 1], speeds[i : i + 1], commands[i : i + 1]) for i in range(4)]
    )
    assert np.allclose(one, got[:4], atol=1e-3)


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_int8_is_checked_on_this_cpu_against_fp32_on_the_bundles_frames(tiny_int8_bundle, backend):
    """Each backend's int8 kernels, on the CPU that runs this, against fp32 on the check frames.

    The exporter quantizes weights to 7 bits, so no u8 x s8 kernel saturates its 16-bit pair sums
    (the cause of the 0.2-0.4 steer departures on CPUs without VNNI): on every CPU class both
    backends compute the int8 arithmetic the bundle recorded, and the check passes.
    """
    manifest = load_bundle_manifest(tiny_int8_bundle)
    check = manifest.int8.check
    assert check.reduce_range and check.frames == 32
    opts = RuntimeOptions(backend=backend, openvino_precision="f32", int8=True)
    r = BundleRunner.load(tiny_int8_bundle, opts)
    assert r.int8 and r.int8_check["checked"] and r.int8_check["passed"], (machine.one_line(), r.int8_check)
    # the record is what an independent run of the same frames gives
    z = np.load(tiny_int8_bundle / check.file)
    fp32 = BundleRunner.load(tiny_int8_bundle)
    steer = np.abs(
        r.act(z["images"], z["speeds"], z["commands"]) - fp32.act(z["images"], z["speeds"], z["commands"])
    )
    assert abs(float(steer[:, 0].max()) - r.int8_check["steer_max_abs_diff"]) < 1e-6
    assert r.int8_check["steer_bound"] == pytest.approx(check.steer_max_abs_diff + runtime.INT8_STEER_MARGIN)
    # and this CPU's kernels compute the recorded arithmetic (7-bit weights: nothing saturates)
    assert r.int8_check["steer_max_abs_diff"] <= check.steer_max_abs_diff + 0.01, machine.one_line()


def _disagreeing_int8_bundle(src, dst):
    """A copy whose int8 right branch is the int8 left branch (hashes updated): int8 graphs that load,
    run, and act unlike fp32 on the right-command check frames (in steer, throttle or brake: a left
    branch that reads the road steers with a right bend too, and brakes and accelerates differently)."""
    bundle = copy_bundle(src, dst)
    (bundle / "branch_right.int8.onnx").write_bytes((bundle / "branch_left.int8.onnx").read_bytes())
    doc = json.loads((bundle / MANIFEST_FILE).read_text())
    doc["int8"]["graphs"]["right"]["sha256"] = sha256_file(bundle / "branch_right.int8.onnx")
    (bundle / MANIFEST_FILE).write_text(json.dumps(doc))
    return bundle


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_int8_that_disagrees_with_fp32_is_not_served(tiny_int8_bundle, tmp_path, backend):
    bundle = _disagreeing_int8_bundle(tiny_int8_bundle, tmp_path / "b")
    base = dict(backend=backend, openvino_precision="f32")
    with pytest.raises(
        BundleError,
        match=r"int8 graphs on .* differ from fp32 .* check frames by .*bounds .*int8 not served",
    ):
        BundleRunner.load(bundle, RuntimeOptions(int8=True, **base))
    auto = BundleRunner.load(bundle, RuntimeOptions(int8="auto", **base))
    assert not auto.int8 and auto.int8_check["passed"] is False
    assert any("serving fp32" in n and "bounds" in n for n in auto.notes)
    check = auto.describe()["int8_check"]
    assert (
        check["steer_max_abs_diff"] > check["steer_bound"]
        or check["throttle_brake_max_abs_diff"] > check["throttle_brake_bound"]
    ), check
    assert not BundleRunner.load(bundle, RuntimeOptions(int8=False, **base)).int8


def test_a_format_1_int8_bundle_still_loads_and_auto_serves_fp32(tiny_int8_bundle, tmp_path):
    """Bundles exported before the check frames: int8 cannot be checked, so auto serves fp32 and says so;
    int8=true serves the int8 graphs unchecked, and says so."""
    bundle = copy_bundle(tiny_int8_bundle, tmp_path / "old")
    doc = json.loads((bundle / MANIFEST_FILE).read_text())
    doc["format_version"] = 1
    del doc["int8"]["check"]
    (bundle / MANIFEST_FILE).write_text(json.dumps(doc))
    (bundle / INT8_CHECK_FILE).unlink()
    auto = BundleRunner.load(bundle, RuntimeOptions(int8="auto"))
    assert not auto.int8 and "format 1" in auto.notes[0] and "serving fp32" in auto.notes[0]
    forced = BundleRunner.load(bundle, RuntimeOptions(int8=True))
    assert forced.int8 and "unchecked" in forced.notes[0]


def test_a_format_2_int8_bundle_without_check_frames_is_refused(tiny_int8_bundle, tmp_path):
    bundle = copy_bundle(tiny_int8_bundle, tmp_path / "b")
    doc = json.loads((bundle / MANIFEST_FILE).read_text())
    del doc["int8"]["check"]
    (bundle / MANIFEST_FILE).write_text(json.dumps(doc))
    with pytest.raises(BundleError, match="must carry their check frames"):
        BundleRunner.load(bundle)
    bundle2 = copy_bundle(tiny_int8_bundle, tmp_path / "b2")
    (bundle2 / INT8_CHECK_FILE).write_bytes(b"not an npz")
    with pytest.raises(BundleError, match=r"int8_check\.npz.*sha256 mismatch"):
        BundleRunner.load(bundle2, RuntimeOptions(int8="auto"))


def test_openvino_bf16_is_served_only_within_tolerance(tiny_bundle):
    """bf16 on this CPU: served with its measured parity inside the bounds, or refused with figures
    that are outside them; ``auto`` (OpenVINO bf16 where the CPU has BF16) serves onnxruntime then."""
    try:
        ov = BundleRunner.load(tiny_bundle, RuntimeOptions(backend="openvino", openvino_precision="bf16"))
    except BundleError as exc:
        figures = re.search(r"by ([\d.]+) in steer and ([\d.]+)", str(exc))
        if figures is None:  # not compiled at all: only where bf16 is not the CPU's (an ISA cap)
            assert "cannot load the graph" in str(exc) and not machine.has("bf16"), (
                machine.one_line(),
                str(exc),
            )
            return
        steer, pedals = (float(x) for x in figures.groups())
        assert steer > STEER_TOLERANCE or pedals > PEDAL_TOLERANCE, str(exc)
        if resolve_backend("auto") == "openvino":
            r = BundleRunner.load(tiny_bundle, RuntimeOptions(backend="auto"))
            assert r.backend == "onnxruntime" and any("serving on onnxruntime" in n for n in r.notes)
        return
    parity = ov.backend_parity
    assert parity["steer"] <= STEER_TOLERANCE and parity["throttle_brake"] <= PEDAL_TOLERANCE, (
        machine.one_line(),
        parity,
    )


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
    with serve(settings_for(tiny_bundle, backend="openvino", openvino_precision="f32")) as s:
        monitor = httpx.get(s.url + "/monitor").json()
        assert monitor["model"]["backend"] == "openvino f32"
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
