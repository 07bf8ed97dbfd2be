"""The bundle runner (``sncm.runtime``) as the service loads it: loading refuses bundles whose files, tensors or schema do not match; int8 falls back honestly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sncm.errors import BundleError
from sncm.manifest import MANIFEST_FILE
from sncm.runtime import BundleRunner as Policy
from sncm.runtime import RuntimeOptions

from .conftest import copy_bundle, road_frames


def test_act_runs_perception_once_and_routes_by_command(tiny_bundle, direct):
    p = Policy.load(tiny_bundle)
    frames = road_frames([-0.4, 0.0, 0.4, 0.1, -0.1])
    cmds = np.array([3, 0, 2, 1, 1])
    got = p.act(frames, np.full(5, 2.5, np.float32), cmds)
    assert got.shape == (5, 3) and got.dtype == np.float32
    assert np.allclose(got, direct.act(frames, [2.5] * 5, cmds), atol=1e-5)
    assert p.model_version == "tiny" and not p.int8 and p.notes == []


def test_int8_asked_of_an_fp32_bundle_falls_back_and_says_so(tiny_bundle):
    p = Policy.load(tiny_bundle, RuntimeOptions(int8=True))
    assert not p.int8 and "serving fp32" in p.notes[0]


def test_a_changed_graph_is_refused_naming_the_file(tiny_bundle, tmp_path):
    bad = copy_bundle(tiny_bundle, tmp_path / "bad")
    with open(bad / "branch_straight.onnx", "ab") as f:
        f.write(b"\0")
    with pytest.raises(BundleError, match=r"branch_straight\.onnx.*sha256 mismatch"):
        Policy.load(bad)


def test_a_missing_graph_is_refused(tiny_bundle, tmp_path):
    bad = copy_bundle(tiny_bundle, tmp_path / "bad")
    (bad / "branch_left.onnx").unlink()
    with pytest.raises(BundleError, match=r"branch_left\.onnx.*missing"):
        Policy.load(bad)


def _edit_manifest(bundle, edit):
    doc = json.loads((bundle / MANIFEST_FILE).read_text())
    edit(doc)
    (bundle / MANIFEST_FILE).write_text(json.dumps(doc))


def test_manifest_tensors_must_match_the_contract_and_the_graph(tiny_bundle, tmp_path):
    renamed = copy_bundle(tiny_bundle, tmp_path / "renamed")
    _edit_manifest(renamed, lambda d: d["graphs"]["perception"]["inputs"][0].update(name="img"))
    with pytest.raises(BundleError, match=r"perception\.onnx.*\['img', 'speed'\].*\['image', 'speed'\]"):
        Policy.load(renamed)
    wrong_dim = copy_bundle(tiny_bundle, tmp_path / "wrong_dim")

    def widen(d):
        d["feature_dim"] = 65
        for key, g in d["graphs"].items():
            (g["outputs"] if key == "perception" else g["inputs"])[0]["shape"] = ["batch", 65]

    _edit_manifest(wrong_dim, widen)
    with pytest.raises(BundleError, match=r"perception\.onnx.*features.*shape"):
        Policy.load(wrong_dim)


def test_an_invalid_manifest_is_refused_naming_the_field(tiny_bundle, tmp_path):
    bad = copy_bundle(tiny_bundle, tmp_path / "bad")
    _edit_manifest(bad, lambda d: d["priors"]["left"].__setitem__(0, 5.0))
    with pytest.raises(BundleError, match="prior 'left'"):
        Policy.load(bad)
    with pytest.raises(BundleError, match="manifest.json not found"):
        Policy.load(tmp_path)


def test_a_graph_onnxruntime_cannot_load_is_a_bundle_error(tiny_bundle, tmp_path):
    from sncm.manifest import sha256_file

    bad = copy_bundle(tiny_bundle, tmp_path / "bad")
    (bad / "branch_right.onnx").write_bytes(b"definitely not a protobuf")
    _edit_manifest(bad, lambda d: d["graphs"]["right"].update(sha256=sha256_file(bad / "branch_right.onnx")))
    with pytest.raises(BundleError, match=r"branch_right\.onnx.*onnxruntime cannot load"):
        Policy.load(bad)


def test_int8_graphs_are_served_when_asked_and_present(tiny_int8_bundle, direct):
    from sncm.manifest import load_bundle_manifest

    manifest = load_bundle_manifest(tiny_int8_bundle)
    assert manifest.int8 is not None
    p8 = Policy.load(tiny_int8_bundle, RuntimeOptions(int8=True))
    p32 = Policy.load(tiny_int8_bundle, RuntimeOptions(int8=False))
    assert p8.int8 and not p32.int8 and p8.describe()["int8"]
    frames = road_frames(np.linspace(-0.5, 0.5, 8), seed=3)
    cmds = np.arange(8) % 4
    a8 = p8.act(frames, np.full(8, 3.0, np.float32), cmds)
    a32 = p32.act(frames, np.full(8, 3.0, np.float32), cmds)
    assert np.allclose(a32, direct.act(frames, [3.0] * 8, cmds), atol=1e-5)  # same fp32 graphs as tiny_bundle
    assert not np.array_equal(a8, a32)  # the int8 graphs really are other graphs
    assert np.abs(a8 - a32).max() <= max(0.1, 2 * manifest.int8.action_max_abs_diff)


@pytest.mark.parametrize("setting", ["true", "auto"])
def test_the_int8_setting_reaches_the_served_policy(tiny_int8_bundle, setting):
    import httpx

    from .conftest import serve, settings_for

    with serve(settings_for(tiny_int8_bundle, int8=setting)) as s, httpx.Client(base_url=s.url) as c:
        model = c.get("/monitor").json()["model"]
        assert model["int8"] is True and model["int8_check"]["passed"] is True
        # which precision was chosen, and what this CPU measured, where an OIP client looks
        params = c.get("/v2/models/sncm").json()["parameters"]
        assert params["precision"] == "int8" and params["int8_setting"] == setting
        assert params["int8_check_passed"] is True
        assert params["int8_check_steer_max_abs_diff"] <= params["int8_check_steer_bound"]
        assert 'int8="true"' in c.get("/metrics").text
        assert (
            c.post(
                "/act",
                content=road_frames([0.2])[0].tobytes(),
                params={"speed": 2, "command": "right"},
                headers={"Content-Type": "application/octet-stream"},
            ).status_code
            == 200
        )


def test_the_runner_exposes_intermediate_tensors_by_name(tiny_bundle):
    """sncm-visualize reads the first conv layer through the runner: extra perception outputs by name."""
    import onnx

    graph = onnx.load(str(tiny_bundle / "perception.onnx"))
    relu = next(n for n in graph.graph.node if n.op_type == "Relu").output[0]
    r = Policy.load(tiny_bundle, RuntimeOptions(extra_outputs=(relu,)))
    frames = road_frames([0.0, 0.3])
    acts, feats = r.perception_outputs(frames, np.zeros(2, np.float32), [relu, "features"])
    assert acts.ndim == 4 and acts.shape[0] == 2 and (acts >= 0).all()
    assert np.allclose(feats, Policy.load(tiny_bundle).features(frames, np.zeros(2, np.float32)), atol=1e-6)
    with pytest.raises(BundleError, match="no tensor named 'nope'"):
        Policy.load(tiny_bundle, RuntimeOptions(extra_outputs=("nope",)))
