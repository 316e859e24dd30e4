"""A vehicle's small, read-only PX4 parameter set, served as PARAM_VALUE.

Enough for ground stations and MAVSDK to settle: the offboard and landing rules of
:class:`~mjdmpc.mavlink.commander.CommanderSettings` and the speed limits, by PX4's names.
Values are what the simulation uses; PARAM_SET is answered with the unchanged value (the
sender sees its write refused). INT32 values travel bytewise in the float field, as PX4 sends
them (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from bridge import SetpointLimits
from mjdmpc.mavlink.commander import CommanderSettings

__all__ = ["Parameter", "ParameterTable"]

_ID_LEN = 16


@dataclass(frozen=True)
class Parameter:
    """One parameter: PX4's name, its value and its MAV_PARAM_TYPE (REAL32 or INT32)."""

    name: str
    value: float
    param_type: int = mavlink2.MAV_PARAM_TYPE_REAL32

    def wire_value(self) -> float:
        """The PARAM_VALUE float: the value, or an INT32's bytes read as a float."""
        if self.param_type == mavlink2.MAV_PARAM_TYPE_INT32:
            return struct.unpack("<f", struct.pack("<i", int(self.value)))[0]
        return float(self.value)


class ParameterTable:
    """The parameters of one vehicle, in a fixed order (their PARAM_VALUE indices).

    Args:
        system_id: The vehicle's system id (MAV_SYS_ID).
        commander: Its commander's settings.
        limits: Its velocity and yaw-rate limits.
    """

    def __init__(
        self, system_id: int, commander: CommanderSettings, limits: SetpointLimits
    ) -> None:
        int32 = mavlink2.MAV_PARAM_TYPE_INT32
        self.parameters = (
            Parameter("COM_DISARM_LAND", commander.disarm_land_s),
            Parameter("COM_DISARM_PRFLT", commander.disarm_preflight_s),
            Parameter("COM_OF_LOSS_T", commander.offboard_loss_s),
            Parameter("MAV_SYS_ID", system_id, int32),
            Parameter("MAV_TYPE", mavlink2.MAV_TYPE_QUADROTOR, int32),
            Parameter("MIS_TAKEOFF_ALT", commander.takeoff_alt_m),
            Parameter("MPC_LAND_SPEED", commander.land_speed),
            Parameter("NAV_MC_ALT_RAD", commander.takeoff_acceptance_m),
            Parameter("MPC_TKO_SPEED", commander.takeoff_speed),
            Parameter("MPC_XY_VEL_MAX", limits.v_xy_max),
            Parameter("MPC_YAWRAUTO_MAX", math.degrees(limits.yaw_rate_max)),
            Parameter("MPC_Z_VEL_MAX_DN", limits.v_z_max),
            Parameter("MPC_Z_VEL_MAX_UP", limits.v_z_max),
        )
        self._index = {p.name: i for i, p in enumerate(self.parameters)}

    def __len__(self) -> int:
        return len(self.parameters)

    def index_of(self, name: str) -> int | None:
        """The index of a parameter by name; None for names it does not have."""
        return self._index.get(name)

    def value_message(self, index: int) -> mavlink2.MAVLink_param_value_message:
        """PARAM_VALUE of the parameter at ``index``."""
        p = self.parameters[index]
        return mavlink2.MAVLink_param_value_message(
            p.name.encode()[:_ID_LEN], p.wire_value(), p.param_type, len(self), index
        )

    def lookup(self, param_id: str | bytes, param_index: int) -> int | None:
        """The index a PARAM_REQUEST_READ or PARAM_SET asks for (by index when it is >= 0,
        else by name); None when it names nothing here."""
        if param_index >= 0:
            return param_index if param_index < len(self) else None
        name = param_id.decode(errors="replace") if isinstance(param_id, bytes) else param_id
        return self.index_of(name.rstrip("\x00"))
