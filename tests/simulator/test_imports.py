"""The simulator runs on numpy alone: no torch ever, and h5py / gymnasium / matplotlib only on demand."""

from __future__ import annotations

import subprocess
import sys

CODE = """
import sys
from sncm.simulator import Simulator
sim = Simulator("town02")
obs = sim.reset(seed=0, n_vehicles=2, n_pedestrians=2)
expert = sim.expert()
for _ in range(5):
    obs = sim.step(expert(obs))
assert obs.frame.shape == (88, 200, 3)
print(sorted(m for m in ("torch", "h5py", "gymnasium", "matplotlib", "PIL") if m in sys.modules))
"""


def test_simulating_imports_no_torch_and_no_optional_packages():
    out = subprocess.run(
        [sys.executable, "-c", CODE], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "[]"


CORE = """
import sys
from sncm.simulator.world import World
from sncm.simulator.expert import Expert
world = World("town01")
world.reset(seed=1, n_vehicles=3, n_pedestrians=3)
expert = Expert(world)
for _ in range(5):
    world.step(expert())
drawing = ("camera", "renderer", "solids", "texture", "show", "weather")
print(sorted(m for m in drawing if "sncm.simulator." + m in sys.modules))
"""


def test_the_simulation_core_runs_without_the_drawing_modules():
    out = subprocess.run(
        [sys.executable, "-c", CORE], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "[]"
