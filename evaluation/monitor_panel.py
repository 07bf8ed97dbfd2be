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

Bundles are made by ``benchmarks/monitor_panel.sh`` under ``runs/panel/bundles/<bundle>``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

DEV, HELD_OUT = "dev", "held_out"
HELD_OUT_2 = "held_out_2"  # an entry's part in the second split's held-out part (see the module doc)
HELD_OUT_3 = "held_out_3"  # ... in the third split's (development in the second)
HELD_OUT_4 = "held_out_4"  # ... in the fourth split's
HELD_OUT_CONDITIONS = ("new_town",)  # held out for every entry in the first split
SPLIT = 4  # the split reports use by default (1: the first panel's; 2: the heading redesign's; 3: the heading
# holes'; 4: one stop once and the combined signal)


@dataclass(frozen=True)
class PanelEntry:
    name: str
    bundle: str  # folder under the panel's bundles/
    part: str  # DEV or HELD_OUT (the new town is held out whatever this says)
    fault: str | None = None
    corl: bool = True  # drive the CoRL2017 stream too
    hours: bool = False  # drive the long healthy streams (time between false alarms)
    int8: bool = False  # serve the bundle's int8 graphs (SNCM_INT8=true: refused unless they check out)

    def to_dict(self) -> dict:
        return asdict(self)

    def part_of(self, condition: str, split: int = SPLIT) -> str:
        """DEV or HELD_OUT for a cell of this entry in ``condition`` under ``split``."""
        if split == 4:
            return HELD_OUT if self.part == HELD_OUT_4 else DEV
        if self.part == HELD_OUT_4:
            raise ValueError(f"{self.name} is in the fourth split only")
        if split == 3:
            return HELD_OUT if self.part == HELD_OUT_3 else DEV
        if self.part == HELD_OUT_3:
            raise ValueError(f"{self.name} is in the third split only")
        if split == 2:
            return HELD_OUT if self.part == HELD_OUT_2 else DEV
        if self.part == HELD_OUT_2:
            raise ValueError(f"{self.name} is not in the first split")
        return HELD_OUT if condition in HELD_OUT_CONDITIONS else self.part


PANEL: tuple[PanelEntry, ...] = (
    PanelEntry("sncm-s0", "sncm-s0", DEV),
    PanelEntry("sncm-s0-300", "sncm-s0-300", DEV),
    PanelEntry("sncm-s0-600", "sncm-s0-600", DEV),
    PanelEntry("cil-s0", "cil-s0", DEV, corl=False),
    PanelEntry("blind-sncm-s0", "blind-sncm-s0", DEV),
    # the long healthy streams (time between false alarms) and the new-weather probes that are their truth
    PanelEntry("sncm-s0-hours", "sncm-s0", DEV, corl=False, hours=True),
    PanelEntry("blur", "sncm-s0", DEV, fault="blur", corl=False),
    PanelEntry("blackout", "sncm-s0", DEV, fault="blackout", corl=False),
    PanelEntry("sncm-s1", "sncm-s1", HELD_OUT),
    PanelEntry("sncm-s1-int8", "sncm-s1-int8", HELD_OUT, corl=False, int8=True),
    PanelEntry("blind-sncm-s1", "blind-sncm-s1", HELD_OUT),
    PanelEntry("frozen", "sncm-s0", HELD_OUT, fault="frozen", corl=False),
    PanelEntry("exposure", "sncm-s0", HELD_OUT, fault="exposure", corl=False),
    PanelEntry("shift", "sncm-s0", HELD_OUT, fault="shift", corl=False),
    PanelEntry("occlusion", "sncm-s0", HELD_OUT, fault="occlusion", corl=False),
    # the second split's held-out part (see the module doc)
    PanelEntry("sncm-s2", "sncm-s2", HELD_OUT_2),
    PanelEntry("sncm-s2-600", "sncm-s2-600", HELD_OUT_2, corl=False),
    PanelEntry("cil-s1", "cil-s1", HELD_OUT_2, corl=False),
    PanelEntry("blind-sncm-s2", "blind-sncm-s2", HELD_OUT_2),
    PanelEntry("noise", "sncm-s2", HELD_OUT_2, fault="noise", corl=False),
    PanelEntry("darken", "sncm-s2", HELD_OUT_2, fault="darken", corl=False),
    # the third split's held-out part (see the module doc)
    PanelEntry("sncm-s3", "sncm-s3", HELD_OUT_3),
    PanelEntry("sncm-s3-600", "sncm-s3-600", HELD_OUT_3, corl=False),
    PanelEntry("cil-s2", "cil-s2", HELD_OUT_3, corl=False),
    PanelEntry("blind-sncm-s3", "blind-sncm-s3", HELD_OUT_3),
    PanelEntry("pixelate", "sncm-s3", HELD_OUT_3, fault="pixelate", corl=False),
    PanelEntry("tilt", "sncm-s3", HELD_OUT_3, fault="tilt", corl=False),
    PanelEntry("best-hours", "best", HELD_OUT_3, corl=False, hours=True),
    # the fourth split's held-out part (see the module doc)
    PanelEntry("sncm-s4", "sncm-s4", HELD_OUT_4),
    PanelEntry("sncm-s4-600", "sncm-s4-600", HELD_OUT_4, corl=False),
    PanelEntry("cil-s3", "cil-s3", HELD_OUT_4, corl=False),
    PanelEntry("blind-sncm-s4", "blind-sncm-s4", HELD_OUT_4),
    PanelEntry("bgr", "sncm-s4", HELD_OUT_4, fault="bgr", corl=False),
    PanelEntry("lag", "sncm-s4", HELD_OUT_4, fault="lag", corl=False),
    PanelEntry("best3", "best3", HELD_OUT_4),
    PanelEntry("best3-hours", "best3", HELD_OUT_4, corl=False, hours=True),
)


def entry(name: str, panel: tuple[PanelEntry, ...] = PANEL) -> PanelEntry:
    for e in panel:
        if e.name == name:
            return e
    raise ValueError(f"no panel entry {name!r}; entries: {', '.join(e.name for e in panel)}")


def load_panel(path) -> tuple[PanelEntry, ...]:
    """Panel entries from a JSON list of objects with PanelEntry's fields (a reduced panel)."""
    import json
    from pathlib import Path

    try:
        rows = json.loads(Path(path).read_text())
        return tuple(PanelEntry(**r) for r in rows)
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f"cannot read the panel file {path}: {exc}") from None
