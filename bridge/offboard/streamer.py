"""Background streaming of each UAV's latest setpoint, and its heartbeat, over MAVLink links.

The run loop only calls :meth:`SetpointStreamer.update`, which stores the setpoint and returns;
a thread sends every UAV's latest setpoint at a fixed rate (PX4 leaves offboard mode when
setpoints arrive at under 2 Hz) and a HEARTBEAT per UAV at 1 Hz. Each UAV's frames carry its
own identity: source system = the UAV's system id (the companion-computer convention), target =
(that system id, the autopilot component). Links may be one per UAV or one shared by all; the
streamer does not open or close them, so stop it before closing them.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType, TracebackType

from pymavlink.dialects.v20 import common as mavlink2

from bridge.codec.identity import BootClock, MavIdentity, offboard_heartbeat
from bridge.codec.setpoints import Setpoint, encode_setpoint
from bridge.errors import StreamerError
from bridge.transport.links import MavLink

__all__ = ["SetpointStreamer", "StreamerSettings", "StreamerStats"]

logger = logging.getLogger(__name__)

_PX4_MIN_OFFBOARD_RATE_HZ = 2.0
_MAX_RATE_HZ = 1000.0


@dataclass(frozen=True)
class StreamerSettings:
    """Rates and addressing of a :class:`SetpointStreamer`."""

    rate_hz: float = 20.0
    """Setpoint rate per UAV, Hz; above 2 (PX4 leaves offboard below 2 Hz), at most 1000."""

    heartbeat_hz: float = 1.0
    """HEARTBEAT rate per UAV, Hz, in (0, rate_hz]."""

    target_component: int = mavlink2.MAV_COMP_ID_AUTOPILOT1
    """Component id setpoints are addressed to, 0..255; default 1 (the autopilot)."""

    stale_after_s: float | None = None
    """Stop sending a UAV's setpoint once it is older than this, s (> 0), so the autopilot's
    offboard failsafe engages if the run stalls; None keeps sending the last one."""

    def __post_init__(self) -> None:
        if not (_PX4_MIN_OFFBOARD_RATE_HZ < self.rate_hz <= _MAX_RATE_HZ):
            raise ValueError(
                f"rate_hz must be in ({_PX4_MIN_OFFBOARD_RATE_HZ}, {_MAX_RATE_HZ}], "
                f"got {self.rate_hz!r}"
            )
        if not (0.0 < self.heartbeat_hz <= self.rate_hz):
            raise ValueError(
                f"heartbeat_hz must be in (0, rate_hz={self.rate_hz}], got {self.heartbeat_hz!r}"
            )
        component = self.target_component
        is_int = isinstance(component, int) and not isinstance(component, bool)
        if not (is_int and 0 <= component <= 255):
            raise ValueError(f"target_component must be an int in 0..255, got {component!r}")
        stale = self.stale_after_s
        if stale is not None and not (math.isfinite(stale) and stale > 0.0):
            raise ValueError(f"stale_after_s must be None or a finite number > 0, got {stale!r}")


@dataclass(frozen=True)
class StreamerStats:
    """Counters of a :class:`SetpointStreamer` (a snapshot)."""

    setpoints_sent: Mapping[int, int]
    """SET_POSITION_TARGET_LOCAL_NED frames the links took, per system id."""

    heartbeats_sent: Mapping[int, int]
    """HEARTBEAT frames the links took, per system id."""

    send_errors: int
    """Frames a link did not take (see the links' own counters for why)."""

    stale_skips: int
    """Setpoints withheld because they were older than ``stale_after_s``."""

    overruns: int
    """Setpoint ticks that started more than one period late (the schedule then restarts)."""


def _advance(tick: float, period: float, now: float) -> tuple[float, bool]:
    """Next tick of a fixed-rate schedule; restart it rather than burst when a period was lost."""
    tick += period
    if tick <= now:
        return now + period, True
    return tick, False


class SetpointStreamer:
    """Sends each UAV's latest setpoint at a fixed rate from a background thread.

    Args:
        links: One link shared by all UAVs, or a link per UAV keyed by system id.
        identities: The UAVs, one identity each (unique system ids).
        settings: Rates and addressing; default 20 Hz setpoints, 1 Hz heartbeats.
        clock: Source of ``time_boot_ms``; a new :class:`BootClock` by default.
    """

    def __init__(
        self,
        links: MavLink | Mapping[int, MavLink],
        identities: Sequence[MavIdentity],
        settings: StreamerSettings | None = None,
        *,
        clock: BootClock | None = None,
    ) -> None:
        self._identities = tuple(identities)
        if not self._identities:
            raise ValueError("identities must name at least one UAV, got none")
        system_ids = [identity.system_id for identity in self._identities]
        if len(set(system_ids)) != len(system_ids):
            raise ValueError(f"identities must have unique system ids, got {system_ids}")
        if isinstance(links, MavLink):
            self._links = {system_id: links for system_id in system_ids}
        else:
            if set(links) != set(system_ids):
                raise ValueError(
                    f"links must be keyed by the identities' system ids {sorted(system_ids)}, "
                    f"got keys {sorted(links)}"
                )
            self._links = dict(links)
        self._settings = StreamerSettings() if settings is None else settings
        self._clock = BootClock() if clock is None else clock
        self._lock = threading.Lock()
        self._latest: dict[int, tuple[Setpoint, float]] = {}
        self._setpoints_sent: Counter[int] = Counter()
        self._heartbeats_sent: Counter[int] = Counter()
        self._send_errors = 0
        self._stale_skips = 0
        self._overruns = 0
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: Exception | None = None

    @property
    def settings(self) -> StreamerSettings:
        """The rates and addressing in use."""
        return self._settings

    @property
    def is_running(self) -> bool:
        """Whether the sending thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def update(self, system_id: int, setpoint: Setpoint) -> None:
        """Replace a UAV's setpoint; returns at once (the thread sends it on its next tick).

        Args:
            system_id: The UAV's system id.
            setpoint: Its new setpoint.

        Raises:
            ValueError: ``system_id`` is not one of the streamed UAVs.
            TypeError: ``setpoint`` is not a :class:`Setpoint`.
        """
        if system_id not in self._links:
            raise ValueError(
                f"system_id={system_id!r} is not streamed; streamed ids are {sorted(self._links)}"
            )
        if not isinstance(setpoint, Setpoint):
            raise TypeError(f"setpoint must be a Setpoint, got {type(setpoint).__name__}")
        stamped = (setpoint, time.monotonic())
        with self._lock:
            self._latest[system_id] = stamped

    def start(self) -> None:
        """Start the sending thread (once per streamer).

        Raises:
            StreamerError: Already started, or a link is not open.
        """
        if self._thread is not None:
            raise StreamerError("streamer was already started; make a new one to restart")
        closed = sorted(sid for sid, link in self._links.items() if not link.is_open)
        if closed:
            raise StreamerError(f"links of system ids {closed} are not open")
        self._thread = threading.Thread(
            target=self._run, name="mavlink-setpoint-streamer", daemon=True
        )
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the sending thread and wait for it.

        Args:
            timeout: Longest wait for the thread, s.

        Raises:
            StreamerError: The thread had stopped on an unexpected error (chained).
        """
        if self._thread is None:
            return
        self._stop_event.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            logger.warning("setpoint streamer thread did not stop within %.1f s", timeout)
        if self._error is not None:
            raise StreamerError("setpoint streamer thread failed") from self._error

    def __enter__(self) -> SetpointStreamer:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()

    def stats(self) -> StreamerStats:
        """A snapshot of the counters."""
        with self._lock:
            return StreamerStats(
                setpoints_sent=MappingProxyType(dict(self._setpoints_sent)),
                heartbeats_sent=MappingProxyType(dict(self._heartbeats_sent)),
                send_errors=self._send_errors,
                stale_skips=self._stale_skips,
                overruns=self._overruns,
            )

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # thread boundary: keep it for stop() to raise
            self._error = exc
            logger.exception("setpoint streamer stopped on an error")

    def _loop(self) -> None:
        period = 1.0 / self._settings.rate_hz
        heartbeat_period = 1.0 / self._settings.heartbeat_hz
        next_setpoint = next_heartbeat = time.monotonic()
        while not self._stop_event.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                self._send_heartbeats()
                next_heartbeat, _ = _advance(next_heartbeat, heartbeat_period, now)
            if now >= next_setpoint:
                self._send_setpoints(now)
                next_setpoint, late = _advance(next_setpoint, period, now)
                if late:
                    with self._lock:
                        self._overruns += 1
            self._stop_event.wait(max(0.0, min(next_setpoint, next_heartbeat) - time.monotonic()))

    def _count(self, sent: bool, counter: Counter[int], system_id: int) -> None:
        with self._lock:
            if sent:
                counter[system_id] += 1
            else:
                self._send_errors += 1

    def _send_heartbeats(self) -> None:
        for identity in self._identities:
            sent = self._links[identity.system_id].send(offboard_heartbeat(), identity)
            self._count(sent, self._heartbeats_sent, identity.system_id)

    def _send_setpoints(self, now: float) -> None:
        with self._lock:
            latest = dict(self._latest)
        time_boot_ms = self._clock.time_boot_ms()
        stale_after_s = self._settings.stale_after_s
        for identity in self._identities:
            entry = latest.get(identity.system_id)
            if entry is None:
                continue
            setpoint, stamp = entry
            if stale_after_s is not None and now - stamp > stale_after_s:
                with self._lock:
                    self._stale_skips += 1
                continue
            msg = encode_setpoint(
                setpoint,
                target_system=identity.system_id,
                target_component=self._settings.target_component,
                time_boot_ms=time_boot_ms,
            )
            sent = self._links[identity.system_id].send(msg, identity)
            self._count(sent, self._setpoints_sent, identity.system_id)
