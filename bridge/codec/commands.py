"""COMMAND_LONG and COMMAND_ACK coding: the commands offboard control sends and the answers.

Names come from the dialect's own enums (``MAV_CMD_COMPONENT_ARM_DISARM``, ``MAV_RESULT_DENIED``)
so that error messages say what a ground station would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "CommandSpec",
    "arm",
    "command_long",
    "command_name",
    "land",
    "request_message",
    "result_name",
    "set_mode",
    "takeoff",
]


def command_name(command: int) -> str:
    """The MAV_CMD name of a command number (``MAV_CMD_<n>`` for unknown ones)."""
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


def result_name(result: int | None) -> str:
    """The MAV_RESULT name of a COMMAND_ACK result (``no answer`` for None)."""
    if result is None:
        return "no answer"
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


@dataclass(frozen=True)
class CommandSpec:
    """One COMMAND_LONG: its MAV_CMD number and its seven parameters."""

    command: int
    """MAV_CMD number, 0..65535."""

    params: tuple[float, float, float, float, float, float, float] = (0.0,) * 7
    """param1..param7; a shorter sequence is padded with zeros (NaN where the command says
    "unchanged" must be given explicitly)."""

    def __post_init__(self) -> None:
        command = self.command
        if isinstance(command, bool) or not isinstance(command, int) or not 0 <= command <= 65535:
            raise ValueError(f"command must be an int in 0..65535, got {command!r}")
        params = tuple(float(p) for p in self.params)
        if len(params) > 7:
            raise ValueError(f"params must hold at most 7 values, got {len(params)}")
        if any(math.isinf(p) for p in params):
            raise ValueError(f"params must be finite or NaN, got {params}")
        object.__setattr__(self, "params", params + (0.0,) * (7 - len(params)))

    @property
    def name(self) -> str:
        """The command's MAV_CMD name."""
        return command_name(self.command)

    def describe(self) -> str:
        """The name and the parameters that are set, e.g. ``MAV_CMD_DO_SET_MODE(1, 6)``."""
        used = list(self.params)
        while used and used[-1] == 0.0:
            used.pop()
        return f"{self.name}({', '.join(f'{p:g}' for p in used)})"


def command_long(
    spec: CommandSpec,
    *,
    target_system: int,
    target_component: int = mavlink2.MAV_COMP_ID_AUTOPILOT1,
    confirmation: int = 0,
) -> mavlink2.MAVLink_command_long_message:
    """The COMMAND_LONG message for ``spec``.

    Args:
        spec: Command and parameters.
        target_system: The vehicle's system id, 1..255.
        target_component: Its autopilot's component id; default 1.
        confirmation: 0 for the first transmission, +1 for each resend (capped at 255).
    """
    if not 1 <= target_system <= 255:
        raise ValueError(f"target_system must be in 1..255, got {target_system!r}")
    return mavlink2.MAVLink_command_long_message(
        target_system,
        target_component,
        spec.command,
        min(confirmation, 255),
        *spec.params,
    )


def arm(value: bool) -> CommandSpec:
    """MAV_CMD_COMPONENT_ARM_DISARM (param1 1 arms, 0 disarms)."""
    return CommandSpec(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if value else 0.0,))


def set_mode(params: Sequence[float]) -> CommandSpec:
    """MAV_CMD_DO_SET_MODE with param1..param3 (see :func:`bridge.codec.modes.set_mode_params`)."""
    return CommandSpec(mavlink2.MAV_CMD_DO_SET_MODE, tuple(params))


def takeoff(altitude_m: float) -> CommandSpec:
    """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above home (param7; ArduPilot's GUIDED take-off)."""
    return CommandSpec(
        mavlink2.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, 0.0, 0.0, altitude_m)
    )


def land() -> CommandSpec:
    """MAV_CMD_NAV_LAND where the vehicle is (yaw and position NaN: unchanged, here)."""
    nan = math.nan
    return CommandSpec(mavlink2.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan))


def request_message(message_id: int) -> CommandSpec:
    """MAV_CMD_REQUEST_MESSAGE for one message (e.g. HOME_POSITION, GPS_GLOBAL_ORIGIN)."""
    return CommandSpec(mavlink2.MAV_CMD_REQUEST_MESSAGE, (float(message_id),))
