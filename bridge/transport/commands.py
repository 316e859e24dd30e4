"""Commands that must be acknowledged: COMMAND_LONG resent until its COMMAND_ACK, bounded in time.

The MAVLink command protocol: the sender resends a COMMAND_LONG (``confirmation`` counting the
resends) until the target answers COMMAND_ACK for that command. ``MAV_RESULT_IN_PROGRESS`` holds
off resending, ``MAV_RESULT_TEMPORARILY_REJECTED`` is tried again until the time is up, any other
result other than ``ACCEPTED`` ends the command at once.

:class:`CommandSender` does not read the links itself: whoever reads them hands it every message
(:meth:`CommandSender.absorb`) and lends it a ``pump(timeout)`` that reads for at most
``timeout`` seconds, so that commands can run while telemetry keeps being taken in.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from bridge.codec.commands import CommandSpec, command_long, result_name
from bridge.codec.identity import MavIdentity
from bridge.errors import CommandRejectedError, CommandTimeoutError
from bridge.transport.links import MavLink

__all__ = ["CommandOutcome", "CommandRequest", "CommandSender"]

logger = logging.getLogger(__name__)

Pump = Callable[[float], None]
"""Reads the links for at most the given seconds, handing what arrives to ``absorb``."""


@dataclass(frozen=True)
class CommandRequest:
    """A command for one vehicle, and where and as whom to send it."""

    link: MavLink
    """The link the vehicle is on."""
    sender: MavIdentity
    """Source system and component stamped on the COMMAND_LONG."""
    target_system: int
    """The vehicle's system id."""
    spec: CommandSpec
    """The command and its parameters."""
    target_component: int = mavlink2.MAV_COMP_ID_AUTOPILOT1
    """The vehicle's autopilot component."""


@dataclass(frozen=True)
class CommandOutcome:
    """How a command ended (accepted: errors are raised)."""

    target_system: int
    """The vehicle's system id."""
    command: str
    """The command as sent, e.g. ``MAV_CMD_DO_SET_MODE(1, 6)``."""
    result: str
    """The MAV_RESULT name of the answer."""
    attempts: int
    """COMMAND_LONG frames sent (1 + resends)."""
    seconds: float
    """From the first transmission to the accepting COMMAND_ACK, s."""


class _Pending:
    def __init__(self, request: CommandRequest, now: float) -> None:
        self.request = request
        self.started = now
        self.next_send = now
        self.attempts = 0
        self.last_result: int | None = None
        self.in_progress = False


class CommandSender:
    """Runs acknowledged commands, several at a time (one per vehicle and command number)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._acks: dict[tuple[int, int], list[int]] = {}

    def absorb(self, messages: Iterable[mavlink2.MAVLink_message]) -> None:
        """Take in received messages; COMMAND_ACKs of running commands are kept."""
        for msg in messages:
            if msg.get_type() != "COMMAND_ACK":
                continue
            key = (msg.get_srcSystem(), msg.command)
            with self._lock:
                if key in self._acks:
                    self._acks[key].append(msg.result)

    def run(
        self,
        requests: Sequence[CommandRequest],
        *,
        pump: Pump,
        timeout_s: float,
        retry_s: float,
    ) -> list[CommandOutcome]:
        """Send each request until it is accepted; all run at once.

        Args:
            requests: At most one per (vehicle, command number).
            pump: Reads the links for at most the given time (see the module docstring).
            timeout_s: Longest wait for each command's acceptance, s.
            retry_s: Resend interval while no answer came, s.

        Returns:
            One outcome per request, in order.

        Raises:
            CommandRejectedError: A vehicle answered other than ACCEPTED (IN_PROGRESS waits;
                TEMPORARILY_REJECTED is retried until ``timeout_s``). The message names the
                vehicle, the command and the result.
            CommandTimeoutError: A vehicle never answered within ``timeout_s``.
        """
        keys = [(r.target_system, r.spec.command) for r in requests]
        if len(set(keys)) != len(keys):
            raise ValueError(f"requests must be one per (system, command), got {keys}")
        now = time.monotonic()
        pending = {key: _Pending(r, now) for key, r in zip(keys, requests, strict=True)}
        outcomes: dict[tuple[int, int], CommandOutcome] = {}
        with self._lock:
            for key in keys:
                self._acks[key] = []
        try:
            while pending:
                now = time.monotonic()
                for key, p in list(pending.items()):
                    self._collect(key, p, now, outcomes, pending, retry_s)
                for p in list(pending.values()):
                    if now - p.started > timeout_s:
                        self._give_up(p, timeout_s)
                    if now >= p.next_send and not p.in_progress:
                        self._send(p)
                        p.next_send = now + retry_s
                if pending:
                    wake = min(p.next_send for p in pending.values())
                    deadline = min(p.started + timeout_s for p in pending.values())
                    pump(max(0.0, min(wake, deadline + 1e-3) - time.monotonic()))
        finally:
            with self._lock:
                for key in keys:
                    self._acks.pop(key, None)
        return [outcomes[key] for key in keys]

    def _collect(
        self,
        key: tuple[int, int],
        p: _Pending,
        now: float,
        outcomes: dict[tuple[int, int], CommandOutcome],
        pending: dict[tuple[int, int], _Pending],
        retry_s: float,
    ) -> None:
        with self._lock:
            answers, self._acks[key] = self._acks[key], []
        for result in answers:
            p.last_result = result
            if result == mavlink2.MAV_RESULT_ACCEPTED:
                outcomes[key] = CommandOutcome(
                    p.request.target_system,
                    p.request.spec.describe(),
                    result_name(result),
                    p.attempts,
                    now - p.started,
                )
                del pending[key]
                logger.debug("system %d: %s accepted", key[0], p.request.spec.describe())
                return
            if result == mavlink2.MAV_RESULT_IN_PROGRESS:
                p.in_progress = True
            elif result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED:
                p.in_progress = False
                p.next_send = max(p.next_send, now + retry_s)
            else:
                raise CommandRejectedError(
                    f"system {key[0]}: {p.request.spec.describe()} was refused: "
                    f"{result_name(result)} (after {p.attempts} attempt(s))",
                    system_id=key[0],
                    command=key[1],
                    result=result,
                )

    @staticmethod
    def _give_up(p: _Pending, timeout_s: float) -> None:
        r = p.request
        if p.last_result is not None:
            raise CommandRejectedError(
                f"system {r.target_system}: {r.spec.describe()} was refused: "
                f"{result_name(p.last_result)} (still, after {p.attempts} attempt(s) in "
                f"{timeout_s:g} s)",
                system_id=r.target_system,
                command=r.spec.command,
                result=p.last_result,
            )
        raise CommandTimeoutError(
            f"system {r.target_system}: no COMMAND_ACK for {r.spec.describe()} within "
            f"{timeout_s:g} s ({p.attempts} attempt(s) on {r.link.url!r})",
            system_id=r.target_system,
            command=r.spec.command,
            result=None,
        )

    @staticmethod
    def _send(p: _Pending) -> None:
        r = p.request
        msg = command_long(
            r.spec,
            target_system=r.target_system,
            target_component=r.target_component,
            confirmation=p.attempts,
        )
        r.link.send(msg, r.sender)
        p.attempts += 1
