"""Recorded demonstrations (CIL HDF5 folders) read for the reference: targets, episodes, the vehicle.

Only each file's ``targets`` and attributes are read (no images). A recorder that knows its vehicle
writes ``vehicle_wheelbase_m``, ``vehicle_max_steer_deg`` and ``control_period_s`` as file attributes
(``sncm-sim collect`` does); the reference then integrates the heading change with that vehicle and
period. Files that do not say keep the embedded simulator's car (``PassageRules``' defaults) and the
reference says so (``vehicle_source: "default"``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sncm.errors import DatasetError
from sncm.monitor.reference import build_reference
from sncm.monitor.reference_config import ReferenceConfig
from sncm.monitor.rules import PassageRules
from sncm.monitor.schema import MonitorReference

VEHICLE_ATTRS = ("vehicle_wheelbase_m", "vehicle_max_steer_deg", "control_period_s")


@dataclass(frozen=True)
class Demonstrations:
    targets: np.ndarray  # (N, 28) CIL targets, in file order
    files: list[str]  # relative to the folder
    vehicle: tuple[float, float, float] | None  # (wheelbase [m], max steer [deg], control period [s])


def _vehicle_of(attrs_by_file: dict[str, tuple | None]) -> tuple[float, float, float] | None:
    """The one vehicle every file names, None when none names one; DatasetError when they differ."""
    named = {f: v for f, v in attrs_by_file.items() if v is not None}
    if not named:
        return None
    if len(named) != len(attrs_by_file):
        missing = sorted(set(attrs_by_file) - set(named))[:3]
        raise DatasetError(
            f"some demonstration files name their vehicle and some do not ({', '.join(missing)} do not)"
        )
    values = set(named.values())
    if len(values) > 1:
        raise DatasetError(f"demonstration files name different vehicles: {sorted(values)}")
    return values.pop()


def read_demonstrations(folder) -> Demonstrations:
    """Every ``data_*.h5`` file's targets under ``folder`` (recursively, in name order) with their
    vehicle; ``DatasetError`` naming the file that cannot be read. ``folder`` may also be the ``.npz``
    that ``pack_demonstrations`` wrote."""
    import h5py

    from sncm import cil

    folder = Path(folder)
    if folder.suffix == ".npz" and folder.is_file():
        try:
            with np.load(folder) as z:
                vehicle = tuple(float(x) for x in z["vehicle"]) if "vehicle" in z.files else None
                return Demonstrations(
                    np.asarray(z["targets"], np.float32), [str(x) for x in z["files"]], vehicle
                )
        except (OSError, KeyError, ValueError) as exc:
            raise DatasetError(f"cannot read the packed demonstrations {folder.name}: {exc}") from None
    files = sorted(folder.rglob(cil.FILE_GLOB))
    if not files:
        raise DatasetError(f"no {cil.FILE_GLOB} files under {folder}")
    parts, attrs = [], {}
    for f in files:
        try:
            with h5py.File(f, "r") as h:
                parts.append(np.asarray(h[cil.TARGETS_KEY][:], dtype=np.float32))
                have = [k in h.attrs for k in VEHICLE_ATTRS]
                attrs[f.name] = tuple(float(h.attrs[k]) for k in VEHICLE_ATTRS) if all(have) else None
        except (OSError, KeyError) as exc:
            raise DatasetError(f"cannot read {cil.TARGETS_KEY!r} of {f.name}: {exc}") from None
    return Demonstrations(
        np.concatenate(parts), [str(f.relative_to(folder)) for f in files], _vehicle_of(attrs)
    )


def pack_demonstrations(folder, path) -> int:
    """The targets (and vehicle) of the demonstrations under ``folder`` into one compressed ``.npz``
    that ``read_demonstrations`` reads as it reads the folder; returns the frame count."""
    d = read_demonstrations(folder)
    extra = {} if d.vehicle is None else {"vehicle": np.array(d.vehicle)}
    np.savez_compressed(path, targets=d.targets, files=np.array(d.files), **extra)
    return len(d.targets)


def episodes_from_targets(targets: np.ndarray, dt_ms: float = 100.0) -> list[dict[str, np.ndarray]]:
    """Split CIL targets (N, 28), in file order, into episodes where the game time does not advance
    by one step of ``dt_ms``; returns the arrays ``build_reference`` reads (commands as branch indices)."""
    from sncm import cil
    from sncm.commands import from_cil_code
    from sncm.frame import KMH_PER_MS

    t = targets[:, cil.GAME_TIME].astype(np.float64)
    cut = np.flatnonzero(np.abs(np.diff(t) - dt_ms) > dt_ms / 2) + 1
    out = []
    codes = {int(c): int(from_cil_code(int(c))) for c in np.unique(targets[:, cil.COMMAND])}
    for part in np.split(np.arange(len(targets)), cut):
        if len(part) == 0:
            continue
        rows = targets[part]
        ep = {
            "command": np.array([codes[int(c)] for c in rows[:, cil.COMMAND]], dtype=np.int64),
            "steer": rows[:, cil.STEER].astype(np.float64),
            "applied": rows[:, cil.STEER_NOISE].astype(np.float64),
            "speed": rows[:, cil.SPEED_KMH].astype(np.float64) / KMH_PER_MS,
            "noise": rows[:, cil.NOISE_FLAG] > 0.5,
        }
        ox, oy = rows[:, cil.ORIENT_X].astype(np.float64), rows[:, cil.ORIENT_Y].astype(np.float64)
        if np.all(np.hypot(ox, oy) > 0.5):  # recorded orientation (a unit forward vector): the route hint's
            ep["heading"] = np.arctan2(oy, ox)  # tolerance is calibrated on it; zeros: not recorded
        out.append(ep)
    return out


def reference_from(
    folder, rules: PassageRules | None = None, cfg: ReferenceConfig | None = None
) -> MonitorReference:
    """The monitor's reference built from the recorded demonstrations in ``folder`` (what
    ``sncm-export --reference`` stores as the manifest's ``monitor``); the vehicle and control period
    are the demonstrations' where their files say."""
    d = read_demonstrations(folder)
    rules = rules or PassageRules()
    if d.vehicle is not None:
        wheelbase, max_steer, period = d.vehicle
        rules = replace(rules, wheelbase=wheelbase, max_steer_deg=max_steer, frame_s=period)
    episodes = episodes_from_targets(d.targets, dt_ms=rules.frame_s * 1000.0)
    source = {
        "folder": Path(folder).name,
        "files": len(d.files),
        "frames": int(len(d.targets)),
        "episodes": len(episodes),
    }
    vehicle_source = "default" if d.vehicle is None else "demonstrations"
    return build_reference(
        episodes, rules, cfg or ReferenceConfig(), source=source, vehicle_source=vehicle_source
    )
