"""The reference takes the vehicle and the control period from the demonstrations' files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from sncm import cil
from sncm.errors import DatasetError
from sncm.monitor import MonitorReference, PassageRules
from sncm.monitor.demonstrations import (
    VEHICLE_ATTRS,
    pack_demonstrations,
    read_demonstrations,
    reference_from,
)


def write(folder, name: str, attrs: dict | None, frames: int = 200) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    t = np.zeros((frames, cil.N_TARGETS), np.float32)
    t[:, cil.GAME_TIME] = np.arange(frames) * 50.0  # a 20 Hz recording
    t[:, cil.COMMAND] = 2
    t[:, cil.SPEED_KMH] = 18.0
    t[:, cil.STEER] = t[:, cil.STEER_NOISE] = -0.2
    with h5py.File(folder / name, "w") as h:
        h[cil.TARGETS_KEY] = t
        h["rgb"] = np.zeros((1, 88, 200, 3), np.uint8)
        for k, v in (attrs or {}).items():
            h.attrs[k] = v


VAN = dict(zip(VEHICLE_ATTRS, (3.3, 30.0, 0.05), strict=True))


def test_the_demonstrations_vehicle_and_period_go_into_the_reference(tmp_path):
    write(tmp_path / "van", "data_00000.h5", VAN)
    write(tmp_path / "van", "data_00001.h5", VAN)
    ref = reference_from(tmp_path / "van")
    assert (ref.rules.wheelbase, ref.rules.max_steer_deg, ref.rules.frame_s) == (3.3, 30.0, 0.05)
    assert ref.vehicle_source == "demonstrations"
    assert ref.source["episodes"] == 2  # 50 ms steps are one episode per file, not one per frame
    # the packed targets keep the vehicle; the manifest's JSON round-trips the typed reference
    pack_demonstrations(tmp_path / "van", tmp_path / "van.npz")
    assert read_demonstrations(tmp_path / "van.npz").vehicle == (3.3, 30.0, 0.05)
    assert MonitorReference.model_validate(ref.to_json()) == ref


def test_demonstrations_that_do_not_say_keep_the_defaults_and_say_so(tmp_path):
    write(tmp_path / "old", "data_00000.h5", None)
    ref = reference_from(tmp_path / "old")
    d = PassageRules()
    assert (ref.rules.wheelbase, ref.rules.max_steer_deg, ref.rules.frame_s) == (
        d.wheelbase,
        d.max_steer_deg,
        d.frame_s,
    )
    assert ref.vehicle_source == "default"


def test_files_naming_different_vehicles_or_some_none_are_refused(tmp_path):
    write(tmp_path / "mixed", "data_00000.h5", VAN)
    write(tmp_path / "mixed", "data_00001.h5", None)
    with pytest.raises(DatasetError, match="some demonstration files name their vehicle"):
        read_demonstrations(tmp_path / "mixed")
    write(tmp_path / "two", "data_00000.h5", VAN)
    write(tmp_path / "two", "data_00001.h5", {**VAN, "vehicle_wheelbase_m": 2.7})
    with pytest.raises(DatasetError, match="different vehicles"):
        read_demonstrations(tmp_path / "two")


def test_a_format_4_manifest_reference_without_its_format_is_refused_and_format_3_is_upgraded(tmp_path):
    write(tmp_path / "van", "data_00000.h5", VAN)
    raw = reference_from(tmp_path / "van").to_json()
    old = {k: v for k, v in raw.items() if k not in ("format", "vehicle_source")}
    old["rules"] = {k: v for k, v in old["rules"].items() if k not in ("stuck_after_frames", "one_stop_once")}
    up = MonitorReference.model_validate(old)
    assert up.vehicle_source == "default" and up.rules.stuck_after_frames == -1 and not up.rules.one_stop_once
    with pytest.raises(ValueError, match="format"):
        MonitorReference.model_validate({**raw, "format": 7})
