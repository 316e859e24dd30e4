"""Who is speaking on a MAVLink link: system/component ids, boot clock and HEARTBEAT messages.

Messages are built with pymavlink's MAVLink 2 ``common`` dialect module directly, which keeps
the bridge independent of the process-wide dialect that ``pymavlink.mavutil`` selects.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "BootClock",
    "MavIdentity",
    "offboard_heartbeat",
    "vehicle_heartbeat",
]

_UINT32_MODULUS = 2**32


def _check_id(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
        raise ValueError(f"{name} must be an int in 1..255, got {value!r}")


@dataclass(frozen=True)
class MavIdentity:
    """The (system, component) pair stamped on every frame a sender emits."""

    system_id: int
    """MAVLink system id, 1..255 (0 means broadcast and cannot be a source)."""

    component_id: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
    """MAVLink component id, 1..255; default 191 (MAV_COMP_ID_ONBOARD_COMPUTER)."""

    def __post_init__(self) -> None:
        _check_id("system_id", self.system_id)
        _check_id("component_id", self.component_id)


class BootClock:
    """Milliseconds since this clock was made, from a monotonic source, as MAVLink's uint32.

    Args:
        now: Monotonic time source in seconds; ``time.monotonic`` unless a test injects one.
    """

    def __init__(self, now: Callable[[], float] = time.monotonic) -> None:
        self._now = now
        self._t0 = now()

    def seconds(self) -> float:
        """Time since boot, s."""
        return self._now() - self._t0

    def time_boot_ms(self) -> int:
        """Time since boot, ms, wrapped to uint32 (after about 49.7 days)."""
        return int(self.seconds() * 1000.0) % _UINT32_MODULUS


def offboard_heartbeat() -> mavlink2.MAVLink_heartbeat_message:
    """HEARTBEAT of an offboard (GCS-like) sender speaking for one UAV.

    Type MAV_TYPE_QUADROTOR with MAV_AUTOPILOT_INVALID, which marks it as not being the
    autopilot, so ground stations do not mistake the sender for the vehicle itself.
    """
    return mavlink2.MAVLink_heartbeat_message(
        type=mavlink2.MAV_TYPE_QUADROTOR,
        autopilot=mavlink2.MAV_AUTOPILOT_INVALID,
        base_mode=0,
        custom_mode=0,
        system_status=mavlink2.MAV_STATE_ACTIVE,
        mavlink_version=3,
    )


def vehicle_heartbeat(
    *, armed: bool, system_status: int = mavlink2.MAV_STATE_ACTIVE
) -> mavlink2.MAVLink_heartbeat_message:
    """HEARTBEAT of the simulated vehicle (the MuJoCo endpoint standing in for an autopilot).

    Args:
        armed: Whether MAV_MODE_FLAG_SAFETY_ARMED is set.
        system_status: A MAV_STATE value; default MAV_STATE_ACTIVE.

    Returns:
        HEARTBEAT with MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC and guided + custom mode flags.
    """
    base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        base_mode |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return mavlink2.MAVLink_heartbeat_message(
        type=mavlink2.MAV_TYPE_QUADROTOR,
        autopilot=mavlink2.MAV_AUTOPILOT_GENERIC,
        base_mode=base_mode,
        custom_mode=0,
        system_status=system_status,
        mavlink_version=3,
    )
