"""What each vehicle says about itself: autopilot, mode, armed state, home and local origin.

:class:`VehicleMonitor` is handed every received message (:meth:`VehicleMonitor.absorb`) and
keeps, per system id, the latest HEARTBEAT of its autopilot component, its HOME_POSITION and
GPS_GLOBAL_ORIGIN, its EXTENDED_SYS_STATE landed state; it logs STATUSTEXT. Thread-safe: one
thread may absorb while another reads snapshots or waits for a change.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import common as mavlink2

from bridge.codec.modes import Autopilot, is_offboard, mode_name
from bridge.frames import WGS84_A

__all__ = ["GeoPoint", "VehicleMonitor", "VehicleStatus"]

logger = logging.getLogger(__name__)

_NOT_AUTOPILOTS = (mavlink2.MAV_AUTOPILOT_INVALID,)
_NOT_VEHICLES = (mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)


@dataclass(frozen=True)
class GeoPoint:
    """A geodetic point (WGS-84)."""

    lat_deg: float
    """Latitude, degrees north."""
    lon_deg: float
    """Longitude, degrees east."""
    alt_m: float
    """Altitude (AMSL), m."""


@dataclass(frozen=True)
class VehicleStatus:
    """A snapshot of one vehicle's state as its messages report it."""

    system_id: int
    """The vehicle's system id."""
    autopilot: Autopilot | None = None
    """Autopilot family from the HEARTBEAT; None before the first one."""
    custom_mode: int = 0
    """HEARTBEAT.custom_mode."""
    base_mode: int = 0
    """HEARTBEAT.base_mode."""
    system_status: int = mavlink2.MAV_STATE_UNINIT
    """HEARTBEAT.system_status (MAV_STATE)."""
    heartbeat_time: float | None = None
    """``time.monotonic()`` of the latest HEARTBEAT, s."""
    heartbeats: int = 0
    """HEARTBEATs received."""
    origin: GeoPoint | None = None
    """Geodetic position of the local (LOCAL_POSITION_NED) frame's origin: GPS_GLOBAL_ORIGIN,
    else HOME_POSITION less its local position."""
    home: GeoPoint | None = None
    """HOME_POSITION's geodetic position."""
    landed_state: int = mavlink2.MAV_LANDED_STATE_UNDEFINED
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""
    texts: tuple[str, ...] = field(default=())
    """The last few STATUSTEXTs, oldest first."""

    @property
    def armed(self) -> bool:
        """Whether the HEARTBEAT says MAV_MODE_FLAG_SAFETY_ARMED."""
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def is_autopilot(self) -> bool:
        """Whether the vehicle runs PX4 or ArduPilot (the autopilots offboard control knows)."""
        return self.autopilot in (Autopilot.PX4, Autopilot.ARDUPILOT)

    @property
    def offboard(self) -> bool:
        """Whether it is in the mode that follows setpoints (PX4 OFFBOARD, ArduCopter GUIDED)."""
        return self.autopilot is not None and is_offboard(self.autopilot, self.custom_mode)

    @property
    def mode(self) -> str:
        """The flight mode by the autopilot's own name."""
        if self.autopilot is None:
            return "unknown"
        return mode_name(self.autopilot, self.custom_mode)

    def describe(self) -> str:
        """E.g. ``system 1 (px4): OFFBOARD, armed``."""
        kind = "no heartbeat" if self.autopilot is None else self.autopilot.value
        return f"system {self.system_id} ({kind}): {self.mode}, " + (
            "armed" if self.armed else "disarmed"
        )


_TEXTS_KEPT = 8


class VehicleMonitor:
    """Per-vehicle status from received messages."""

    def __init__(self) -> None:
        self._changed = threading.Condition()
        self._status: dict[int, VehicleStatus] = {}
        self._home_local: dict[int, tuple[float, float, float]] = {}

    def absorb(self, messages: Iterable[mavlink2.MAVLink_message]) -> None:
        """Take in received messages (others than those it reads are ignored)."""
        changed = False
        with self._changed:
            for msg in messages:
                changed |= self._absorb_one(msg)
            if changed:
                self._changed.notify_all()

    def _absorb_one(self, msg: mavlink2.MAVLink_message) -> bool:
        kind = msg.get_type()
        sid = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if msg.autopilot in _NOT_AUTOPILOTS or msg.type in _NOT_VEHICLES:
                return False
            status = self._status.get(sid, VehicleStatus(sid))
            self._status[sid] = replace(
                status,
                autopilot=Autopilot.from_heartbeat(msg.autopilot),
                custom_mode=msg.custom_mode,
                base_mode=msg.base_mode,
                system_status=msg.system_status,
                heartbeat_time=time.monotonic(),
                heartbeats=status.heartbeats + 1,
            )
            return True
        if kind == "GPS_GLOBAL_ORIGIN":
            origin = GeoPoint(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            self._update(sid, origin=origin)
            return True
        if kind == "HOME_POSITION":
            home = GeoPoint(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            self._home_local[sid] = (msg.x, msg.y, msg.z)
            self._update(sid, home=home)
            return True
        if kind == "EXTENDED_SYS_STATE":
            self._update(sid, landed_state=msg.landed_state)
            return True
        if kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            status = self._status.get(sid, VehicleStatus(sid))
            self._status[sid] = replace(status, texts=(*status.texts, text)[-_TEXTS_KEPT:])
            level = (
                logging.WARNING if msg.severity <= mavlink2.MAV_SEVERITY_WARNING else logging.INFO
            )
            logger.log(level, "system %d says: %s", sid, text)
            return True
        return False

    def _update(self, sid: int, **changes: object) -> None:
        self._status[sid] = replace(self._status.get(sid, VehicleStatus(sid)), **changes)

    def status(self, system_id: int) -> VehicleStatus:
        """The latest snapshot of a vehicle (an empty one before it said anything)."""
        with self._changed:
            return self._status.get(system_id, VehicleStatus(system_id))

    def local_origin(self, system_id: int) -> GeoPoint | None:
        """Geodetic position of the vehicle's local frame origin, if it said where it is.

        GPS_GLOBAL_ORIGIN gives it; otherwise HOME_POSITION, moved back by home's own local
        position (flat-earth, exact enough over the few hundred metres a home sits from it).
        """
        with self._changed:
            status = self._status.get(system_id)
            if status is None:
                return None
            if status.origin is not None:
                return status.origin
            if status.home is None:
                return None
            x, y, z = self._home_local[system_id]
        home = status.home
        lat = home.lat_deg - math.degrees(x / WGS84_A)
        lon = home.lon_deg - math.degrees(y / (WGS84_A * math.cos(math.radians(home.lat_deg))))
        return GeoPoint(lat, lon, home.alt_m + z)

    def wait(self, timeout: float) -> None:
        """Block until a message changed something, at most ``timeout`` s."""
        with self._changed:
            self._changed.wait(max(0.0, timeout))
