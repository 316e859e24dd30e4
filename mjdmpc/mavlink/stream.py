"""Streaming a run's setpoints over MAVLink: a closed-loop observer, and a real-time pacer.

:class:`MavlinkStreamObserver` watches the loop (``run_closed_loop(..., observers=[obs])``): at
each control step it converts every UAV's command ``u_i`` at its measured attitude
``state[i, 3:6]`` into a setpoint (:func:`bridge.setpoint_from_command`) and hands it to a
:class:`bridge.SetpointStreamer`, which sends the latest one per UAV at ``rate_hz`` (20 Hz) with
heartbeats at ``heartbeat_hz`` (1 Hz) from its own thread. UAV ``i`` is system id ``i + 1``. The
position + velocity mode sends the MPC's predicted next position ``step.predictions[i, 0]``.

Links: one URL is one link shared by all UAVs (setpoints told apart by target system); several
URLs are one link per UAV, in system-id order. Sending never blocks, so an absent or slow
consumer never slows the run. Without pacing the run goes as fast as it can (the vehicle then
sees one setpoint in many); :class:`RealtimePacer` (``realtime=True``) holds each step until its
time comes on the wall clock.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np

from bridge import (
    MavIdentity,
    MavLink,
    SetpointMode,
    SetpointStreamer,
    StreamerError,
    StreamerSettings,
    StreamerStats,
    setpoint_from_command,
)
from controllers.step import ControllerStep

__all__ = [
    "MODES",
    "MavlinkStreamObserver",
    "RealtimePacer",
    "StreamSettings",
    "add_arguments",
    "observer_from_args",
    "split_urls",
]

logger = logging.getLogger(__name__)

MODES = {
    "velocity-ned": SetpointMode.VELOCITY_LOCAL_NED,
    "body-frd": SetpointMode.VELOCITY_BODY_FRD,
    "position-velocity-ned": SetpointMode.POSITION_VELOCITY_LOCAL_NED,
}
"""Command-line names of the setpoint modes."""


def split_urls(text: str) -> tuple[str, ...]:
    """The connection strings of ``--mavlink URL[,URL...]``.

    A part that is only digits is the baud rate of the serial URL before it
    (``/dev/ttyACM0,921600``), as mavutil writes them.

    Raises:
        ValueError: No URL, or an empty one.
    """
    urls: list[str] = []
    for part in text.split(","):
        part = part.strip()
        if part.isdigit() and urls:
            urls[-1] = f"{urls[-1]},{part}"
        elif part:
            urls.append(part)
        else:
            raise ValueError(f"--mavlink: empty connection string in {text!r}")
    return tuple(urls)


@dataclass(frozen=True)
class StreamSettings:
    """What to stream and how fast."""

    rate_hz: float = 20.0
    """Setpoint rate per UAV (Hz), in (2, 1000]."""
    heartbeat_hz: float = 1.0
    """HEARTBEAT rate per UAV (Hz), in (0, rate_hz]."""
    mode: SetpointMode = SetpointMode.VELOCITY_LOCAL_NED
    """Frame and type mask of the setpoints."""
    realtime: bool = False
    """Pace the loop to wall-clock time (else as fast as possible)."""
    speed: float = 1.0
    """Simulated seconds per wall-clock second when pacing, > 0."""
    tlog_path: Path | None = None
    """Record the frames sent here; with several links, one file per link with ``-sys<id>``
    before the suffix. None records nothing."""

    def __post_init__(self) -> None:
        StreamerSettings(rate_hz=self.rate_hz, heartbeat_hz=self.heartbeat_hz)
        if not isinstance(self.mode, SetpointMode):
            raise ValueError(f"mode must be a SetpointMode, got {self.mode!r}")
        if not (isinstance(self.speed, int | float) and math.isfinite(self.speed)) or (
            self.speed <= 0.0
        ):
            raise ValueError(f"speed must be a finite number > 0, got {self.speed!r}")


class RealtimePacer:
    """Holds each control step until its time on the wall clock: ``t / speed`` after the first.

    An observer of the closed loop by itself, or part of :class:`MavlinkStreamObserver`.

    Args:
        speed: Simulated seconds per wall-clock second, > 0.
        clock: Monotonic time source (s).
        sleep: How to wait (s).
    """

    def __init__(
        self,
        speed: float = 1.0,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"speed must be a finite number > 0, got {speed!r}")
        self.speed = speed
        self._clock = clock
        self._sleep = sleep
        self._origin: float | None = None
        self.late_max_s = 0.0
        """Largest lateness of a step behind its wall-clock time (s)."""

    def wait(self, t: float) -> None:
        """Return at wall-clock time ``origin + t / speed``; the first call sets the origin."""
        now = self._clock()
        if self._origin is None:
            self._origin = now - t / self.speed
        delay = self._origin + t / self.speed - now
        if delay > 0.0:
            self._sleep(delay)
        else:
            self.late_max_s = max(self.late_max_s, -delay)

    def on_step(self, t: float, state: np.ndarray, step: ControllerStep) -> None:
        """Observer hook: waits for ``t``."""
        self.wait(t)


class MavlinkStreamObserver:
    """Streams every UAV's setpoint while a run goes; a context manager (opens the links).

    Args:
        urls: One connection string (a link shared by all UAVs) or n of them (a link each).
        n: Number of UAVs, 1..255.
        settings: Rates, mode, pacing and .tlog.

    Raises:
        ValueError: No URL, or neither 1 nor n of them.
    """

    def __init__(
        self, urls: str | Sequence[str], n: int, settings: StreamSettings | None = None
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 255:
            raise ValueError(f"n must be an int in 1..255, got {n!r}")
        self.urls = (urls,) if isinstance(urls, str) else tuple(urls)
        if len(self.urls) not in (1, n):
            raise ValueError(
                f"--mavlink needs one URL (shared by all UAVs) or one per UAV ({n}), "
                f"got {len(self.urls)}: {list(self.urls)}"
            )
        self.n = n
        self.settings = StreamSettings() if settings is None else settings
        self._identities = [MavIdentity(i + 1) for i in range(n)]
        self._pacer = RealtimePacer(self.settings.speed) if self.settings.realtime else None
        self._stack: contextlib.ExitStack | None = None
        self._streamer: SetpointStreamer | None = None
        self._last_stats: StreamerStats | None = None
        self._t_last: float | None = None
        self._dt_last: float | None = None

    def _tlog(self, system_id: int | None) -> Path | None:
        path = self.settings.tlog_path
        if path is None or system_id is None:
            return path
        path = Path(path)
        return path.with_name(f"{path.stem}-sys{system_id}{path.suffix}")

    def open(self) -> MavlinkStreamObserver:
        """Open the links and start the streamer (heartbeats begin at once).

        Raises:
            LinkError: A link cannot be opened.
        """
        with contextlib.ExitStack() as stack:
            if len(self.urls) == 1:
                link = stack.enter_context(
                    MavLink(self.urls[0], self._identities[0], tlog_path=self._tlog(None))
                )
                links: MavLink | dict[int, MavLink] = link
            else:
                links = {
                    ident.system_id: stack.enter_context(
                        MavLink(url, ident, tlog_path=self._tlog(ident.system_id))
                    )
                    for url, ident in zip(self.urls, self._identities, strict=True)
                }
            s = self.settings
            streamer = SetpointStreamer(
                links, self._identities, StreamerSettings(s.rate_hz, s.heartbeat_hz)
            )
            streamer.start()
            stack.callback(streamer.stop)
            self._streamer = streamer
            self._stack = stack.pop_all()
        return self

    def close(self) -> None:
        """Stop the streamer and close the links; closing a closed observer does nothing."""
        stack, self._stack = self._stack, None
        if stack is None:
            return
        self._last_stats = self.stats()
        self._streamer = None
        stack.close()
        logger.info("streamed setpoints: %s", self._last_stats)

    def __enter__(self) -> MavlinkStreamObserver:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.hold_last_step()
        self.close()

    def hold_last_step(self) -> None:
        """When pacing, keep streaming the last command until its interval ends on the wall
        clock (as long as the step before it), so a real-time run lasts its full time."""
        if self._pacer is not None and self._t_last is not None and self._dt_last is not None:
            self._pacer.wait(self._t_last + self._dt_last)

    def on_step(self, t: float, state: np.ndarray, step: ControllerStep) -> None:
        """Hand each UAV's setpoint for the step to the streamer (pacing first if asked).

        Args:
            t: Time at which ``step.u`` is applied (s).
            state: (n, 6) measured state [x, y, z, phi, theta, psi], ENU, rad.
            step: The controller's step: ``u`` (n, 6) FLU, ``predictions`` (n, H, 3) ENU.

        Raises:
            StreamerError: The observer is not open.
            ValueError: A command or attitude that cannot be sent (not finite, gimbal lock).
        """
        if self._streamer is None:
            raise StreamerError("MavlinkStreamObserver is not open; use it as a context manager")
        if self._pacer is not None:
            self._pacer.wait(t)
        if self._t_last is not None:
            self._dt_last = t - self._t_last
        self._t_last = t
        mode = self.settings.mode
        for i, identity in enumerate(self._identities):
            position = step.predictions[i, 0] if mode.uses_position else None
            setpoint = setpoint_from_command(step.u[i], state[i, 3:6], mode=mode, position=position)
            self._streamer.update(identity.system_id, setpoint)

    def stats(self) -> StreamerStats | None:
        """The streamer's counters (the last ones once closed; None before opening)."""
        return self._streamer.stats() if self._streamer is not None else self._last_stats


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--mavlink`` and its options to the ``run`` command's parser."""
    g = parser.add_argument_group("MAVLink streaming")
    g.add_argument(
        "--mavlink",
        metavar="URL[,URL...]",
        help="stream each UAV's setpoints (system ids 1..n): one mavutil URL shared by all, "
        "or one per UAV, e.g. udpout:127.0.0.1:14540",
    )
    g.add_argument(
        "--mavlink-mode",
        choices=sorted(MODES),
        default="velocity-ned",
        help="setpoint frame and mask (default: velocity-ned)",
    )
    g.add_argument(
        "--mavlink-rate-hz", type=float, default=20.0, help="setpoint rate per UAV (default: 20)"
    )
    g.add_argument("--mavlink-tlog", type=Path, metavar="PATH", help="record what is sent")
    g.add_argument(
        "--realtime",
        nargs="?",
        type=float,
        const=1.0,
        metavar="SPEED",
        help="pace the run to wall-clock time (optionally SPEED times faster)",
    )


def observer_from_args(args: argparse.Namespace, n: int) -> MavlinkStreamObserver | None:
    """The observer ``--mavlink`` asks for (not open), or None without ``--mavlink``.

    Raises:
        ValueError: Bad URLs or options (the message names them), or ``--realtime`` without
            ``--mavlink``.
    """
    if args.mavlink is None:
        if args.realtime is not None:
            raise ValueError("--realtime paces the MAVLink stream: give --mavlink URL too")
        return None
    settings = StreamSettings(
        rate_hz=args.mavlink_rate_hz,
        mode=MODES[args.mavlink_mode],
        realtime=args.realtime is not None,
        speed=1.0 if args.realtime is None else args.realtime,
        tlog_path=args.mavlink_tlog,
    )
    return MavlinkStreamObserver(split_urls(args.mavlink), n, settings)
