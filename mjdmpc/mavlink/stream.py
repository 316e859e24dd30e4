"""Streaming a run's setpoints over MAVLink: a closed-loop observer, and a real-time pacer.

:class:`MavlinkStreamObserver` watches the loop (``run_closed_loop(..., observers=[obs])``): at
each control step it converts every UAV's command ``u_i`` at its measured attitude
``state[i, 3:6]`` into a setpoint (:func:`bridge.setpoint_from_command`) and hands it to a
:class:`bridge.SetpointStreamer`, which sends the latest one per UAV at ``rate_hz`` (20 Hz) with
heartbeats at ``heartbeat_hz`` (1 Hz) from its own thread. UAV ``i`` is system id ``i + 1``. The
position + velocity mode sends the MPC's predicted next position ``step.predictions[i, 0]``.

Links: one URL is one link shared by all UAVs (system ids 1..n, setpoints told apart by target
system); several URLs are one link per UAV, and UAV ``i`` is the vehicle on link ``i``, its
system id learnt from the vehicle's HEARTBEAT or LOCAL_POSITION_NED within ``probe_s`` (as
:class:`~mjdmpc.mavlink.plant.MavlinkPlant` does; a link that stays silent is streamed to as
system ``i + 1``). Sending never blocks, so an absent or slow consumer never slows the run. A
thread reads the links (a ``udpin`` link learns its peer from what arrives) and keeps each
vehicle's status and local position.

Autopilots: unless takeover is off, :meth:`MavlinkStreamObserver.open` listens for
``probe_s``; vehicles that answer with a PX4 or ArduPilot HEARTBEAT are taken into offboard
control and armed (:class:`bridge.offboard.handshake.OffboardTakeover`), each step checks they
stay so (:class:`bridge.errors.OffboardLostError` ends the run) and closing holds or lands
them. Position setpoints are converted into each vehicle's own local frame, placed at the first
step by :func:`bridge.offboard.origins.place_origins` (the run's first state gives the starts).

Without pacing the run goes as fast as it can (the vehicle then
sees one setpoint in many); :class:`RealtimePacer` (``realtime=True``) holds each step until its
time comes on the wall clock. With ``follow_m``, each step is also held until the vehicles under
control have caught up with the run (:class:`~mjdmpc.mavlink.follow.VehicleGate`), and the
clock resumes from there: the run goes at the pace of the slowest vehicle.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    MavIdentity,
    MavLink,
    Setpoint,
    SetpointMode,
    SetpointStreamer,
    StreamerError,
    StreamerSettings,
    StreamerStats,
    setpoint_from_command,
)
from bridge.errors import BridgeError
from bridge.frames import ned_to_enu
from bridge.offboard.handshake import OffboardTakeover, TakeoverSettings, Vehicle
from bridge.offboard.monitor import VehicleMonitor
from bridge.offboard.origins import OriginSource, Placement, place_origins
from bridge.transport.links import LinkSigning, wait_readable
from bridge.transport.links import split_urls as _split
from controllers.step import ControllerStep
from mjdmpc.mavlink import plant as mavlink_plant
from mjdmpc.mavlink.follow import VehicleGate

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

_HOLD = Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0)
"""Zero NED velocity and yaw rate: streamed while control is taken."""

MODES = {
    "velocity-ned": SetpointMode.VELOCITY_LOCAL_NED,
    "body-frd": SetpointMode.VELOCITY_BODY_FRD,
    "position-velocity-ned": SetpointMode.POSITION_VELOCITY_LOCAL_NED,
}
"""Command-line names of the setpoint modes."""

FOLLOW_M = 3.0
"""Default ``--max-lag`` (m): how far a streamed vehicle may fall behind its position in the run
before the run waits for it. PX4 follows a streamed run about 1.1-1.2 s behind (3-4 m at the
run's speeds); with this, 0.35-0.6 s after the take-off, where the run waits on 8-11 of 71
steps of paper-2. A tolerance of 1 m holds the run on a third to a half of its steps, and the
vehicles' stops and starts then cost more separation than they save (docs/mavlink.md)."""


def split_urls(text: str) -> tuple[str, ...]:
    """The connection strings of ``--mavlink URL[,URL...]`` (see
    :func:`bridge.transport.links.split_urls`).

    Raises:
        ValueError: No URL, or an empty one (the message names ``--mavlink``).
    """
    try:
        return _split(text)
    except ValueError as e:
        raise ValueError(f"--mavlink: {e}") from None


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
    """Record the frames sent here; with several links, one file per link with ``-sys<i>``
    before the suffix (``i`` = 1..n, the link's place in the list). None records nothing."""
    takeover: TakeoverSettings = field(default_factory=TakeoverSettings)
    """Whether and how autopilots are taken into offboard control and handed back."""
    probe_s: float = 0.3
    """How long :meth:`MavlinkStreamObserver.open` listens for the far ends (s), > 0: with
    several links, for each vehicle to say its system id; with takeover on, for autopilots.
    An autopilot's telemetry arrives within it (PX4 streams tens of messages a second); its
    HEARTBEAT is then waited for. A far end silent this long is only streamed to."""
    origin: OriginSource = OriginSource.AUTO
    """How each vehicle's local frame is placed in the run's world (position setpoints)."""
    origins: tuple[tuple[float, float, float], ...] | None = None
    """Explicit world ENU origins of the vehicles' local frames (m); None: by ``origin``."""
    signing: LinkSigning | None = None
    """MAVLink 2 signing of the links; None: unsigned."""
    follow_m: float | None = None
    """Hold each step until no vehicle taken into offboard control is more than this far
    behind its position in the run (m, > 0, along the run's path;
    :class:`~mjdmpc.mavlink.follow.VehicleGate`); D_margin / 2 suits. None: the run does not
    wait for them."""
    follow_timeout_s: float = 10.0
    """Longest wait of one step for the vehicles (s), > 0; past it the run ends with
    :class:`~mjdmpc.mavlink.follow.VehicleLagError`."""

    def __post_init__(self) -> None:
        StreamerSettings(rate_hz=self.rate_hz, heartbeat_hz=self.heartbeat_hz)
        if not (math.isfinite(self.probe_s) and self.probe_s > 0.0):
            raise ValueError(f"probe_s must be a finite number > 0, got {self.probe_s!r}")
        if not isinstance(self.mode, SetpointMode):
            raise ValueError(f"mode must be a SetpointMode, got {self.mode!r}")
        if not (isinstance(self.speed, int | float) and math.isfinite(self.speed)) or (
            self.speed <= 0.0
        ):
            raise ValueError(f"speed must be a finite number > 0, got {self.speed!r}")
        for name in ("follow_m", "follow_timeout_s"):
            value = getattr(self, name)
            if value is None and name == "follow_m":
                continue
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.follow_m is not None and not self.mode.uses_position:
            raise ValueError(
                f"follow_m needs a mode that sends positions (the vehicles are held at the "
                f"run's positions while it waits for them), got {self.mode.name}"
            )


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
        self.realtime = True
        """It holds the run to the wall clock (:class:`mjdmpc.loop.Observer`)."""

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

    def shift(self, seconds: float) -> None:
        """Move the wall-clock times of the steps to come ``seconds`` later (a hold that the
        run should not make up for by hurrying)."""
        if self._origin is not None:
            self._origin += seconds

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
        self._identities: list[MavIdentity] = []
        self._ids_lock = threading.Lock()
        self._system_ids: list[int | None] = []
        self._clash: str | None = None
        self._monitor = VehicleMonitor()
        self._pacer = RealtimePacer(self.settings.speed) if self.settings.realtime else None
        self.realtime = self.settings.realtime
        """Whether it holds the run to the wall clock (:class:`mjdmpc.loop.Observer`)."""
        self._stack: contextlib.ExitStack | None = None
        self._streamer: SetpointStreamer | None = None
        self._last_stats: StreamerStats | None = None
        self._t_last: float | None = None
        self._dt_last: float | None = None
        self._links: list[MavLink] = []
        self._takeover: OffboardTakeover | None = None
        self._reader: threading.Thread | None = None
        self._reading = threading.Event()
        self._track_lock = threading.Lock()
        self._heard = [False] * n
        self._local = np.full((n, 3), np.nan)
        self._track: list[list[tuple[float, np.ndarray]]] = [[] for _ in range(n)]
        self._placement: Placement | None = None
        self._gate: VehicleGate | None = None
        self._step_times: list[tuple[float, float]] = []

    def _tlog(self, system_id: int | None) -> Path | None:
        path = self.settings.tlog_path
        if path is None or system_id is None:
            return path
        path = Path(path)
        return path.with_name(f"{path.stem}-sys{system_id}{path.suffix}")

    def open(self) -> MavlinkStreamObserver:
        """Open the links and start the streamer (with several links, once each vehicle has
        said its system id or ``probe_s`` has passed).

        Raises:
            LinkError: A link cannot be opened.
            ValueError: One system id answers on two links.
        """
        s = self.settings
        shared = len(self.urls) == 1
        self._system_ids = list(range(1, self.n + 1)) if shared else [None] * self.n
        self._clash = None
        self._monitor = VehicleMonitor()
        with contextlib.ExitStack() as stack:
            self._links = [
                stack.enter_context(
                    MavLink(
                        url,
                        MavIdentity(k + 1),
                        tlog_path=self._tlog(None if shared else k + 1),
                        signing=s.signing,
                    )
                )
                for k, url in enumerate(self.urls)
            ]
            self._reading.set()
            self._reader = threading.Thread(
                target=self._read, name="mavlink-stream-reader", daemon=True
            )
            self._reader.start()
            stack.callback(self._stop_reading)
            if not shared:
                self._identify()
            self._identities = [MavIdentity(sid) for sid in self._system_ids if sid is not None]
            links: MavLink | dict[int, MavLink] = (
                self._links[0]
                if shared
                else {
                    ident.system_id: link
                    for ident, link in zip(self._identities, self._links, strict=True)
                }
            )
            streamer = SetpointStreamer(
                links, self._identities, StreamerSettings(s.rate_hz, s.heartbeat_hz)
            )
            streamer.start()
            stack.callback(streamer.stop)
            self._streamer = streamer
            vehicles = [
                Vehicle(self._link_of(i), ident, ident.system_id)
                for i, ident in enumerate(self._identities)
            ]
            self._takeover = OffboardTakeover(vehicles, s.takeover, monitor=self._monitor)
            if s.takeover.enabled:
                self._take_control()
            self._gate = (
                None
                if s.follow_m is None
                else VehicleGate(self._world_positions, s.follow_m, timeout_s=s.follow_timeout_s)
            )
            self._stack = stack.pop_all()
        return self

    def _link_of(self, i: int) -> MavLink:
        return self._links[0] if len(self._links) == 1 else self._links[i]

    @property
    def system_ids(self) -> tuple[int | None, ...]:
        """Each UAV's system id (None while its link has not said, before open ends)."""
        return tuple(self._system_ids)

    def _identify(self) -> None:
        """Learn which system id answers on each link (open's part with several links); links
        silent for ``probe_s`` keep their place's id, or the lowest free one."""
        for link in self._links:  # tells a vehicle that answers whoever writes where we are
            link.send(mavlink2.MAVLink_timesync_message(0, time.monotonic_ns()))
        deadline = time.monotonic() + self.settings.probe_s
        while time.monotonic() < deadline and None in self._system_ids and self._clash is None:
            time.sleep(0.01)
        with self._ids_lock:
            if self._clash is not None:
                raise ValueError(self._clash)
            free = sorted(set(range(1, 256)) - set(self._system_ids))
            for k, sid in enumerate(self._system_ids):
                if sid is None:
                    sid = k + 1 if k + 1 in free else free[0]
                    free.remove(sid)
                    self._system_ids[k] = sid
                    logger.info(
                        "nothing on %s said its system id within %.1f s: streaming to it as "
                        "system %d",
                        self._links[k].url,
                        self.settings.probe_s,
                        sid,
                    )

    def _learn(self, k: int, msg: mavlink2.MAVLink_message) -> None:
        sid = mavlink_plant.announced_system_id(msg)
        if sid is None:
            return
        with self._ids_lock:
            if self._system_ids[k] is not None:
                return
            if sid in self._system_ids:
                other = self._system_ids.index(sid)
                self._clash = (
                    f"system id {sid} answers on {self._links[k].url!r} and on "
                    f"{self._links[other].url!r}: each --mavlink URL must reach its own vehicle"
                )
                return
            self._system_ids[k] = sid
        logger.info("uav%d is system %d on %s", k, sid, self._links[k].url)

    def _stop_reading(self) -> None:
        self._reading.clear()
        if self._reader is not None:
            self._reader.join(2.0)
            self._reader = None

    def _read(self) -> None:
        """Reader thread: every message to the takeover; local positions kept per UAV."""
        try:
            while self._reading.is_set():
                got = False
                for k, link in enumerate(self._links):
                    messages = link.receive()
                    if messages:
                        got = True
                        self._absorb(k, messages)
                if not got:
                    wait_readable(self._links, 0.05)
        except Exception:  # thread boundary: the link was closed under it, or a bug
            logger.exception("MAVLink stream reader stopped")

    def _absorb(self, k: int, messages: list) -> None:
        takeover = self._takeover
        if takeover is not None:
            takeover.absorb(messages)
        else:
            self._monitor.absorb(messages)
        now = time.monotonic()
        shared = len(self._links) == 1
        for msg in messages:
            if not shared and self._system_ids[k] is None:
                self._learn(k, msg)
            i = msg.get_srcSystem() - 1 if shared else k
            if not 0 <= i < self.n or msg.get_srcSystem() != self._system_ids[i]:
                continue
            self._heard[i] = True
            if msg.get_type() == "LOCAL_POSITION_NED":
                local = ned_to_enu([msg.x, msg.y, msg.z])
                if np.all(np.isfinite(local)):
                    with self._track_lock:
                        self._local[i] = local
                        self._track[i].append((now, local))

    def _take_control(self) -> None:
        """Take the autopilots among the far ends into offboard control (open's second half)."""
        takeover, s = self._takeover, self.settings
        deadline = time.monotonic() + s.probe_s
        while time.monotonic() < deadline and not all(self._heard):
            time.sleep(0.02)
        heard = [
            ident.system_id for ident, h in zip(self._identities, self._heard, strict=True) if h
        ]
        if not heard:
            logger.info("nothing answered within %.1f s: streaming only", s.probe_s)
            return
        deadline = time.monotonic() + s.takeover.heartbeat_timeout_s
        while time.monotonic() < deadline and any(
            takeover.monitor.status(sid).autopilot is None for sid in heard
        ):
            time.sleep(0.02)
        autopilots = [sid for sid in heard if takeover.monitor.status(sid).is_autopilot]
        if not autopilots:
            return
        since = time.monotonic()
        for sid in autopilots:
            self._streamer.update(sid, _HOLD)
        takeover.take_control(since)

    def _place(self, state: np.ndarray) -> Placement:
        s = self.settings
        with self._track_lock:
            local = self._local.copy()
        if s.origins is not None:
            return place_origins(OriginSource.EXPLICIT, local, [None] * self.n, explicit=s.origins)
        if not np.all(np.isfinite(local)):
            if np.any(np.isfinite(local)):
                logger.warning(
                    "not every vehicle reports LOCAL_POSITION_NED: their frames are taken as "
                    "the world"
                )
            return Placement(np.zeros((self.n, 3)), OriginSource.LOCAL)
        geodetic = [self._takeover.monitor.local_origin(i.system_id) for i in self._identities]
        placement = place_origins(s.origin, local, geodetic, starts=state[:, :3])
        logger.info(
            "vehicle frames placed by %s: origins %s m (ENU)",
            placement.source.value,
            np.round(placement.origins, 3).tolist(),
        )
        return placement

    def _world_positions(self) -> np.ndarray:
        """(n, 3) the vehicles' latest positions in the run's world (ENU m, NaN unreported)."""
        with self._track_lock:
            local = self._local.copy()
        return local if self._placement is None else self._placement.to_world(local)

    def _followed(self) -> list[int]:
        """The UAVs the gate waits for: those whose vehicle was taken into offboard control and
        is in the air. One that says it is on the ground or taking off is not waited for:
        there its position estimate drifts by tenths of a metre (PX4's barometer) and it takes
        off only once the run's positions climb away from it; the gate then holds the run until
        it has caught up."""
        if self._takeover is None:
            return []
        taken = set(self._takeover.taken)
        grounded = (
            mavlink2.MAV_LANDED_STATE_ON_GROUND,
            mavlink2.MAV_LANDED_STATE_TAKEOFF,
        )
        monitor = self._takeover.monitor
        return [
            i
            for i, ident in enumerate(self._identities)
            if ident.system_id in taken
            and monitor.status(ident.system_id).landed_state not in grounded
        ]

    def step_times(self) -> np.ndarray:
        """(k, 2) each step's run time and the monotonic wall time its setpoints went out (s):
        where the vehicles were sent, against :meth:`vehicle_tracks`."""
        return np.array(self._step_times).reshape(-1, 2)

    def vehicle_tracks(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """What the vehicles reported: per UAV (times (k,) monotonic s, positions (k, 3) world
        ENU m), placed by the origins of the first step (local frames before it)."""
        origins = np.zeros((self.n, 3)) if self._placement is None else self._placement.origins
        tracks = []
        with self._track_lock:
            for i, samples in enumerate(self._track):
                times = np.array([t for t, _ in samples])
                positions = np.array([p for _, p in samples]).reshape(-1, 3) + origins[i]
                tracks.append((times, positions))
        return tracks

    @property
    def takeover(self) -> OffboardTakeover | None:
        """The handshake with the autopilots (None before opening)."""
        return self._takeover

    def summary(self) -> dict[str, Any]:
        """Takeover, end of run and frames (JSON-ready)."""
        takeover = self._takeover
        return {
            "urls": list(self.urls),
            "handshakes": None if takeover is None else [r.as_dict() for r in takeover.records],
            "control_lost": None if takeover is None else takeover.lost,
            "end": None if takeover is None or takeover.end is None else takeover.end.as_dict(),
            "origin_source": None if self._placement is None else self._placement.source.value,
            "origins_m": None
            if self._placement is None
            else np.round(self._placement.origins, 4).tolist(),
            "follow": None
            if self._gate is None
            else {"tolerance_m": self._gate.tolerance_m, **self._gate.stats.as_dict()},
        }

    def close(self) -> None:
        """Stop the streamer and close the links; closing a closed observer does nothing."""
        stack, self._stack = self._stack, None
        if stack is None:
            return
        try:
            if self._takeover is not None and self._takeover.taken:
                self._takeover.finish()
        except BridgeError as exc:
            logger.error("handing the vehicles back failed: %s", exc)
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
            OffboardLostError: An autopilot under control left offboard control or disarmed.
            VehicleLagError: With ``follow_m``, a vehicle under control did not come within it
                of the run's position in ``follow_timeout_s``.
            ValueError: A command or attitude that cannot be sent (not finite, gimbal lock).
        """
        if self._streamer is None:
            raise StreamerError("MavlinkStreamObserver is not open; use it as a context manager")
        if self._takeover is not None:
            self._takeover.check()
        if self._placement is None:
            self._placement = self._place(state)
        if self._pacer is not None:
            self._pacer.wait(t)
        if self._gate is not None and self._t_last is not None:  # the first: where they are
            followed = self._followed()
            waited = self._gate.wait(
                t,
                state[:, :3],
                step.predictions[:, 0] - state[:, :3],
                followed,
                on_hold=lambda: self._hold_at(state, followed),
            )
            if self._pacer is not None:
                self._pacer.shift(waited)
        if self._t_last is not None:
            self._dt_last = t - self._t_last
        self._t_last = t
        self._step_times.append((t, time.monotonic()))
        mode = self.settings.mode
        targets = self._placement.to_local(step.predictions[:, 0]) if mode.uses_position else None
        for i, identity in enumerate(self._identities):
            position = targets[i] if targets is not None else None
            setpoint = setpoint_from_command(step.u[i], state[i, 3:6], mode=mode, position=position)
            self._streamer.update(identity.system_id, setpoint)

    def _hold_at(self, state: np.ndarray, followed: Sequence[int]) -> None:
        """Stream each followed UAV's position in the run, at rest, while the run waits for
        the vehicles to get there (position modes only)."""
        targets = self._placement.to_local(state[:, :3])
        for i in followed:
            setpoint = setpoint_from_command(
                np.zeros(6), state[i, 3:6], mode=self.settings.mode, position=targets[i]
            )
            self._streamer.update(self._identities[i].system_id, setpoint)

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
        "or one per UAV; PX4 SITL instance i sends to 14540+i and answers whoever it hears "
        "from: udpin:127.0.0.1:14540,udpin:127.0.0.1:14541",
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
    g.add_argument(
        "--max-lag",
        metavar="M|off",
        default=None,
        help="with position-velocity-ned and --realtime: the run waits while a vehicle under "
        "control is more than M behind its position in the run (default "
        f"{FOLLOW_M:g}; 'off' never waits)",
    )


def observer_from_args(args: argparse.Namespace, n: int) -> MavlinkStreamObserver | None:
    """The observer ``--mavlink`` asks for (not open), or None without ``--mavlink``.

    The takeover, end-of-run, origin and signing flags are shared with the MAVLink plant and
    defined by :func:`mjdmpc.mavlink.plant.add_arguments`; without them, the defaults hold.

    Raises:
        ValueError: Bad URLs or options (the message names them), or ``--realtime`` without
            ``--mavlink``.
    """
    if args.mavlink is None:
        if args.realtime is not None:
            raise ValueError("--realtime paces the MAVLink stream: give --mavlink URL too")
        if getattr(args, "max_lag", None) is not None:
            raise ValueError("--max-lag waits for streamed vehicles: give --mavlink URL too")
        return None
    mode = MODES[args.mavlink_mode]
    positions_paced = mode.uses_position and args.realtime is not None
    follow = _follow_from_args(getattr(args, "max_lag", None), positions_paced)
    settings = StreamSettings(
        rate_hz=args.mavlink_rate_hz,
        mode=mode,
        realtime=args.realtime is not None,
        speed=1.0 if args.realtime is None else args.realtime,
        tlog_path=args.mavlink_tlog,
        takeover=mavlink_plant.takeover_from_args(args)
        if hasattr(args, "no_takeover")
        else TakeoverSettings(),
        origin=OriginSource(getattr(args, "origin", OriginSource.AUTO.value)),
        origins=mavlink_plant.origins_from_args(args) if hasattr(args, "origins") else None,
        signing=mavlink_plant.signing_from_args(args) if hasattr(args, "mavlink_key") else None,
        follow_m=follow,
    )
    return MavlinkStreamObserver(split_urls(args.mavlink), n, settings)


def _follow_from_args(text: str | None, positions_paced: bool) -> float | None:
    """``--max-lag M|off``: the gate's tolerance (m), or None; the default where the stream
    sends positions, paced.

    Raises:
        ValueError: Not a number > 0 or 'off', or given where the stream sends no positions or
            is not paced (the message names ``--max-lag``).
    """
    if text is None:
        return FOLLOW_M if positions_paced else None
    if text == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"--max-lag must be a distance in m > 0 or 'off', got {text!r}")
    if not positions_paced:
        raise ValueError(
            f"--max-lag {text} needs --mavlink-mode position-velocity-ned and --realtime (the "
            f"vehicles are held at the run's positions while it waits for them)"
        )
    return value
