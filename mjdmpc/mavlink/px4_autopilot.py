"""The PX4 face of the SITL: what n simulated vehicles answer and publish on one link.

Per vehicle (system id ``i + 1``, component 1), as PX4 does it:

* COMMAND_LONG and COMMAND_INT get a COMMAND_ACK each (to the sender's system and
  component): COMPONENT_ARM_DISARM, DO_SET_MODE (PX4 custom modes, param1 with
  CUSTOM_MODE_ENABLED), NAV_TAKEOFF (param7 / z: altitude AMSL, or relative to home in a
  COMMAND_INT with a relative-altitude frame; NaN: MIS_TAKEOFF_ALT), NAV_LAND, REQUEST_MESSAGE,
  SET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION. A DENIED ack comes
  with a STATUSTEXT giving the reason; other commands are UNSUPPORTED. Flight commands go to
  the vehicle's :class:`~mjdmpc.mavlink.commander.Commander`, which also decides who may send
  them; SET_MESSAGE_INTERVAL needs the same right (it could silence the controller's telemetry),
  read-only requests do not.
* SET_POSITION_TARGET_LOCAL_NED is read as PX4 does (:func:`~mjdmpc.mavlink.targets.decode_target`).
* PING requests are answered; PARAM_REQUEST_LIST / _READ / PARAM_SET by the vehicle's
  :class:`~mjdmpc.mavlink.params.ParameterTable`.
* Streams and messages: :class:`~mjdmpc.mavlink.px4_telemetry.Px4Telemetry`.

Target system 0 (broadcast) addresses every vehicle; a target component other than 0 or 1 is
not the autopilot's and is counted (``wrong_component``), unanswered.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import InvalidSetpointError, MavIdentity, SetpointLimits, UnsupportedSetpointError
from bridge.codec.modes import CUSTOM_MODE_ENABLED, PX4_OFFBOARD, Px4Mode
from mjdmpc.mavlink import px4_messages
from mjdmpc.mavlink.access import Source
from mjdmpc.mavlink.commander import Commander, CommanderSettings, Outcome
from mjdmpc.mavlink.geodetic import PX4_SITL_ORIGIN, GeodeticOrigin
from mjdmpc.mavlink.params import ParameterTable
from mjdmpc.mavlink.px4_telemetry import Px4Telemetry
from mjdmpc.mavlink.sitl_stats import VehicleMode
from mjdmpc.mavlink.targets import decode_target

__all__ = ["Px4Autopilot", "Px4Settings"]

logger = logging.getLogger(__name__)

_STATUSTEXT_LEN: Final = 50
_FORCE_DISARM: Final = 21196
_RELATIVE_FRAMES: Final = (
    mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
_RESULT_NAMES: Final = {
    value: entry.name.removeprefix("MAV_RESULT_")
    for value, entry in mavlink2.enums["MAV_RESULT"].items()
}


@dataclass(frozen=True)
class Px4Settings:
    """What the PX4 mode of the SITL adds to :class:`~mjdmpc.mavlink.sitl.SitlSettings`."""

    commander: CommanderSettings = dataclasses.field(default_factory=CommanderSettings)
    """Arming, mode and offboard rules, speeds, gains, allow-list."""

    origin: GeodeticOrigin = PX4_SITL_ORIGIN
    """Geodetic point of the world ENU origin (default PX4's SITL home)."""

    def __post_init__(self) -> None:
        if not isinstance(self.commander, CommanderSettings):
            raise ValueError(f"commander must be a CommanderSettings, got {self.commander!r}")
        if not isinstance(self.origin, GeodeticOrigin):
            raise ValueError(f"origin must be a GeodeticOrigin, got {self.origin!r}")


@dataclass(frozen=True)
class _Command:
    """A COMMAND_LONG or COMMAND_INT, its params as floats (COMMAND_INT's x, y as param5, 6)."""

    command: int
    params: tuple[float, ...]
    frame: int
    source: Source


class Px4Autopilot:
    """PX4 commanders, parameters and streams for the vehicles of one SITL link.

    Args:
        identities: Each vehicle's MAVLink identity, in vehicle order.
        starts: Start positions, world ENU, (n, 3) (m).
        yaws: Start yaws, ENU, (n,) (rad).
        limits: Bounds on the world velocity and yaw rate the vehicles fly.
        settings: Commander rules and the geodetic origin.
        f_inner: Inner-loop rate (Hz): stream periods are whole periods of it.
        telemetry_hz: LOCAL_POSITION_NED and ATTITUDE rate (Hz).
        send: Sends a message as an identity (the SITL's link).
    """

    def __init__(
        self,
        identities: Sequence[MavIdentity],
        starts: np.ndarray,
        yaws: np.ndarray,
        limits: SetpointLimits,
        settings: Px4Settings,
        f_inner: float,
        telemetry_hz: float,
        send: Callable[[mavlink2.MAVLink_message, MavIdentity], object],
    ) -> None:
        self.settings = settings
        self.limits = limits
        self._ids = list(identities)
        self.n = len(self._ids)
        self._send = send
        self._f_inner = f_inner
        self.commanders = [
            Commander(ident.system_id, settings.commander, limits, starts[i], float(yaws[i]))
            for i, ident in enumerate(self._ids)
        ]
        self._params = [
            ParameterTable(ident.system_id, settings.commander, limits) for ident in self._ids
        ]
        self.setpoints: Counter[int] = Counter()
        self.clamped: Counter[int] = Counter()
        self.rejected: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.acks: Counter[str] = Counter()
        self.pings = 0
        self._warned: set[str] = set()
        self.telemetry = Px4Telemetry(
            self._ids, self.commanders, settings.origin, f_inner, telemetry_hz
        )
        euler = np.zeros((self.n, 3))
        euler[:, 2] = yaws
        zeros = np.zeros((self.n, 3))
        self.telemetry.observe(0.0, np.asarray(starts, dtype=float), zeros, euler, zeros)

    def counters(self) -> dict[str, Any]:
        """This face's fields of :class:`~mjdmpc.mavlink.sitl_stats.SitlStats`."""
        ids = range(1, self.n + 1)
        commanders = self.commanders
        return {
            "modes": {i: _vehicle_mode(commanders[i - 1]) for i in ids},
            "flight_modes": {i: commanders[i - 1].mode.name for i in ids},
            "armed": {i: commanders[i - 1].armed for i in ids},
            "foreign": {
                i: {str(src): count for src, count in sorted(commanders[i - 1].foreign.items())}
                for i in ids
                if commanders[i - 1].foreign
            },
            "acks": dict(self.acks),
            "pings": self.pings,
            "setpoints": {i: self.setpoints[i] for i in ids},
            "clamped": {i: self.clamped[i] for i in ids},
            "rejected": dict(self.rejected),
            "ignored": dict(self.ignored),
            "failsafes": {i: commanders[i - 1].failsafes for i in ids},
            "releases": dict.fromkeys(ids, 0),
        }

    def _warn_once(self, key: str, message: str, *args: object) -> None:
        if key in self._warned:
            logger.debug(message, *args)
        else:
            self._warned.add(key)
            logger.warning(message + " (further occurrences logged at DEBUG)", *args)

    def _reject(self, kind: str, message: str, *args: object) -> None:
        self.rejected[kind] += 1
        self._warn_once(f"rejected:{kind}", "ignoring: " + message, *args)

    def _addressed(self, msg: mavlink2.MAVLink_message) -> list[int]:
        """Indices of the vehicles a message addresses; counts the misaddressed."""
        system, component = msg.target_system, msg.target_component
        if component not in (0, mavlink2.MAV_COMP_ID_AUTOPILOT1):
            self._reject("wrong_component", "%s to target_component=%d", msg.get_type(), component)
            return []
        if system == 0:
            return list(range(self.n))
        if not 1 <= system <= self.n:
            self._reject(
                "unknown_system",
                "%s to target_system=%d: no vehicle here (system ids 1..%d)",
                msg.get_type(),
                system,
                self.n,
            )
            return []
        return [system - 1]

    # --- input ------------------------------------------------------------------------------

    def handle(self, msg: mavlink2.MAVLink_message, t: float) -> None:
        """Act on one received message (at simulated time ``t``, s)."""
        kind = msg.get_type()
        source = Source(msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg, source, t)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, source, t)
        elif kind == "PING":
            self._on_ping(msg, source)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._on_param(msg, kind)
        elif kind != "HEARTBEAT":
            self.ignored[kind] += 1
            self._warn_once(f"ignored:{kind}", "ignoring %s from %s", kind, source)
        self._flush_notices()

    def _on_setpoint(self, msg: mavlink2.MAVLink_message, source: Source, t: float) -> None:
        for i in self._addressed(msg):
            try:
                target = decode_target(msg, float(self.telemetry.yaws[i]))
            except UnsupportedSetpointError as exc:
                self._reject("unsupported_setpoint", "%s", exc)
                return
            except InvalidSetpointError as exc:
                self._reject("invalid_setpoint", "%s", exc)
                return
            if not self.commanders[i].setpoint(source, t, target):
                continue
            system_id = i + 1
            self.setpoints[system_id] += 1
            v = np.nan_to_num(np.asarray(target.velocity))
            rate = 0.0 if math.isnan(target.yaw_rate) else abs(target.yaw_rate)
            if (
                math.hypot(v[0], v[1]) > self.limits.v_xy_max
                or abs(v[2]) > self.limits.v_z_max
                or rate > self.limits.yaw_rate_max
            ):
                self.clamped[system_id] += 1
                self._warn_once(
                    "clamped", "clamping setpoints of system %d to %s", system_id, self.limits
                )

    def _on_ping(self, msg: mavlink2.MAVLink_message, source: Source) -> None:
        if msg.target_system != 0 or msg.target_component != 0:
            return  # a reply, or a request to someone else
        self.pings += 1
        for ident in self._ids:
            reply = mavlink2.MAVLink_ping_message(
                msg.time_usec, msg.seq, source.system, source.component
            )
            self._send(reply, ident)

    def _on_param(self, msg: mavlink2.MAVLink_message, kind: str) -> None:
        for i in self._addressed(msg):
            table = self._params[i]
            if kind == "PARAM_REQUEST_LIST":
                for index in range(len(table)):
                    self._send(table.value_message(index), self._ids[i])
                continue
            index = table.lookup(msg.param_id, getattr(msg, "param_index", -1))
            if index is None:
                self._warn_once(
                    f"param:{msg.param_id!r}", "%s of unknown parameter %r", kind, msg.param_id
                )
                continue
            if kind == "PARAM_SET":
                self._warn_once(
                    "param_set", "PARAM_SET %r refused: parameters are read-only", msg.param_id
                )
            self._send(table.value_message(index), self._ids[i])

    def _on_command(self, msg: mavlink2.MAVLink_message, source: Source, t: float) -> None:
        if msg.get_type() == "COMMAND_INT":
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                float(msg.x),
                float(msg.y),
                msg.z,
            )
            frame = msg.frame
        else:
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.param5,
                msg.param6,
                msg.param7,
            )
            frame = mavlink2.MAV_FRAME_GLOBAL
        command = _Command(msg.command, tuple(float(p) for p in params), frame, source)
        for i in self._addressed(msg):
            outcome = self._execute(i, command, t)
            self.acks[_RESULT_NAMES.get(outcome.result, str(outcome.result))] += 1
            ack = px4_messages.command_ack(
                command.command, outcome.result, source.system, source.component
            )
            self._send(ack, self._ids[i])

    def _execute(self, i: int, c: _Command, t: float) -> Outcome:
        commander = self.commanders[i]
        p = c.params
        if c.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return commander.arm(c.source, t)
            if p[0] == 0.0:
                return commander.disarm(c.source, force=p[1] == _FORCE_DISARM)
            return self._denied(i, f"COMPONENT_ARM_DISARM param1={p[0]!r}: expected 0 or 1")
        if c.command == mavlink2.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and int(p[0]) & CUSTOM_MODE_ENABLED):
                return self._denied(
                    i, f"DO_SET_MODE param1={p[0]!r}: needs MAV_MODE_FLAG_CUSTOM_MODE_ENABLED"
                )
            try:
                mode = Px4Mode.from_command(p[1], p[2] if math.isfinite(p[2]) else 0.0)
            except ValueError as exc:
                return self._denied(i, f"DO_SET_MODE: {exc}")
            return commander.set_mode(mode, c.source, t)
        if c.command == mavlink2.MAV_CMD_NAV_TAKEOFF:
            z = math.nan
            if math.isfinite(p[6]):
                base = commander.home[2] if c.frame in _RELATIVE_FRAMES else 0.0
                offset = 0.0 if c.frame in _RELATIVE_FRAMES else self.settings.origin.alt_m
                z = base + p[6] - offset
            return commander.takeoff(c.source, z)
        if c.command == mavlink2.MAV_CMD_NAV_LAND:
            return commander.land(c.source)
        if c.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not commander.accepts(c.source):
                return commander.refuse(c.source, "SET_MESSAGE_INTERVAL")
            return self._set_interval(i, p[0], p[1])
        if c.command == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            return self._request(i, p[0])
        if c.command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request(i, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        if c.command == mavlink2.MAV_CMD_GET_HOME_POSITION:
            return self._request(i, mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
        self._warn_once(f"command:{c.command}", "command %d is unsupported", c.command)
        return Outcome(mavlink2.MAV_RESULT_UNSUPPORTED)

    def _denied(self, i: int, reason: str) -> Outcome:
        self._status(i, mavlink2.MAV_SEVERITY_WARNING, reason)
        return Outcome(mavlink2.MAV_RESULT_DENIED, reason)

    def _set_interval(self, i: int, msg_id: float, interval_us: float) -> Outcome:
        problem = self.telemetry.set_interval(i, msg_id, interval_us)
        if problem is not None:
            return self._denied(i, problem)
        return Outcome(mavlink2.MAV_RESULT_ACCEPTED)

    def _request(self, i: int, msg_id: float) -> Outcome:
        mid = int(msg_id) if math.isfinite(msg_id) else -1
        message = self.telemetry.message(i, mid)
        if message is None:
            return self._denied(i, f"REQUEST_MESSAGE of message id {msg_id!r}: not available")
        self._send(message, self._ids[i])
        return Outcome(mavlink2.MAV_RESULT_ACCEPTED)

    # --- every inner-loop period ------------------------------------------------------------

    def command(
        self, t: float, positions: np.ndarray, velocities: np.ndarray, euler: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """What every vehicle flies for the next period.

        Args:
            t: Simulated time (s).
            positions: World ENU positions, (n, 3) (m).
            velocities: World ENU velocities, (n, 3) (m/s).
            euler: ENU/FLU attitudes ``(phi, theta, psi)``, (n, 3) (rad).

        Returns:
            World ENU velocities (n, 3) (m/s) and ENU yaw rates (n,) (rad/s).
        """
        v_cmd, psi_dot = np.zeros((self.n, 3)), np.zeros(self.n)
        for i, commander in enumerate(self.commanders):
            v_cmd[i], psi_dot[i] = commander.update(
                t, positions[i].copy(), velocities[i].copy(), float(euler[i, 2])
            )
        self._flush_notices()
        return v_cmd, psi_dot

    def publish(
        self,
        ticks: int,
        t: float,
        positions: np.ndarray,
        velocities: np.ndarray,
        euler: np.ndarray,
        body_rates: np.ndarray,
    ) -> None:
        """Send the streams due after inner-loop period ``ticks`` (1 = the first).

        Args:
            ticks: Periods flown.
            t: Simulated time (s).
            positions: World ENU positions, (n, 3) (m).
            velocities: World ENU velocities, (n, 3) (m/s).
            euler: ENU/FLU attitudes, (n, 3) (rad).
            body_rates: FLU body rates, (n, 3) (rad/s).
        """
        self.telemetry.observe(t, positions, velocities, euler, body_rates)
        for sender, message in self.telemetry.due(ticks):
            self._send(message, sender)

    def _status(self, i: int, severity: int, text: str) -> None:
        message = mavlink2.MAVLink_statustext_message(severity, text[:_STATUSTEXT_LEN].encode())
        self._send(message, self._ids[i])

    def _flush_notices(self) -> None:
        for i, commander in enumerate(self.commanders):
            notices, commander.notices = commander.notices, []
            for notice in notices:
                self._status(i, notice.severity, notice.text)


def _vehicle_mode(commander: Commander) -> VehicleMode:
    """The plain face's word for what a PX4 vehicle flies (FAILSAFE: holding after a loss)."""
    if commander.mode == PX4_OFFBOARD:
        return VehicleMode.OFFBOARD
    return VehicleMode.FAILSAFE if commander.in_failsafe else VehicleMode.WAITING
