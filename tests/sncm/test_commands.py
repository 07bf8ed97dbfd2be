import pytest

from sncm.commands import COMMAND_NAMES, Command, from_cil_code, from_road_option, parse_command
from sncm.errors import UnknownCommandError


def test_branch_index_is_cil_code_minus_two():
    for name, code in zip(COMMAND_NAMES, (2, 3, 4, 5), strict=True):
        cmd = from_cil_code(code)
        assert cmd.label == name
        assert int(cmd) == code - 2
        assert cmd.cil_code == code


def test_reach_goal_is_follow_lane_not_right():
    # COiLTRAiNE's code - 2 would make 0 into index -2, i.e. the right branch.
    assert from_cil_code(0) is Command.FOLLOW_LANE
    assert from_cil_code(0.0) is Command.FOLLOW_LANE


def test_float_codes_from_hdf5():
    assert from_cil_code(3.0) is Command.LEFT
    with pytest.raises(UnknownCommandError):
        from_cil_code(3.5)


@pytest.mark.parametrize("bad", [1, 6, -1, 99, float("nan"), True, None, "forward"])
def test_unknown_values_are_errors(bad):
    with pytest.raises(UnknownCommandError):
        parse_command(bad)


def test_parse_names_and_codes():
    assert parse_command("LEFT") is Command.LEFT
    assert parse_command(" straight ") is Command.STRAIGHT
    assert parse_command("4") is Command.RIGHT
    assert parse_command(5) is Command.STRAIGHT


def test_road_option_mapping():
    expected = {
        -1: "follow_lane",
        1: "left",
        2: "right",
        3: "straight",
        4: "follow_lane",
        5: "follow_lane",
        6: "follow_lane",
    }
    for value, name in expected.items():
        assert from_road_option(value).label == name
    assert from_road_option("CHANGELANELEFT") is Command.FOLLOW_LANE
    with pytest.raises(UnknownCommandError):
        from_road_option(0)
    with pytest.raises(UnknownCommandError):
        from_road_option("UTURN")
