"""The plain face of the SITL: a bare setpoint endpoint for controllers that do not arm.

Always armed, no commands; it accepts SET_POSITION_TARGET_LOCAL_NED from anyone, in the
bridge's three (frame, mask) pairs (:class:`bridge.SetpointMode`), decoded by
:func:`bridge.decode_setpoint` into a world ENU velocity and yaw rate and clamped to the limits;
a position + velocity setpoint adds ``K_p (p_sp - p)`` to the velocity feed-forward (then
limited again), re-evaluated every inner-loop period. It publishes HEARTBEAT (generic autopilot)
and LOCAL_POSITION_NED and ATTITUDE. Offboard failsafe: a UAV that has had setpoints and gets
none for ``failsafe_s`` brakes and hovers, says so in a log line and a STATUSTEXT and counts
it; it resumes when setpoints come back. Before its first setpoint a UAV holds zero velocity.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    InvalidSetpointError,
    MavIdentity,
    SetpointLimits,
    UnsupportedSetpointError,
    VehicleCommand,
    decode_setpoint,
    vehicle_heartbeat,
)
from bridge.frames import attitude_enu_to_ned, enu_to_ned, flu_to_frd
from mjdmpc.mavlink.sitl_stats import VehicleMode

__all__ = ["PlainEndpoint"]

logger = logging.getLogger(__name__)

_UINT32_MODULUS: Final = 2**32
_STATUSTEXT_LEN: Final = 50


def _limit(velocity: np.ndarray, limits: SetpointLimits) -> np.ndarray:
    """A world ENU velocity (3,) within the limits: horizontal norm scaled, vertical clipped."""
    out = velocity.copy()
    speed_xy = math.hypot(out[0], out[1])
    if speed_xy > limits.v_xy_max:
        out[:2] *= limits.v_xy_max / speed_xy
    out[2] = min(max(out[2], -limits.v_z_max), limits.v_z_max)
    return out


class PlainEndpoint:
    """Setpoint handling, failsafe and telemetry of the plain face, for n vehicles.

    Args:
        identities: Each vehicle's MAVLink identity, in vehicle order.
        limits: Bounds the decoded setpoints are clamped to.
        K_p: Position gain of position + velocity setpoints (1/s).
        failsafe_s: Setpoint silence after which a vehicle brakes and hovers (s).
        telemetry_periods: Inner-loop periods between LOCAL_POSITION_NED / ATTITUDE sends.
        heartbeat_periods: Inner-loop periods between HEARTBEATs.
        send: Sends a message as an identity (the SITL's link).
    """

    def __init__(
        self,
        identities: Sequence[MavIdentity],
        limits: SetpointLimits,
        K_p: float,
        failsafe_s: float,
        telemetry_periods: int,
        heartbeat_periods: int,
        send: Callable[[mavlink2.MAVLink_message, MavIdentity], object],
    ) -> None:
        self._ids = list(identities)
        self.n = len(self._ids)
        self.limits, self.K_p, self.failsafe_s = limits, K_p, failsafe_s
        self._telemetry_periods, self._heartbeat_periods = telemetry_periods, heartbeat_periods
        self._send = send
        self.modes = [VehicleMode.WAITING] * self.n
        self._commands: list[VehicleCommand | None] = [None] * self.n
        self._last_setpoint_t = np.full(self.n, -math.inf)
        self._euler = np.zeros((self.n, 3))
        self.setpoints: Counter[int] = Counter()
        self.clamped: Counter[int] = Counter()
        self.rejected: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.failsafes: Counter[int] = Counter()
        self.releases: Counter[int] = Counter()
        self._warned: set[str] = set()

    def _warn_once(self, key: str, message: str, *args: object) -> None:
        if key in self._warned:
            logger.debug(message, *args)
        else:
            self._warned.add(key)
            logger.warning(message + " (further occurrences logged at DEBUG)", *args)

    def _status(self, i: int, severity: int, text: str) -> None:
        message = mavlink2.MAVLink_statustext_message(severity, text[:_STATUSTEXT_LEN].encode())
        self._send(message, self._ids[i])

    def counters(self) -> dict[str, Any]:
        """This face's fields of :class:`~mjdmpc.mavlink.sitl_stats.SitlStats`."""
        ids = range(1, self.n + 1)
        return {
            "modes": {i: self.modes[i - 1] for i in ids},
            "flight_modes": {i: self.modes[i - 1].name for i in ids},
            "armed": dict.fromkeys(ids, True),
            "foreign": {},
            "acks": {},
            "pings": 0,
            "setpoints": {i: self.setpoints[i] for i in ids},
            "clamped": {i: self.clamped[i] for i in ids},
            "rejected": dict(self.rejected),
            "ignored": dict(self.ignored),
            "failsafes": {i: self.failsafes[i] for i in ids},
            "releases": {i: self.releases[i] for i in ids},
        }

    # --- input ------------------------------------------------------------------------------

    def handle(self, msg: mavlink2.MAVLink_message, t: float) -> None:
        """Act on one received message (at simulated time ``t``, s)."""
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg, t)
        elif kind != "HEARTBEAT":
            self.ignored[kind] += 1
            self._warn_once(
                f"ignored:{kind}", "ignoring %s from system %d", kind, msg.get_srcSystem()
            )

    def _reject(self, kind: str, message: str, *args: object) -> None:
        self.rejected[kind] += 1
        self._warn_once(f"rejected:{kind}", "ignoring a setpoint: " + message, *args)

    def _on_setpoint(self, msg: mavlink2.MAVLink_message, t: float) -> None:
        system_id, component = msg.target_system, msg.target_component
        if not 1 <= system_id <= self.n:
            self._reject(
                "unknown_system",
                "target_system=%d is no vehicle here (system ids 1..%d)",
                system_id,
                self.n,
            )
            return
        if component not in (0, mavlink2.MAV_COMP_ID_AUTOPILOT1):
            self._reject("wrong_component", "target_component=%d is not 0 or 1", component)
            return
        i = system_id - 1
        try:
            command = decode_setpoint(msg, attitude=self._euler[i], limits=self.limits)
        except UnsupportedSetpointError as exc:
            self._reject("unsupported_setpoint", "%s", exc)
            return
        except InvalidSetpointError as exc:
            self._reject("invalid_setpoint", "%s", exc)
            return
        if command.clamped:
            self.clamped[system_id] += 1
            self._warn_once(
                "clamped", "clamped a setpoint for system %d to %s", system_id, self.limits
            )
        self.setpoints[system_id] += 1
        self._commands[i] = command
        self._last_setpoint_t[i] = t
        if self.modes[i] is VehicleMode.FAILSAFE:
            self.releases[system_id] += 1
            logger.warning("uav%d (system %d): setpoints back, failsafe released", i, system_id)
            self._status(i, mavlink2.MAV_SEVERITY_NOTICE, "Failsafe released: offboard")
        elif self.modes[i] is VehicleMode.WAITING:
            logger.info("uav%d (system %d): offboard", i, system_id)
        self.modes[i] = VehicleMode.OFFBOARD

    # --- every inner-loop period ------------------------------------------------------------

    def command(
        self, t: float, positions: np.ndarray, velocities: np.ndarray, euler: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Failsafe checks, then what every vehicle flies for the next period.

        Args:
            t: Simulated time (s).
            positions: World ENU positions, (n, 3) (m).
            velocities: World ENU velocities, (n, 3) (m/s); unused.
            euler: ENU/FLU attitudes, (n, 3) (rad).

        Returns:
            World ENU velocities (n, 3) (m/s) and ENU yaw rates (n,) (rad/s).
        """
        self._euler = euler
        for i in range(self.n):
            silent = t - self._last_setpoint_t[i]
            if self.modes[i] is VehicleMode.OFFBOARD and silent > self.failsafe_s:
                self.modes[i] = VehicleMode.FAILSAFE
                self.failsafes[i + 1] += 1
                logger.warning(
                    "uav%d (system %d): no setpoint for %.2f s, failsafe: braking to hover",
                    i,
                    i + 1,
                    silent,
                )
                self._status(i, mavlink2.MAV_SEVERITY_WARNING, "Failsafe: no offboard setpoint")
        v_cmd, psi_dot_cmd = np.zeros((self.n, 3)), np.zeros(self.n)
        for i, command in enumerate(self._commands):
            if self.modes[i] is not VehicleMode.OFFBOARD or command is None:
                continue
            v_cmd[i] = command.velocity_enu
            psi_dot_cmd[i] = command.yaw_rate_enu
            if command.position_enu is not None:
                error = np.asarray(command.position_enu) - positions[i]
                v_cmd[i] = _limit(v_cmd[i] + self.K_p * error, self.limits)
        return v_cmd, psi_dot_cmd

    def publish(
        self,
        ticks: int,
        t: float,
        positions: np.ndarray,
        velocities: np.ndarray,
        euler: np.ndarray,
        body_rates: np.ndarray,
    ) -> None:
        """Send what is due after inner-loop period ``ticks`` (1 = the first).

        Args:
            ticks: Periods flown.
            t: Simulated time (s).
            positions: World ENU positions, (n, 3) (m).
            velocities: World ENU velocities, (n, 3) (m/s).
            euler: ENU/FLU attitudes, (n, 3) (rad).
            body_rates: FLU body rates, (n, 3) (rad/s).
        """
        self._euler = euler
        if ticks % self._telemetry_periods == 0:
            stamp = round(t * 1000.0) % _UINT32_MODULUS  # t sums dt: 0.13 is 0.12999...
            position, velocity = enu_to_ned(positions), enu_to_ned(velocities)
            attitude, rates = attitude_enu_to_ned(euler), flu_to_frd(body_rates)
            for i, identity in enumerate(self._ids):
                self._send(
                    mavlink2.MAVLink_local_position_ned_message(stamp, *position[i], *velocity[i]),
                    identity,
                )
                self._send(
                    mavlink2.MAVLink_attitude_message(stamp, *attitude[i], *rates[i]), identity
                )
        if (ticks - 1) % self._heartbeat_periods == 0:
            for i, identity in enumerate(self._ids):
                status = (
                    mavlink2.MAV_STATE_CRITICAL
                    if self.modes[i] is VehicleMode.FAILSAFE
                    else mavlink2.MAV_STATE_ACTIVE
                )
                self._send(vehicle_heartbeat(armed=True, system_status=status), identity)
