"""Flight modes as autopilots put them in HEARTBEAT.custom_mode and take them in DO_SET_MODE.

PX4 packs a main mode and a sub mode into the 32-bit custom mode: bits 16-23 the main mode, bits
24-31 the sub mode (``px4_custom_mode.h``); DO_SET_MODE takes param1 = 1
(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), param2 = main mode, param3 = sub mode. ArduPilot's copter
uses the custom mode as one mode number (param2 of DO_SET_MODE).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

CUSTOM_MODE_ENABLED = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
"""DO_SET_MODE param1 and the heartbeat's base-mode flag that say custom_mode is meaningful."""


class Px4MainMode(enum.IntEnum):
    """PX4_CUSTOM_MAIN_MODE_*."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoMode(enum.IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_* (sub modes of AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 flight mode: main mode and, for AUTO, its sub mode (0 otherwise)."""

    main: int
    sub: int = 0

    def __post_init__(self) -> None:
        for name in ("main", "sub"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 0 <= value <= 255:
                raise ValueError(f"Px4Mode.{name} must be an integer 0..255, got {value!r}")

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode for this mode."""
        return (self.main << 16) | (self.sub << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        """The mode a PX4 heartbeat reports."""
        return cls((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    @classmethod
    def from_command(cls, param2: float, param3: float) -> Px4Mode:
        """The mode DO_SET_MODE asks for (param2 main, param3 sub)."""
        return cls(int(round(param2)), int(round(param3)))

    @property
    def name(self) -> str:
        """PX4's name of the mode, as ground stations show it (e.g. OFFBOARD, AUTO.LOITER)."""
        try:
            main = Px4MainMode(self.main).name
        except ValueError:
            return f"MODE{self.main}.{self.sub}"
        if self.main != Px4MainMode.AUTO:
            return main
        try:
            return f"AUTO.{Px4AutoMode(self.sub).name}"
        except ValueError:
            return f"AUTO.{self.sub}"


PX4_OFFBOARD = Px4Mode(Px4MainMode.OFFBOARD)
PX4_POSCTL = Px4Mode(Px4MainMode.POSCTL)
PX4_HOLD = Px4Mode(Px4MainMode.AUTO, Px4AutoMode.LOITER)
PX4_LAND = Px4Mode(Px4MainMode.AUTO, Px4AutoMode.LAND)
PX4_TAKEOFF = Px4Mode(Px4MainMode.AUTO, Px4AutoMode.TAKEOFF)


class CopterMode(enum.IntEnum):
    """ArduCopter's flight modes (custom_mode numbers) that offboard control uses."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


class Autopilot(enum.Enum):
    """The family of the vehicle's autopilot, from HEARTBEAT.autopilot."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    OTHER = "other"

    @classmethod
    def from_heartbeat(cls, autopilot: int) -> Autopilot:
        if autopilot == mavlink2.MAV_AUTOPILOT_PX4:
            return cls.PX4
        if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return cls.ARDUPILOT
        return cls.OTHER


def mode_name(autopilot: Autopilot, custom_mode: int) -> str:
    """The flight mode a heartbeat reports, by the autopilot's own names."""
    if autopilot is Autopilot.PX4:
        return Px4Mode.from_custom_mode(custom_mode).name
    if autopilot is Autopilot.ARDUPILOT:
        try:
            return CopterMode(custom_mode).name
        except ValueError:
            return f"MODE{custom_mode}"
    return f"custom mode {custom_mode}"


def is_offboard(autopilot: Autopilot, custom_mode: int) -> bool:
    """Whether a heartbeat's custom mode is the one offboard setpoints are followed in: PX4's
    OFFBOARD, ArduCopter's GUIDED. False for other autopilots."""
    if autopilot is Autopilot.PX4:
        return Px4Mode.from_custom_mode(custom_mode).main == Px4MainMode.OFFBOARD
    if autopilot is Autopilot.ARDUPILOT:
        return custom_mode == CopterMode.GUIDED
    return False


def set_mode_params(autopilot: Autopilot, mode: Px4Mode | CopterMode) -> tuple[float, float, float]:
    """DO_SET_MODE param1..param3 that ask ``autopilot`` for ``mode``.

    Raises:
        ValueError: The mode is not one of the autopilot's (or the autopilot is neither PX4 nor
            ArduPilot).
    """
    if autopilot is Autopilot.PX4 and isinstance(mode, Px4Mode):
        return (float(CUSTOM_MODE_ENABLED), float(mode.main), float(mode.sub))
    if autopilot is Autopilot.ARDUPILOT and isinstance(mode, CopterMode):
        return (float(CUSTOM_MODE_ENABLED), float(mode.value), 0.0)
    raise ValueError(f"mode={mode!r} is not a flight mode of autopilot={autopilot.value}")
