"""The offboard handshake: take control of autopilots, watch that they stay in it, hand back.

Per vehicle, as PX4 and ArduPilot document it:

1. Wait for the vehicle's HEARTBEAT and learn its autopilot (PX4, ArduPilot, other). Vehicles
   that are not autopilots (``MAV_AUTOPILOT_GENERIC``: the testbed's own SITL, which starts
   armed and follows setpoints at once) are left alone.
2. Wait until the vehicle reports itself ready (HEARTBEAT system_status STANDBY, or ACTIVE when
   already flying: PX4 says UNINIT for its first seconds, while its estimator converges; it may
   accept arming then and fail safe right after). The caller streams setpoints; control is
   asked for only after ``stream_first_s`` of them (PX4 refuses OFFBOARD without a recent
   setpoint stream).
3. PX4: MAV_CMD_DO_SET_MODE to OFFBOARD, then MAV_CMD_COMPONENT_ARM_DISARM. ArduPilot:
   DO_SET_MODE to GUIDED, arm, MAV_CMD_NAV_TAKEOFF (GUIDED ignores velocity setpoints on the
   ground). Each command is resent until its COMMAND_ACK (:mod:`bridge.transport.commands`);
   all vehicles go through each step together. Control counts as taken once a HEARTBEAT after
   the acknowledgements shows the vehicle armed in that mode.
4. During the flight :meth:`OffboardTakeover.check` raises :class:`bridge.errors.OffboardLostError`
   when a vehicle left the mode, disarmed or went silent.
5. At the end :meth:`OffboardTakeover.finish` holds (PX4 AUTO.LOITER, ArduCopter LOITER) or lands
   (PX4 MAV_CMD_NAV_LAND, ArduCopter LAND) them, and for landing waits until they disarm.

Like :class:`bridge.transport.commands.CommandSender`, it reads nothing itself: the caller hands
it every message (:meth:`OffboardTakeover.absorb`) and either lends it a ``pump(timeout)`` that
reads the links, or reads them from another thread (no pump: it then waits for messages).
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from bridge.codec import commands
from bridge.codec.identity import MavIdentity
from bridge.codec.modes import PX4_HOLD, PX4_OFFBOARD, Autopilot, CopterMode, set_mode_params
from bridge.errors import CommandError, OffboardLostError, TakeoverError
from bridge.offboard.monitor import VehicleMonitor, VehicleStatus
from bridge.transport.commands import CommandOutcome, CommandRequest, CommandSender, Pump
from bridge.transport.links import MavLink

__all__ = [
    "EndAction",
    "EndRecord",
    "HandshakeRecord",
    "OffboardTakeover",
    "TakeoverSettings",
    "Vehicle",
]

logger = logging.getLogger(__name__)


class EndAction(enum.Enum):
    """What the vehicles do when the run ends."""

    HOLD = "hold"
    """Hover where they are (PX4 AUTO.LOITER, ArduCopter LOITER)."""
    LAND = "land"
    """Land where they are and disarm (PX4 MAV_CMD_NAV_LAND, ArduCopter LAND)."""


def _positive(name: str, value: object) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class TakeoverSettings:
    """When and how control of autopilots is taken and handed back."""

    enabled: bool = True
    """Take control of vehicles whose HEARTBEAT says PX4 or ArduPilot; False only streams."""
    heartbeat_timeout_s: float = 5.0
    """Longest wait for every vehicle's first HEARTBEAT, s, > 0."""
    ready_timeout_s: float = 30.0
    """Longest wait for every autopilot to report itself ready (MAV_STATE_STANDBY), s, > 0."""
    stream_first_s: float = 1.0
    """Setpoints streamed before asking for control, s, > 0 (PX4 needs a stream first)."""
    command_timeout_s: float = 5.0
    """Longest wait for each command's acceptance, resending it, s, > 0 (PX4 may take a few
    seconds for its first COMMAND_ACK)."""
    retry_s: float = 0.5
    """Resend interval of an unanswered command, s, > 0."""
    confirm_timeout_s: float = 3.0
    """Longest wait after the acknowledgements for a HEARTBEAT that shows the vehicle armed in
    the offboard mode, s, > 0."""
    takeoff_altitude_m: float = 2.0
    """ArduPilot only: NAV_TAKEOFF altitude above home, m, > 0."""
    at_end: EndAction = EndAction.LAND
    """What the vehicles do at the end of the run."""
    land_timeout_s: float = 60.0
    """Longest wait for the vehicles to land and disarm after EndAction.LAND, s, > 0."""
    heartbeat_lost_s: float = 3.0
    """A controlled vehicle without HEARTBEAT this long counts as lost, s, > 0."""

    def __post_init__(self) -> None:
        for name in (
            "heartbeat_timeout_s",
            "ready_timeout_s",
            "stream_first_s",
            "command_timeout_s",
            "retry_s",
            "confirm_timeout_s",
            "takeoff_altitude_m",
            "land_timeout_s",
            "heartbeat_lost_s",
        ):
            _positive(name, getattr(self, name))
        if not isinstance(self.at_end, EndAction):
            raise ValueError(f"at_end must be an EndAction, got {self.at_end!r}")


@dataclass(frozen=True)
class Vehicle:
    """A vehicle to command: where it is and whom to speak as."""

    link: MavLink
    """The link it is on."""
    sender: MavIdentity
    """Source system and component of what is sent to it."""
    system_id: int
    """Its system id."""
    component_id: int = mavlink2.MAV_COMP_ID_AUTOPILOT1
    """Its autopilot's component id."""


@dataclass(frozen=True)
class HandshakeRecord:
    """How control of one vehicle was taken."""

    system_id: int
    """The vehicle's system id."""
    autopilot: str
    """px4 or ardupilot."""
    mode_before: str
    """Its flight mode before."""
    mode_after: str
    """Its flight mode once control was taken."""
    seconds: float
    """From the start of the setpoint stream to the HEARTBEAT confirming control, s."""
    ready_s: float
    """From the start of the setpoint stream until the vehicle reported itself ready, s."""
    commands_s: float
    """From the first command to that HEARTBEAT, s."""
    commands: tuple[CommandOutcome, ...]
    """The commands, in order."""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


@dataclass(frozen=True)
class EndRecord:
    """How the vehicles were handed back."""

    action: str
    """hold or land."""
    accepted: dict[int, bool] = field(default_factory=dict)
    """Per system id, whether the vehicle accepted the command."""
    errors: dict[int, str] = field(default_factory=dict)
    """Per system id, why not."""
    landed_s: dict[int, float | None] = field(default_factory=dict)
    """LAND only: per system id, seconds from the command until it disarmed (None: not within
    ``land_timeout_s``)."""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (system ids as strings)."""
        return {
            "action": self.action,
            "accepted": {str(k): v for k, v in self.accepted.items()},
            "errors": {str(k): v for k, v in self.errors.items()},
            "landed_s": {str(k): v for k, v in self.landed_s.items()},
        }


_READY = (mavlink2.MAV_STATE_STANDBY, mavlink2.MAV_STATE_ACTIVE)


def _state_name(state: int) -> str:
    entry = mavlink2.enums["MAV_STATE"].get(state)
    return entry.name if entry is not None else f"MAV_STATE {state}"


_OFFBOARD_MODES = {
    Autopilot.PX4: set_mode_params(Autopilot.PX4, PX4_OFFBOARD),
    Autopilot.ARDUPILOT: set_mode_params(Autopilot.ARDUPILOT, CopterMode.GUIDED),
}
_HOLD_MODES = {
    Autopilot.PX4: set_mode_params(Autopilot.PX4, PX4_HOLD),
    Autopilot.ARDUPILOT: set_mode_params(Autopilot.ARDUPILOT, CopterMode.LOITER),
}


class OffboardTakeover:
    """Takes control of the autopilots among ``vehicles`` and watches it (module docstring).

    Args:
        vehicles: The vehicles, unique system ids.
        settings: Timeouts and the end action.
        pump: Reads the links for at most the given time, handing what arrives to
            :meth:`absorb`; None when another thread reads them.
        monitor: Where the vehicles' status is kept; a new one by default.
    """

    def __init__(
        self,
        vehicles: Sequence[Vehicle],
        settings: TakeoverSettings | None = None,
        *,
        pump: Pump | None = None,
        monitor: VehicleMonitor | None = None,
    ) -> None:
        self._vehicles = {v.system_id: v for v in vehicles}
        if len(self._vehicles) != len(vehicles):
            raise ValueError(
                f"vehicles must have unique system ids, got {[v.system_id for v in vehicles]}"
            )
        self.settings = TakeoverSettings() if settings is None else settings
        self.monitor = VehicleMonitor() if monitor is None else monitor
        self._sender = CommandSender()
        self._arrived = threading.Event()
        self._pump = pump if pump is not None else self._wait_for_messages
        self._taken: dict[int, Autopilot] = {}
        self._records: list[HandshakeRecord] = []
        self._end: EndRecord | None = None
        self._lost: str | None = None

    def _wait_for_messages(self, timeout: float) -> None:
        self._arrived.wait(max(0.0, timeout))
        self._arrived.clear()

    @property
    def taken(self) -> tuple[int, ...]:
        """System ids under control (until :meth:`finish`)."""
        return tuple(self._taken) if self._end is None else ()

    @property
    def records(self) -> tuple[HandshakeRecord, ...]:
        """How control was taken, per vehicle."""
        return tuple(self._records)

    @property
    def end(self) -> EndRecord | None:
        """How the vehicles were handed back; None before :meth:`finish`."""
        return self._end

    @property
    def lost(self) -> str | None:
        """Why control was lost during the flight, if it was."""
        return self._lost

    def absorb(self, messages: Iterable[mavlink2.MAVLink_message]) -> None:
        """Take in received messages (any thread)."""
        batch = list(messages)
        if not batch:
            return
        self._sender.absorb(batch)
        self.monitor.absorb(batch)
        self._arrived.set()

    def _wait_until(self, done: Callable[[], bool], deadline: float) -> bool:
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            self._pump(min(remaining, 0.1))
        return True

    def wait_for_heartbeats(self) -> dict[int, VehicleStatus]:
        """Wait for every vehicle's first HEARTBEAT (``heartbeat_timeout_s``).

        Raises:
            TakeoverError: Some vehicles sent none (the message names them and their links).
        """
        deadline = time.monotonic() + self.settings.heartbeat_timeout_s

        def missing() -> list[int]:
            return [s for s in self._vehicles if self.monitor.status(s).autopilot is None]

        if not self._wait_until(lambda: not missing(), deadline):
            where = sorted({self._vehicles[s].link.url for s in missing()})
            raise TakeoverError(
                f"no HEARTBEAT from system ids {missing()} on {where} within "
                f"{self.settings.heartbeat_timeout_s:g} s"
            )
        return {s: self.monitor.status(s) for s in self._vehicles}

    def take_control(self, streaming_since: float) -> list[HandshakeRecord]:
        """Take control of every autopilot among the vehicles (others are left alone).

        Args:
            streaming_since: ``time.monotonic()`` at which the caller began streaming setpoints
                to them; control is asked for ``stream_first_s`` later.

        Returns:
            One record per vehicle taken; empty when none is an autopilot or takeover is off.

        Raises:
            CommandRejectedError, CommandTimeoutError: A command was refused or unanswered.
            TakeoverError: A vehicle acknowledged but its HEARTBEAT does not show the result.
        """
        if not self.settings.enabled:
            return []
        targets = {
            sid: status.autopilot
            for sid in self._vehicles
            if (status := self.monitor.status(sid)).is_autopilot
        }
        if not targets:
            return []
        s = self.settings
        ready: dict[int, float] = {}

        def all_ready() -> bool:
            for sid in targets:
                if sid not in ready and self.monitor.status(sid).system_status in _READY:
                    ready[sid] = time.monotonic()
            return len(ready) == len(targets)

        if not self._wait_until(all_ready, time.monotonic() + s.ready_timeout_s):
            waiting = "; ".join(
                f"system {sid}: {_state_name(self.monitor.status(sid).system_status)}"
                for sid in targets
                if sid not in ready
            )
            raise TakeoverError(
                f"vehicles not ready to arm within {s.ready_timeout_s:g} s ({waiting}); "
                "expected MAV_STATE_STANDBY"
            )
        before = {sid: self.monitor.status(sid) for sid in targets}
        self._wait_until(lambda: False, streaming_since + s.stream_first_s)
        t0 = time.monotonic()
        outcomes: dict[int, list[CommandOutcome]] = {sid: [] for sid in targets}
        steps = [
            {sid: commands.set_mode(_OFFBOARD_MODES[ap]) for sid, ap in targets.items()},
            {sid: commands.arm(True) for sid in targets},
            {
                sid: commands.takeoff(s.takeoff_altitude_m)
                for sid, ap in targets.items()
                if ap is Autopilot.ARDUPILOT
            },
        ]
        for step in steps:
            if step:
                for outcome in self._run(step):
                    outcomes[outcome.target_system].append(outcome)
        acked = time.monotonic()

        def controlled(sid: int) -> bool:
            status = self.monitor.status(sid)
            fresh = status.heartbeat_time is not None and status.heartbeat_time >= acked
            return fresh and status.armed and status.offboard

        confirmed: dict[int, float] = {}

        def all_confirmed() -> bool:
            for sid in targets:
                if sid not in confirmed and controlled(sid):
                    confirmed[sid] = time.monotonic()
            return len(confirmed) == len(targets)

        if not self._wait_until(all_confirmed, acked + s.confirm_timeout_s):
            states = "; ".join(self.monitor.status(sid).describe() for sid in targets)
            raise TakeoverError(
                f"vehicles accepted the offboard mode and arming but do not report them within "
                f"{s.confirm_timeout_s:g} s: {states}"
            )
        for sid, autopilot in targets.items():
            self._taken[sid] = autopilot
            record = HandshakeRecord(
                sid,
                autopilot.value,
                before[sid].mode,
                self.monitor.status(sid).mode,
                confirmed[sid] - streaming_since,
                ready[sid] - streaming_since,
                confirmed[sid] - t0,
                tuple(outcomes[sid]),
            )
            self._records.append(record)
            logger.info(
                "system %d (%s): %s and armed %.2f s after the stream began (commands %.2f s)",
                sid,
                autopilot.value,
                record.mode_after,
                record.seconds,
                record.commands_s,
            )
        return list(self._records)

    def _run(self, step: dict[int, commands.CommandSpec]) -> list[CommandOutcome]:
        requests = [
            CommandRequest(
                self._vehicles[sid].link,
                self._vehicles[sid].sender,
                sid,
                spec,
                self._vehicles[sid].component_id,
            )
            for sid, spec in step.items()
        ]
        s = self.settings
        return self._sender.run(
            requests, pump=self._pump, timeout_s=s.command_timeout_s, retry_s=s.retry_s
        )

    def problems(self) -> list[str]:
        """What is wrong with the vehicles under control now (empty when nothing is)."""
        now = time.monotonic()
        found = []
        for sid in self.taken:
            status = self.monitor.status(sid)
            silent = now - (status.heartbeat_time or -math.inf)
            if silent > self.settings.heartbeat_lost_s:
                found.append(f"system {sid}: no HEARTBEAT for {silent:.1f} s")
            elif not status.armed:
                found.append(f"system {sid} disarmed (in {status.mode})")
            elif not status.offboard:
                found.append(f"system {sid} left offboard control for {status.mode}")
        return found

    def check(self) -> None:
        """Raise if a vehicle under control left it.

        Raises:
            OffboardLostError: A vehicle left the offboard mode, disarmed or went silent (the
                message says which and how; the last STATUSTEXT is added when there is one).
        """
        found = self.problems()
        if not found:
            return
        texts = [
            f"system {sid} said {t!r}"
            for sid in self.taken
            if (t := next(reversed(self.monitor.status(sid).texts), None)) is not None
        ]
        self._lost = "; ".join(found)
        raise OffboardLostError(self._lost + (f" ({'; '.join(texts)})" if texts else ""))

    def finish(self, action: EndAction | None = None) -> EndRecord:
        """Hand the vehicles back: hold or land them (once; later calls return the record).

        Errors are recorded, not raised, so that every vehicle is tried.

        Args:
            action: Overrides ``settings.at_end``.
        """
        if self._end is not None:
            return self._end
        action = self.settings.at_end if action is None else action
        record = EndRecord(action.value)
        targets = dict(self._taken)
        for sid, autopilot in targets.items():
            if action is EndAction.HOLD:
                spec = commands.set_mode(_HOLD_MODES[autopilot])
            elif autopilot is Autopilot.PX4:
                spec = commands.land()
            else:
                spec = commands.set_mode(set_mode_params(autopilot, CopterMode.LAND))
            try:
                self._run({sid: spec})
                record.accepted[sid] = True
            except CommandError as exc:
                record.accepted[sid] = False
                record.errors[sid] = str(exc)
                logger.error("%s", exc)
        self._end = record
        if action is EndAction.LAND:
            t0 = time.monotonic()
            landing = [sid for sid in targets if record.accepted.get(sid)]
            for sid in targets:
                record.landed_s[sid] = None

            def all_down() -> bool:
                for sid in landing:
                    if record.landed_s[sid] is None and not self.monitor.status(sid).armed:
                        record.landed_s[sid] = time.monotonic() - t0
                return all(record.landed_s[sid] is not None for sid in landing)

            if not self._wait_until(all_down, t0 + self.settings.land_timeout_s):
                logger.warning(
                    "vehicles still armed %g s after the land command: %s",
                    self.settings.land_timeout_s,
                    [sid for sid in landing if record.landed_s[sid] is None],
                )
            for sid in landing:
                if record.landed_s[sid] is not None:
                    logger.info(
                        "system %d landed and disarmed in %.1f s", sid, record.landed_s[sid]
                    )
        return record
