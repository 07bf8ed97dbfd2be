"""The bundle's graphs run where torch cannot be imported (as the service runs them)."""

import subprocess
import sys
import textwrap

import numpy as np
import torch

from sncm.frame import FRAME_SHAPE
from sncm.manifest import load_bundle_manifest
from sncm.training.checkpoint import load_checkpoint, model_from_checkpoint

CHILD = textwrap.dedent(
    """
    import importlib.abc, sys

    class BlockTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError(f"torch is blocked in this test ({name})")
            return None

    sys.meta_path.insert(0, BlockTorch())
    try:
        import torch  # noqa: F401
    except ImportError:
        pass
    else:
        raise SystemExit("the torch blocker did not work")

    import numpy as np
    from sncm.runtime import BundleRunner, RuntimeOptions

    bundle, inputs, out = sys.argv[1:4]
    data = np.load(inputs)
    runner = BundleRunner.load(bundle)
    actions = np.stack([runner.act(data["images"], data["speeds"], np.full(len(data["speeds"]), i)) for i in range(4)], 1)
    assert not any(m == "torch" or m.startswith("torch.") for m in sys.modules), "torch got imported"
    np.save(out, actions)
    print("ok", actions.shape)
    """
)


def test_graphs_run_with_torch_blocked(tiny_bundle, tiny_checkpoint, tmp_path):
    rng = np.random.default_rng(3)
    images = rng.integers(0, 256, size=(5, *FRAME_SHAPE), dtype=np.uint8)
    speeds = rng.uniform(0, 25, size=(5, 1)).astype(np.float32)
    np.savez(tmp_path / "in.npz", images=images, speeds=speeds)
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.run(
        [sys.executable, str(script), str(tiny_bundle), str(tmp_path / "in.npz"), str(tmp_path / "out.npy")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "ok (5, 4, 3)" in proc.stdout
    got = np.load(tmp_path / "out.npy")
    model = model_from_checkpoint(load_checkpoint(tiny_checkpoint))
    with torch.no_grad():
        want = model.forward_all(torch.from_numpy(images), torch.from_numpy(speeds)).numpy()
    assert np.abs(got - want).max() <= load_bundle_manifest(tiny_bundle).parity.tolerance
