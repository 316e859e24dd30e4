"""What the PX4 face publishes: per-vehicle message streams at settable rates, and the
messages themselves, built from the simulated state.

Streams (SET_MESSAGE_INTERVAL changes them per vehicle): HEARTBEAT and SYS_STATUS 1 Hz,
EXTENDED_SYS_STATE 5 Hz, LOCAL_POSITION_NED and ATTITUDE at ``telemetry_hz``,
GLOBAL_POSITION_INT and ATTITUDE_QUATERNION 10 Hz, HOME_POSITION and GPS_GLOBAL_ORIGIN 0.5 Hz;
intervals are whole inner-loop periods. AUTOPILOT_VERSION comes on request only.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import MavIdentity
from bridge.frames import attitude_enu_to_ned, enu_to_ned, flu_to_frd
from mjdmpc.mavlink import px4_messages
from mjdmpc.mavlink.commander import Commander
from mjdmpc.mavlink.geodetic import GeodeticOrigin

__all__ = ["DEFAULT_STREAMS_HZ", "Px4Telemetry"]

DEFAULT_STREAMS_HZ: Final = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.5,
}
"""Default stream rates (Hz) by message id; LOCAL_POSITION_NED and ATTITUDE come at
``telemetry_hz``."""

_UINT32_MODULUS: Final = 2**32


class Px4Telemetry:
    """The streams and messages of the vehicles of one PX4 face.

    Args:
        identities: Each vehicle's MAVLink identity, in vehicle order.
        commanders: Each vehicle's commander (mode, arming, landed state, home).
        origin: Geodetic point of the world ENU origin.
        f_inner: Inner-loop rate (Hz): stream periods are whole periods of it.
        telemetry_hz: LOCAL_POSITION_NED and ATTITUDE rate (Hz).
    """

    def __init__(
        self,
        identities: Sequence[MavIdentity],
        commanders: Sequence[Commander],
        origin: GeodeticOrigin,
        f_inner: float,
        telemetry_hz: float,
    ) -> None:
        self._ids = list(identities)
        self._commanders = list(commanders)
        self._origin = origin
        self._f_inner = f_inner
        defaults = dict(DEFAULT_STREAMS_HZ)
        defaults[mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = telemetry_hz
        defaults[mavlink2.MAVLINK_MSG_ID_ATTITUDE] = telemetry_hz
        self._default_periods = {mid: self._periods(1.0 / hz) for mid, hz in defaults.items()}
        self._periods_of = [dict(self._default_periods) for _ in self._ids]
        n = len(self._ids)
        self._t = 0.0
        self.observe(0.0, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))

    def _periods(self, interval_s: float) -> int:
        return max(1, round(interval_s * self._f_inner))

    def observe(
        self,
        t: float,
        positions: np.ndarray,
        velocities: np.ndarray,
        euler: np.ndarray,
        body_rates: np.ndarray,
    ) -> None:
        """Take the state the messages report, converted once for all vehicles.

        Args:
            t: Simulated time (s).
            positions: World ENU positions, (n, 3) (m).
            velocities: World ENU velocities, (n, 3) (m/s).
            euler: ENU/FLU attitudes ``(phi, theta, psi)``, (n, 3) (rad).
            body_rates: FLU body rates, (n, 3) (rad/s).
        """
        self._t = t
        self._positions, self._velocities = positions.copy(), velocities.copy()
        self.yaws = euler[:, 2].copy()
        """ENU yaws (n,) (rad) at the last observation."""
        self._position_ned = enu_to_ned(positions)
        self._velocity_ned = enu_to_ned(velocities)
        self._attitude_ned = attitude_enu_to_ned(euler)
        self._rates_frd = flu_to_frd(body_rates)
        self._quaternion_ned = px4_messages.quaternion_from_euler(self._attitude_ned)

    def set_interval(self, i: int, msg_id: float, interval_us: float) -> str | None:
        """SET_MESSAGE_INTERVAL for vehicle ``i``: -1 stops, 0 (or NaN) restores the default.

        Returns:
            None when set, else why not (the id is not streamed).
        """
        mid = int(msg_id) if math.isfinite(msg_id) else -1
        if mid not in self._default_periods:
            streams = ", ".join(str(m) for m in sorted(self._default_periods))
            return f"message id {msg_id!r} is not streamed; ids: {streams}"
        if not math.isfinite(interval_us) or interval_us == 0.0:
            self._periods_of[i][mid] = self._default_periods[mid]
        elif interval_us < 0.0:
            self._periods_of[i][mid] = 0
        else:
            self._periods_of[i][mid] = self._periods(interval_us * 1e-6)
        return None

    def due(self, ticks: int) -> Iterator[tuple[MavIdentity, mavlink2.MAVLink_message]]:
        """The (sender, message) pairs due after inner-loop period ``ticks`` (1 = the first)."""
        for i, periods in enumerate(self._periods_of):
            for mid, period in periods.items():
                if period and (ticks - 1) % period == 0:
                    message = self.message(i, mid)
                    if message is not None:
                        yield self._ids[i], message

    def message(self, i: int, mid: int) -> mavlink2.MAVLink_message | None:
        """The message with id ``mid`` of vehicle ``i`` now; None for ids it does not send."""
        commander, origin = self._commanders[i], self._origin
        stamp_ms = round(self._t * 1000.0) % _UINT32_MODULUS  # t sums dt: 0.13 is 0.12999...
        stamp_us = int(self._t * 1e6)
        if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return px4_messages.heartbeat(
                commander.mode, commander.armed, commander.attitude_controlled
            )
        if mid == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            return px4_messages.sys_status()
        if mid == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return px4_messages.extended_sys_state(commander.landed_state)
        if mid == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            return px4_messages.home_position(origin, commander.home, stamp_us)
        if mid == mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return px4_messages.gps_global_origin(origin, stamp_us)
        if mid == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return px4_messages.autopilot_version(self._ids[i].system_id)
        attitude, rates = self._attitude_ned[i], self._rates_frd[i]
        if mid == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return px4_messages.global_position(
                origin,
                stamp_ms,
                self._positions[i],
                self._velocities[i],
                commander.home,
                attitude[2],
            )
        if mid == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mavlink2.MAVLink_local_position_ned_message(
                stamp_ms, *self._position_ned[i], *self._velocity_ned[i]
            )
        if mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            return mavlink2.MAVLink_attitude_message(stamp_ms, *attitude, *rates)
        if mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return mavlink2.MAVLink_attitude_quaternion_message(
                stamp_ms, *self._quaternion_ned[i], *rates
            )
        return None
