"""Broken bundles are refused with a message naming the file; broken checkpoints too."""

import json
import shutil

import pytest

from sncm.errors import BundleError, CheckpointError, DatasetError
from sncm.export import ExportConfig, export_bundle
from sncm.export.cli import main
from sncm.manifest import MANIFEST_FILE, graph_file, load_bundle_manifest, sha256_file, verify_bundle_files
from sncm.runtime import BundleRunner


@pytest.fixture()
def bundle(tiny_bundle, tmp_path):
    """A private copy of the shared bundle, free to break."""
    return shutil.copytree(tiny_bundle, tmp_path / "bundle")


def _edit_manifest(bundle, fn):
    path = bundle / MANIFEST_FILE
    raw = json.loads(path.read_text())
    fn(raw)
    path.write_text(json.dumps(raw))


def test_corrupted_graph_is_refused_by_hash(bundle):
    path = bundle / graph_file("left")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(BundleError, match="sha256 mismatch") as exc:
        BundleRunner.load(bundle)
    # the runner names the file inside the bundle, never the host's absolute path (its errors reach clients)
    assert path.name in str(exc.value) and str(path.parent) not in str(exc.value)


def test_corrupted_graph_with_matching_hash_is_refused_by_onnxruntime(bundle):
    path = bundle / graph_file("perception")
    path.write_bytes(path.read_bytes()[:5000])  # truncated, and the manifest updated to match
    _edit_manifest(bundle, lambda m: m["graphs"]["perception"].update(sha256=sha256_file(path)))
    with pytest.raises(BundleError, match="onnxruntime cannot load") as exc:
        BundleRunner.load(bundle)
    assert path.name in str(exc.value) and str(path.parent) not in str(exc.value)


def test_missing_branch_file_is_refused(bundle):
    path = bundle / graph_file("straight")
    path.unlink()
    with pytest.raises(BundleError, match="missing") as exc:
        verify_bundle_files(bundle, load_bundle_manifest(bundle))
    assert str(path) in str(exc.value)


def test_manifest_without_a_branch_is_refused(bundle):
    _edit_manifest(bundle, lambda m: m["graphs"].pop("right"))
    with pytest.raises(BundleError, match=r"missing \['right'\]") as exc:
        load_bundle_manifest(bundle)
    assert MANIFEST_FILE in str(exc.value)


def test_wrong_hash_in_manifest_is_refused(bundle):
    _edit_manifest(bundle, lambda m: m["graphs"]["follow_lane"].update(sha256="0" * 64))
    with pytest.raises(BundleError, match="sha256 mismatch") as exc:
        verify_bundle_files(bundle, load_bundle_manifest(bundle))
    assert graph_file("follow_lane") in str(exc.value)


def test_unknown_format_version_is_refused(bundle):
    _edit_manifest(bundle, lambda m: m.update(format_version=99))
    with pytest.raises(BundleError, match="unknown format_version 99") as exc:
        load_bundle_manifest(bundle)
    assert str(bundle / MANIFEST_FILE) in str(exc.value)


def test_inspect_verifies_hashes(bundle, capsys):
    assert main(["inspect", str(bundle)]) == 0
    out = capsys.readouterr().out
    assert "every sha256 matches" in out and "D_B threshold" in out
    path = bundle / graph_file("right")
    path.write_bytes(path.read_bytes() + b"\0")
    assert main(["inspect", str(bundle)]) == 1
    err = capsys.readouterr().err
    assert "sha256 mismatch" in err and str(path) in err


def test_truncated_checkpoint_gives_a_clear_error(tiny_checkpoint, tmp_path, capsys):
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(tiny_checkpoint.read_bytes()[:100_000])
    with pytest.raises(CheckpointError, match="truncated") as exc:
        export_bundle(bad, tmp_path / "out")
    assert str(bad) in str(exc.value)
    assert not (tmp_path / "out").exists()
    assert main([str(bad), "--out", str(tmp_path / "out")]) == 1
    assert "truncated" in capsys.readouterr().err


def test_bad_validation_file_is_named_and_nothing_written(tiny_checkpoint, tmp_path):
    val = tmp_path / "val"
    val.mkdir()
    (val / "data_00000.h5").write_bytes(b"not an hdf5 file")
    with pytest.raises(DatasetError) as exc:
        export_bundle(tiny_checkpoint, tmp_path / "out", ExportConfig(val_dir=val))
    assert str(val / "data_00000.h5") in str(exc.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["val"]


@pytest.mark.parametrize("name", ["../outside.onnx", "/etc/passwd", "sub/perception.onnx", "..", "a\\b.onnx"])
def test_graph_file_names_must_be_plain_names_inside_the_bundle(bundle, name):
    _edit_manifest(bundle, lambda m: m["graphs"]["perception"].update(file=name))
    with pytest.raises(BundleError, match="plain file name inside the bundle"):
        load_bundle_manifest(bundle)


def test_int8_graph_file_names_are_checked_too(tiny_int8_bundle, tmp_path):
    import shutil

    bundle = tmp_path / "b"
    shutil.copytree(tiny_int8_bundle, bundle)
    _edit_manifest(bundle, lambda m: m["int8"]["graphs"]["left"].update(file="../../x.onnx"))
    with pytest.raises(BundleError, match="plain file name"):
        load_bundle_manifest(bundle)
