"""The monitor evaluation's panel and its split into a development part and a held-out part.

Written down before the first held-out figure (commit "monitor evaluation: the panel, its split"):
the monitor's design (statistic, intervals' coverage and margin, window, alarm rule) is chosen on
the **development** cells only; the **held-out** cells are scored once, with the design frozen.

- development: the seed-0 runs (SNCM at steps 300, 600 and 1800, CIL at 900, the command-blind twin
  of SNCM 1800) in the training town (``training``, and ``new_weather`` for the hours), and two
  camera faults (``blur``, ``blackout``) on SNCM seed 0 at step 1800;
- held out: the seed-1 run (SNCM at step 600, its int8 twin, its command-blind twin) in every
  condition; the four other faults (``frozen``, ``exposure``, ``shift``, ``occlusion``); and the
  **new town** (``new_town`` condition) of every policy, the development ones included.

(Sized to 2 cores: fp32 training here runs ~1 step/s and a junction probe takes 2-4 s, so the panel
has one seed-1 run, no CIL checkpoint at 600, CoRL streams for the SNCM runs and blind twins only, and
60 probes per fault; entries were cut for time before any of their figures existed.)

**The second split** (2026-12-20, written before any figure of its entries, for the redesign that
adds the implied heading change to the passage features): every cell of the first panel is
development (its held-out part included: its figures were seen when the design changed), and the
held-out part is new entries only, in every condition: SNCM seed 2 at steps 600 and 1200, CIL seed 1
at 900, the command-blind twin of SNCM seed 2 at 1200, and two faults not used before (``noise``,
``darken``) on SNCM seed 2 at 1200. ``SPLIT`` says which split a report uses.

**The third split** (2026-12-20, written before any figure of its entries, for the design that adds
heading holes; chosen on the second panel's development part after the second held-out part had
shown that its misses were corners, so that part cannot judge it): every entry above is
development, and the held-out part is new entries only, in every condition: SNCM seed 3 at steps 600
and 1800, CIL seed 2 at 900, the command-blind twin of SNCM seed 3 at 1800, two faults not used
before (``pixelate``: the frame at a quarter of its resolution; ``tilt``: the camera pitched, the
picture moved up 12 rows) on SNCM seed 3 at 1800, and the hours (the time between false alarms, and
the new-weather probes that are their truth) of the project's best policy (``best``: the NoCrash
recipe's bundle, benchmarks/results/nocrash/). ``SPLIT`` turns to 3 when those entries are driven.

**The fourth split** (2026-12-21, written before any figure of its entries, for the design that
counts one stop once and adds the combined signal; chosen on every entry above, all development
now): held out are new entries only, in every condition — SNCM seed 4 at steps 600 and 1800, CIL
seed 3 at 900, the command-blind twin of SNCM seed 4 at 1800, two faults not used before (``bgr``:
the red and blue channels swapped; ``lag``: the frame from 0.5 s before) on SNCM seed 4 at 1800, and
the project's best policy now (NoCrash recipe version 3's final checkpoint, ``best3``), exported like
every other panel bundle (its reference from the panel's recording, not from its recipe's 16
validation episodes, so every held-out entry is judged against the reference the design was chosen
with): its junction test in both towns and its CoRL stream (``best3``, so its training-condition
hours have a truth), and its hours (``best3-hours``). ``SPLIT`` is 4 since they were driven (2026-12-21).

Bundles are made by ``experiments/monitor_panel.toml`` (its export stages: ``<stage>/bundles/<bundle>``).

The entries and the splits are data, ``panels/grid.toml`` beside this module (``load_panel`` reads it,
or another panel file of the same form: TOML, or a JSON list of entries for a reduced panel).
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

DEV, HELD_OUT = "dev", "held_out"
PANEL_PACKAGE, GRID_PANEL, NETWORK_PANEL = "sncm.evaluation", "panels/grid.toml", "panels/network.toml"


@dataclass(frozen=True)
class Split:
    """Split N holds out the entries of part ``held_out_part`` (and, in the first, every entry's cells
    in ``held_out_conditions``); earlier parts are development, later ones are not in it."""

    number: int
    held_out_part: str
    held_out_conditions: tuple[str, ...] = ()
    written: str = ""


@dataclass(frozen=True)
class PanelEntry:
    name: str
    bundle: str  # folder under the panel's bundles/
    part: str  # DEV, or the held-out part of the split that holds it out
    fault: str | None = None
    corl: bool = True  # drive the CoRL2017 stream too
    hours: bool = False  # drive the long healthy streams (time between false alarms)
    int8: bool = False  # serve the bundle's int8 graphs (SNCM_INT8=true: refused unless they check out)
    vehicle: str = "car"  # the ego vehicle it is recorded, trained and driven with (sncm.simulator)
    dt: float = 0.1  # [s] its control period (0.05: 20 Hz, driven with timestamps)

    def to_dict(self) -> dict:
        d = asdict(self)
        if self.vehicle == "car" and self.dt == 0.1:  # the grid panel's entries, as their records hold them
            del d["vehicle"], d["dt"]
        return d

    def part_of(
        self, condition: str, split: int | None = None, splits: tuple[Split, ...] | None = None
    ) -> str:
        """DEV or HELD_OUT for a cell of this entry in ``condition`` under ``split`` (the panel's
        default split when None); ValueError when the entry is not in that split."""
        splits = splits or SPLITS
        number = DEFAULT_SPLIT if split is None else split
        order = {s.held_out_part: s.number for s in splits}
        if number not in {s.number for s in splits}:
            raise ValueError(f"no split {number}; splits: {sorted(s.number for s in splits)}")
        mine = order.get(self.part, 0)  # DEV (or a part no split holds out): development in every split
        if mine > number:
            raise ValueError(f"{self.name} is held out in split {mine}, not in split {number}")
        this = next(s for s in splits if s.number == number)
        held = condition in this.held_out_conditions or _town(condition) in this.held_out_conditions
        return HELD_OUT if mine == number or held else DEV


def _town(condition: str) -> str | None:
    """The town of a protocol condition (a split may hold out a town: every condition in it)."""
    from sncm.evaluation.protocol import condition as lookup

    try:
        return lookup(condition).town
    except ValueError:
        return None


@dataclass(frozen=True)
class Panel:
    entries: tuple[PanelEntry, ...]
    splits: tuple[Split, ...]
    default_split: int
    drive: dict = None  # the file's [drive] table: the streams' conditions (monitor_drive.StreamPlan)


def read_panel(path=None) -> Panel:
    """A panel file (TOML with ``[[entry]]`` and ``[[split]]`` tables); the grid panel when None, a
    packaged panel by name (``panels/network.toml``)."""
    try:
        if path is None or (str(path).startswith("panels/") and not Path(path).exists()):
            text = resources.files(PANEL_PACKAGE).joinpath(str(path or GRID_PANEL)).read_text()
        else:
            text = Path(path).read_text()
        data = tomllib.loads(text)
        splits = tuple(
            Split(**{**s, "held_out_conditions": tuple(s.get("held_out_conditions", ()))})
            for s in data.get("split", [])
        )
        entries = tuple(PanelEntry(**e) for e in data.get("entry", []))
        return Panel(
            entries,
            splits,
            int(data.get("default_split", max((s.number for s in splits), default=1))),
            dict(data.get("drive", {})),
        )
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f"cannot read the panel file {path or GRID_PANEL}: {exc}") from None


_GRID = read_panel()
PANEL: tuple[PanelEntry, ...] = _GRID.entries
SPLITS: tuple[Split, ...] = _GRID.splits
DEFAULT_SPLIT: int = _GRID.default_split
SPLIT = DEFAULT_SPLIT  # the split reports use by default


def entry(name: str, panel: tuple[PanelEntry, ...] = PANEL) -> PanelEntry:
    for e in panel:
        if e.name == name:
            return e
    raise ValueError(f"no panel entry {name!r}; entries: {', '.join(e.name for e in panel)}")


def load_panel(path) -> tuple[PanelEntry, ...]:
    """Panel entries from a file: TOML as ``panels/grid.toml``, or a JSON list of objects with
    PanelEntry's fields (a reduced panel)."""
    if Path(path).suffix == ".toml":
        return read_panel(path).entries
    try:
        rows = json.loads(Path(path).read_text())
        return tuple(PanelEntry(**r) for r in rows)
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f"cannot read the panel file {path}: {exc}") from None
