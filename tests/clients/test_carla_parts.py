"""The CARLA agent's pure parts: BGRA -> RGB crop/resize, RoadOption -> command with stretching,
action -> VehicleControl fields, route tracking. (No CARLA server runs here; see clients/README.md.)"""

from __future__ import annotations

import numpy as np
import pytest

from sncm.clients.agent import Action
from sncm.clients.carla_agent import (
    CIL_CROP_ROWS,
    RouteTracker,
    bgra_to_rgb,
    cil_frame,
    commands_from_road_options,
    control_fields,
    frame_from_bgra,
    stretch_turn_commands,
    time_budget_s,
)
from sncm.commands import Command
from sncm.errors import UnknownCommandError

F, L, R, S = Command.FOLLOW_LANE, Command.LEFT, Command.RIGHT, Command.STRAIGHT


def test_bgra_becomes_rgb():
    bgra = np.zeros((2, 3, 4), np.uint8)
    bgra[..., 0], bgra[..., 1], bgra[..., 2], bgra[..., 3] = 10, 20, 30, 255  # B, G, R, A
    rgb = bgra_to_rgb(bgra.tobytes(), 2, 3)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    assert (rgb[..., 0] == 30).all() and (rgb[..., 1] == 20).all() and (rgb[..., 2] == 10).all()
    with pytest.raises(ValueError, match="24 bytes"):
        bgra_to_rgb(b"\x00" * 23, 2, 3)


def test_the_cil_crop_keeps_rows_115_to_510_and_resizes_to_88x200():
    img = np.zeros((600, 800, 3), np.uint8)
    img[: CIL_CROP_ROWS[0]] = (255, 0, 0)  # sky band CIL cut away
    img[CIL_CROP_ROWS[1] :] = (0, 0, 255)  # bonnet band cut away
    img[CIL_CROP_ROWS[0] : CIL_CROP_ROWS[1], :400] = (0, 200, 0)
    img[CIL_CROP_ROWS[0] : CIL_CROP_ROWS[1], 400:] = (200, 200, 200)
    out = cil_frame(img)
    assert out.shape == (88, 200, 3) and out.dtype == np.uint8
    assert (out[:, :95] == (0, 200, 0)).all() and (out[:, 105:] == (200, 200, 200)).all()
    assert not (out[..., 0] == 255).any() and not (out[..., 2] == 255).any()
    full = cil_frame(img, crop_rows=None)
    assert (full[0, 0] == (255, 0, 0)).all()
    with pytest.raises(ValueError, match="crop rows"):
        cil_frame(img[:400])


def test_frame_from_a_carla_buffer():
    bgra = np.zeros((600, 800, 4), np.uint8)
    bgra[..., 2] = 240  # red
    out = frame_from_bgra(bgra.tobytes())
    assert out.shape == (88, 200, 3) and (out[..., 0] == 240).all() and (out[..., 1:] == 0).all()


def test_road_options_map_to_commands():
    class RoadOption:  # mirrors agents.navigation.local_planner.RoadOption's names and values
        def __init__(self, name, value):
            self.name, self.value = name, value

    opts = [
        RoadOption("LANEFOLLOW", 4),
        RoadOption("LEFT", 1),
        "RIGHT",
        3,
        -1,
        RoadOption("CHANGELANELEFT", 5),
    ]
    assert commands_from_road_options(opts) == [F, L, R, S, F, F]
    with pytest.raises(UnknownCommandError):
        commands_from_road_options([7])


def test_turn_commands_are_stretched_before_and_after_the_junction():
    cmds = [F] * 20 + [L] * 3 + [F] * 20  # waypoints 2 m apart; LEFT only inside the junction
    out = stretch_turn_commands(cmds, before_m=10.0, after_m=4.0)
    first = out.index(L)
    last = len(out) - 1 - out[::-1].index(L)
    assert first == 20 - 5 and last == 22 + 2  # 10 m = 5 waypoints before, 4 m = 2 after
    assert all(c is F for c in out[:first]) and all(c is F for c in out[last + 1 :])
    assert stretch_turn_commands([F, F, F], before_m=50.0) == [F, F, F]


def test_stretching_never_overwrites_another_junction_and_uses_real_distances():
    cmds = [F, F, R, R, F, F, S, F, F]
    dist = [0, 5, 10, 12, 14, 16, 18, 30, 31]
    out = stretch_turn_commands(cmds, dist, before_m=6.0, after_m=3.0)
    # R reaches back 5 m and on 2 m; S's lead-in (4 m back) then wins over R's tail, and no turn overwrites another
    assert out == [F, R, R, R, S, S, S, F, F]
    with pytest.raises(ValueError, match="distances"):
        stretch_turn_commands(cmds, dist[:-1])
    with pytest.raises(ValueError, match="decrease"):
        stretch_turn_commands([F, L], [5.0, 1.0])


def test_vehicle_control_fields():
    fields = control_fields(Action(-0.25, 0.7, 0.0))
    assert fields == {
        "steer": -0.25,
        "throttle": 0.7,
        "brake": 0.0,
        "hand_brake": False,
        "reverse": False,
        "manual_gear_shift": False,
    }
    assert control_fields(Action(2.0, -1.0, 3.0))["steer"] == 1.0  # clipped to CARLA's ranges


def test_route_tracker_moves_forward_only():
    xy = np.stack([np.arange(10) * 2.0, np.zeros(10)], axis=1)
    tracker = RouteTracker(xy, [F] * 6 + [L] * 4)
    assert tracker.update(0.2, 0.5) is F and tracker.index == 0
    assert tracker.update(12.1, 0.0) is L and tracker.index == 6
    assert tracker.update(0.0, 0.0) is L and tracker.index == 6  # never back
    assert tracker.remaining_m() == pytest.approx(6.0)
    assert time_budget_s(100.0) == pytest.approx(100 / (10 / 3.6) + 10)
