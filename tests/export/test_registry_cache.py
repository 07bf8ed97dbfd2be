"""The exporter's shared registry (export/graphs.py): graphs exported with one registry for the
whole process are byte for byte the graphs each call's own registry gives, and one registry is
built instead of five (counted, not timed: a wall-clock comparison inside a parallel suite flaked)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SCRIPT = """
import sys
from pathlib import Path
from sncm.export import graphs
from sncm.training.checkpoint import load_checkpoint, model_from_checkpoint
from torch.onnx._internal.exporter import _registration
built = []
init = _registration.ONNXRegistry.__init__
def counted(self, *args, **kwargs):
    built.append(1)
    init(self, *args, **kwargs)
_registration.ONNXRegistry.__init__ = counted
model = model_from_checkpoint(load_checkpoint(Path(sys.argv[1])))
graphs.export_graphs(model, Path(sys.argv[2]))
print(len(built))
"""


def _export(checkpoint: Path, out: Path, shared: bool) -> int:
    out.mkdir()
    env = {**os.environ, "SNCM_EXPORT_SHARED_REGISTRY": "1" if shared else "0", "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(checkpoint), str(out)], capture_output=True, text=True, env=env
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return int(r.stdout.split()[-1])


def test_one_registry_per_process_writes_the_same_graphs(tiny_checkpoint, tmp_path):
    own = _export(tiny_checkpoint, tmp_path / "own", shared=False)
    shared = _export(tiny_checkpoint, tmp_path / "shared", shared=True)
    files = sorted(p.name for p in (tmp_path / "own").glob("*.onnx"))
    assert len(files) == 5
    for name in files:
        assert (tmp_path / "own" / name).read_bytes() == (tmp_path / "shared" / name).read_bytes(), name
    # each graph builds its torchlib registry (and one more of its own), or the process builds one
    assert own - shared == 4 and shared >= 1, (own, shared)
