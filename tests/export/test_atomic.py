"""A bundle appears whole or not at all; an existing one is replaced only with --force."""

import shutil

import pytest

from sncm.export import ExportConfig, ExportError, ParityError, export_bundle
from sncm.export.cli import main
from sncm.manifest import MANIFEST_FILE, load_bundle_manifest, sha256_file, verify_bundle_files


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.mark.slow
def test_failed_parity_leaves_nothing(tiny_checkpoint, tmp_path):
    out = tmp_path / "new_bundle"
    with pytest.raises(ParityError, match="above the tolerance") as exc:
        export_bundle(tiny_checkpoint, out, ExportConfig(tolerance=1e-12))
    assert "perception" in str(exc.value)  # names the graph that failed
    assert not out.exists()
    assert _leftovers(tmp_path) == []


def test_existing_bundle_is_refused_without_force(tiny_checkpoint, tiny_bundle):
    before = sha256_file(tiny_bundle / MANIFEST_FILE)
    with pytest.raises(ExportError, match="--force") as exc:
        export_bundle(tiny_checkpoint, tiny_bundle)
    assert str(tiny_bundle) in str(exc.value)
    assert sha256_file(tiny_bundle / MANIFEST_FILE) == before


@pytest.mark.slow
def test_failed_forced_export_keeps_the_old_bundle(tiny_checkpoint, tiny_bundle, tmp_path, capsys):
    old = shutil.copytree(tiny_bundle, tmp_path / "bundle")
    before = sha256_file(old / MANIFEST_FILE)
    rc = main([str(tiny_checkpoint), "--out", str(old), "--force", "--tolerance", "1e-12"])
    assert rc == 1
    assert "above the tolerance" in capsys.readouterr().err
    assert sha256_file(old / MANIFEST_FILE) == before
    verify_bundle_files(old, load_bundle_manifest(old))
    assert _leftovers(tmp_path) == []


@pytest.mark.slow
def test_forced_export_without_val_replaces_and_calibrates_on_the_prior(
    tiny_checkpoint, tiny_bundle, tmp_path, capsys
):
    old = shutil.copytree(tiny_bundle, tmp_path / "bundle")
    rc = main([str(tiny_checkpoint), "--out", str(old), "--force", "--version", "v-cli"])
    assert rc == 0
    assert "every sha256 matches" in capsys.readouterr().out
    m = load_bundle_manifest(old)
    assert m.model_version == "v-cli"
    assert m.drift.method == "prior_sampling" and m.parity.validation is None
    assert m.training["step"] == load_bundle_manifest(tiny_bundle).training["step"]
    verify_bundle_files(old, m)
    assert _leftovers(tmp_path) == []


def test_int8_without_val_is_refused_before_any_work(tiny_checkpoint, tmp_path):
    with pytest.raises(ExportError, match="--val"):
        export_bundle(tiny_checkpoint, tmp_path / "b", ExportConfig(int8=True))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("opset", [13, 99])
def test_unsupported_opset_is_refused_before_any_work(tiny_checkpoint, tmp_path, opset):
    # 13-15 would silently come out as 18 from the dynamo exporter; 99 is unknown to onnx.
    with pytest.raises(ExportError, match=f"opset {opset} is outside") as exc:
        export_bundle(tiny_checkpoint, tmp_path / "b", ExportConfig(opset=opset))
    assert "--opset" in str(exc.value)
    assert list(tmp_path.iterdir()) == []
