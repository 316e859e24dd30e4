"""What the SITL reports about itself: each vehicle's mode and the counters of both faces."""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping
from typing import Any

from bridge import LinkStats

__all__ = ["SitlStats", "VehicleMode"]


class VehicleMode(enum.Enum):
    """What a simulated UAV is flying, in the terms of the plain face."""

    WAITING = "waiting"
    """No setpoint yet: zero velocity and yaw rate."""
    OFFBOARD = "offboard"
    """Tracking the latest setpoint."""
    FAILSAFE = "failsafe"
    """Setpoints lost: braking to zero velocity and hovering (PX4: holding, until the
    controller switches modes again)."""


@dataclasses.dataclass(frozen=True)
class SitlStats:
    """Counters of a :class:`~mjdmpc.mavlink.sitl.SitlVehicles` (a snapshot); per-UAV maps are
    keyed by system id."""

    sim_time_s: float
    """Simulated time (s)."""
    autopilot: str
    """The face the vehicles show: "px4" or "plain"
    (:class:`~mjdmpc.mavlink.sitl.SitlAutopilot`)."""
    modes: Mapping[int, VehicleMode]
    """What each UAV is flying now (PX4: WAITING is any mode but OFFBOARD)."""
    flight_modes: Mapping[int, str]
    """PX4 flight mode name (OFFBOARD, AUTO.LOITER...); "OFFBOARD"-like names of the
    VehicleMode in PLAIN."""
    armed: Mapping[int, bool]
    """Whether each UAV is armed (always in PLAIN)."""
    foreign: Mapping[int, Mapping[str, int]]
    """PX4: setpoints and commands ignored per UAV, by source ``"SYS:COMP"`` that may not fly
    it."""
    acks: Mapping[str, int]
    """PX4: COMMAND_ACKs sent, by result (ACCEPTED, DENIED, UNSUPPORTED...)."""
    pings: int
    """PX4: PING requests answered."""
    setpoint_latency_ms: Mapping[str, float]
    """Wall-clock time from a setpoint's arrival to the start of the period that flies it:
    count, median, p99 and max (ms)."""
    setpoints: Mapping[int, int]
    """Setpoints accepted."""
    clamped: Mapping[int, int]
    """Accepted setpoints that the limits cut."""
    rejected: Mapping[str, int]
    """Setpoints ignored, by kind: unknown_system, wrong_component, unsupported_setpoint (frame
    or mask), invalid_setpoint (NaN/inf in a used field)."""
    ignored: Mapping[str, int]
    """Other messages ignored, by type."""
    failsafes: Mapping[int, int]
    """Times the failsafe engaged."""
    releases: Mapping[int, int]
    """Times setpoints came back after a failsafe."""
    timesync_replies: int
    """TIMESYNC requests answered."""
    overruns: int
    """Times the simulation fell more than ``MAX_LAG_S`` behind wall-clock time."""
    link: LinkStats | None
    """The link's counters: frames sent per system id, garbage by kind (bad_crc, truncated...);
    None before the link was first opened."""
    vehicles: Mapping[str, Any]
    """MuJoCo summary: saturation, UAV-UAV contacts, rates."""

    def as_dict(self) -> dict[str, Any]:
        """The counters as JSON-ready values (string keys, enum values)."""
        return _plain(self)


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(key): _plain(item) for key, item in value.items()}
    if isinstance(value, enum.Enum):
        return value.value
    return value
