"""Flight-mode coding against PX4's px4_custom_mode.h and ArduCopter's mode numbers."""

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.codec.modes import (
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    Autopilot,
    Px4Mode,
    mode_name,
)


def test_px4_custom_modes_match_px4s_encoding():
    # px4_custom_mode.h: union { struct { uint16 reserved; uint8 main_mode; uint8 sub_mode; } }
    assert PX4_OFFBOARD.custom_mode == 6 << 16 == 393216
    assert PX4_HOLD.custom_mode == (4 << 16) | (3 << 24) == 50593792
    assert PX4_LAND.custom_mode == (4 << 16) | (6 << 24)


@pytest.mark.parametrize("mode", [PX4_OFFBOARD, PX4_HOLD, PX4_LAND, Px4Mode(3)])
def test_px4_mode_round_trips_through_the_heartbeat_and_the_command(mode):
    assert Px4Mode.from_custom_mode(mode.custom_mode) == mode
    assert Px4Mode.from_command(float(mode.main), float(mode.sub)) == mode


def test_mode_names_as_ground_stations_show_them():
    assert mode_name(Autopilot.PX4, PX4_OFFBOARD.custom_mode) == "OFFBOARD"
    assert mode_name(Autopilot.PX4, PX4_HOLD.custom_mode) == "AUTO.LOITER"
    assert mode_name(Autopilot.ARDUPILOT, 4) == "GUIDED"
    assert Autopilot.from_heartbeat(mavlink2.MAV_AUTOPILOT_PX4) is Autopilot.PX4
    assert Autopilot.from_heartbeat(mavlink2.MAV_AUTOPILOT_GENERIC) is Autopilot.OTHER


def test_a_mode_outside_a_byte_is_refused_by_name():
    with pytest.raises(ValueError, match=r"Px4Mode.main must be an integer 0..255, got 300"):
        Px4Mode(300)
