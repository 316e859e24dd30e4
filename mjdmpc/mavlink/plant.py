"""MAVLink plant: the closed loop flies vehicles it reaches only over MAVLink (SITL or real).

The same state as :class:`mjdmpc.sim.mujoco_plant.MujocoPlant` presents, from telemetry:
``[x, y, z, phi_c, theta_c, psi]`` per UAV with the position from LOCAL_POSITION_NED and the yaw
from ATTITUDE (converted to ENU and unwrapped), and the *virtual* roll and pitch ``phi_c, theta_c``
integrated from the commanded P, Q, R (forward Euler on the fine grid, as MujocoPlant does at its
inner-loop rate). The vehicle's own roll and pitch are not the MPC's and are not used.

Each UAV's command goes out as a world NED velocity + yaw rate setpoint,
``bridge.setpoint_from_command(u_i, [phi_c, theta_c, psi])`` (the same mapping MujocoPlant
tracks), re-evaluated at each fine sample as the attitude moves and sent by a
:class:`bridge.SetpointStreamer` (20 Hz, heartbeats 1 Hz). UAV ``i`` is system id ``i + 1``.

Time is wall-clock time: :meth:`MavlinkPlant.step` returns at the end of its interval on a fixed
schedule of period ``T_c`` from :meth:`MavlinkPlant.reset` (the controller's compute time comes
out of the interval, as on a real vehicle); ``fine_positions`` holds the latest received position
at each of ``fine_steps`` instants per interval. When the controller stops updating, the
streamer withholds setpoints after ``stale_after_s``, so the vehicle's offboard failsafe engages.

Vehicles: ``url`` is one connection string for all UAVs (system ids 1..n) or one per UAV
(``udpin:127.0.0.1:14540,udpin:127.0.0.1:14541``: PX4 multi-vehicle SITL), UAV ``i`` being the
vehicle on the i-th link, whatever system id its HEARTBEAT gives.

Autopilots: where a vehicle's HEARTBEAT says PX4 or ArduPilot, :meth:`MavlinkPlant.reset` takes
control of it (:class:`bridge.offboard.handshake.OffboardTakeover`: setpoints streamed first,
then the offboard mode and arming, each command resent until acknowledged), each step checks
that it is still armed in that mode (:class:`bridge.errors.OffboardLostError` ends the run
otherwise) and :meth:`MavlinkPlant.finish` holds or lands it. Other vehicles (the testbed's
own ``mjdmpc sitl``: MAV_AUTOPILOT_GENERIC, armed from the start) are only streamed to.

Frames: each vehicle's LOCAL_POSITION_NED is in its own local frame; the world position is
``origin_i + ned_to_enu(local_i)`` with the origins placed at reset by
:func:`bridge.offboard.origins.place_origins` (geodetic origins the autopilots publish, else the
scenario's starts, else zero).

Latency: TIMESYNC requests (1 Hz) measure the round trip to the vehicle; the summary reports it.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    LinkStats,
    MavIdentity,
    MavLink,
    Setpoint,
    SetpointStreamer,
    StreamerSettings,
    StreamerStats,
    setpoint_from_command,
)
from bridge.codec import commands
from bridge.errors import BridgeError
from bridge.frames import attitude_ned_to_enu, ned_to_enu
from bridge.offboard.handshake import EndAction, OffboardTakeover, TakeoverSettings, Vehicle
from bridge.offboard.monitor import VehicleMonitor
from bridge.offboard.origins import OriginSource, Placement, place_origins
from bridge.transport.links import LinkSigning, split_urls, wait_readable
from controllers import kinematics
from mjdmpc.sim.plant import PlantStep

__all__ = [
    "MavlinkPlant",
    "MavlinkPlantSettings",
    "TelemetryTimeoutError",
    "add_arguments",
    "announced_system_id",
    "origins_from_args",
    "settings_from_args",
    "signing_from_args",
    "takeover_from_args",
]

logger = logging.getLogger(__name__)

_HOLD = Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0)


def announced_system_id(msg: mavlink2.MAVLink_message) -> int | None:
    """The system id a vehicle announces itself by: the source of its LOCAL_POSITION_NED or of
    a HEARTBEAT from an autopilot that is not a ground station; None for anything else (a
    ground station, a router such as MAVProxy, a companion computer)."""
    kind = msg.get_type()
    vehicle = kind == "LOCAL_POSITION_NED" or (
        kind == "HEARTBEAT"
        and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID
        and msg.type != mavlink2.MAV_TYPE_GCS
    )
    return msg.get_srcSystem() if vehicle else None


"""Zero NED velocity and yaw rate: what is streamed while control is taken or handed back."""

_PING_S = 0.2
DRAIN_READS = 64
"""Reads of each link (up to 256 messages each) a drain makes at most before it moves on."""


class TelemetryTimeoutError(TimeoutError):
    """Vehicles did not report (at reset) or stopped reporting (during a run) their state."""


@dataclass(frozen=True)
class MavlinkPlantSettings:
    """Rates, grid, timeouts, takeover and frames of a :class:`MavlinkPlant`."""

    rate_hz: float = 20.0
    """Setpoint rate per UAV (Hz), in (2, 1000]."""
    heartbeat_hz: float = 1.0
    """HEARTBEAT rate per UAV (Hz), in (0, rate_hz]."""
    fine_steps: int = 20
    """Samples per control interval of ``fine_positions`` and of the virtual-attitude
    integration (20 at T_c = 0.2 s: MujocoPlant's 100 Hz), >= 1."""
    connect_timeout_s: float = 5.0
    """Longest wait in :meth:`MavlinkPlant.reset` for every UAV's first position, attitude and
    (unless takeover is off) HEARTBEAT (s), > 0."""
    telemetry_timeout_s: float = 1.0
    """A UAV silent this long ends the run with :class:`TelemetryTimeoutError` (s), > 0."""
    stale_after_s: float = 0.3
    """The streamer withholds setpoints older than this (s), > 0, so the vehicle's failsafe
    engages when the loop stops."""
    timesync_hz: float = 1.0
    """TIMESYNC request rate (Hz), > 0."""
    takeover: TakeoverSettings = field(default_factory=TakeoverSettings)
    """Whether and how control of autopilots is taken and handed back."""
    origin: OriginSource = OriginSource.AUTO
    """How each vehicle's local frame is placed in the world (see bridge.offboard.origins)."""
    origins: tuple[tuple[float, float, float], ...] | None = None
    """Explicit world ENU origins of the vehicles' local frames (m), one per UAV; None: by
    ``origin``."""
    origin_wait_s: float = 2.0
    """Longest wait for the autopilots' GPS_GLOBAL_ORIGIN or HOME_POSITION (s), > 0."""
    signing: LinkSigning | None = None
    """MAVLink 2 signing of the links; None: unsigned."""

    def __post_init__(self) -> None:
        StreamerSettings(rate_hz=self.rate_hz, heartbeat_hz=self.heartbeat_hz)
        steps = self.fine_steps
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"fine_steps must be an int >= 1, got {steps!r}")
        for name in (
            "connect_timeout_s",
            "telemetry_timeout_s",
            "stale_after_s",
            "timesync_hz",
            "origin_wait_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not isinstance(self.takeover, TakeoverSettings):
            raise ValueError(f"takeover must be a TakeoverSettings, got {self.takeover!r}")
        if not isinstance(self.origin, OriginSource):
            raise ValueError(f"origin must be an OriginSource, got {self.origin!r}")
        if self.origins is not None:
            origins = np.asarray(self.origins, dtype=float)
            if origins.ndim != 2 or origins.shape[1] != 3 or not np.all(np.isfinite(origins)):
                raise ValueError(f"origins must be finite (x, y, z) triples, got {self.origins!r}")


class MavlinkPlant:
    """n UAVs over MAVLink links behind the :class:`mjdmpc.sim.plant.Plant` interface.

    The links open at :meth:`reset`; :meth:`finish` hands the autopilots back (hold or land);
    :meth:`close` (or the context manager) does so too if not done, and closes the links.

    Args:
        url: Connection string(s) of the vehicles: one for all (system ids 1..n), or n of them
            (a sequence, or comma-separated), e.g. ``"udpin:127.0.0.1:14540"``.
        n: Number of UAVs, 1..255.
        T_c: Control interval (s), > 0.
        settings: Rates, grid, timeouts, takeover and frames.
        tlog_path: Where to record every frame sent and received (with several links, one file
            per link with ``-uav<i>`` before the suffix); None records nothing.
        starts: (n, 3) the scenario's start positions, world ENU, m: where the vehicles are at
            reset, for placing their local frames (``origin`` start, or auto without geodetic
            origins); None: unknown.
    """

    realtime = True
    """Its time is the wall clock's (so :func:`mjdmpc.loop.run_closed_loop` prepares the
    controller)."""

    def __init__(
        self,
        url: str | Sequence[str],
        n: int,
        T_c: float,
        settings: MavlinkPlantSettings | None = None,
        *,
        tlog_path: str | Path | None = None,
        starts: ArrayLike | None = None,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 255:
            raise ValueError(f"n must be an int in 1..255, got {n!r}")
        if not (isinstance(T_c, int | float) and math.isfinite(T_c) and T_c > 0.0):
            raise ValueError(f"T_c must be a finite number > 0, got {T_c!r}")
        urls = split_urls(url) if isinstance(url, str) else tuple(url)
        if len(urls) not in (1, n):
            raise ValueError(
                f"mavlink: needs one URL (shared by all UAVs) or one per UAV ({n}), "
                f"got {len(urls)}: {list(urls)}"
            )
        self.n = n
        self.T_c = float(T_c)
        self.settings = MavlinkPlantSettings() if settings is None else settings
        s = self.settings
        if s.origins is not None and len(s.origins) != n:
            raise ValueError(f"origins must give one origin per UAV ({n}), got {len(s.origins)}")
        self._starts = None
        if starts is not None:
            self._starts = np.asarray(starts, dtype=float)
            if self._starts.shape != (n, 3) or not np.all(np.isfinite(self._starts)):
                raise ValueError(f"starts must be finite with shape ({n}, 3), got {starts!r}")
        self._links = [
            MavLink(
                u,
                MavIdentity(k + 1),
                tlog_path=_tlog_for(tlog_path, k, len(urls)),
                signing=s.signing,
            )
            for k, u in enumerate(urls)
        ]
        self._streamer: SetpointStreamer | None = None
        self._streamer_stats: StreamerStats | None = None
        self._link_stats: list[LinkStats] | None = None
        self._takeover: OffboardTakeover | None = None
        self._monitor = VehicleMonitor()
        self._placement = Placement(np.zeros((n, 3)), OriginSource.LOCAL)
        self._hold_ids: tuple[int, ...] = ()
        self._timesync_pending: set[int] = set()
        self._warned_stale = False
        self._received: list[Counter[str]] = [Counter() for _ in range(n)]
        self._stale = np.zeros(n, dtype=int)
        self._rtt_s: list[float] = []
        self._overruns = 0
        self._steps = 0
        self._wall_start: float | None = None
        self._wall_end: float | None = None
        self._reset_ids()
        self._clear_telemetry()

    @property
    def url(self) -> str:
        """The vehicles' connection string(s), comma-separated."""
        return ",".join(link.url for link in self._links)

    @property
    def system_ids(self) -> tuple[int | None, ...]:
        """Each UAV's system id (None while a per-UAV link has not yet said)."""
        return tuple(self._system_ids)

    @property
    def placement(self) -> Placement:
        """Where the vehicles' local frames sit in the world (set at reset)."""
        return self._placement

    @property
    def takeover(self) -> OffboardTakeover | None:
        """The handshake with the autopilots, once reset began it."""
        return self._takeover

    def _reset_ids(self) -> None:
        if len(self._links) == 1:
            self._system_ids: list[int | None] = list(range(1, self.n + 1))
            self._index = {(0, i + 1): i for i in range(self.n)}
        else:
            self._system_ids = [None] * self.n
            self._index = {}

    def _clear_telemetry(self) -> None:
        self._local = np.full((self.n, 3), np.nan)
        self._yaw = np.full(self.n, np.nan)
        self._position_time = np.full(self.n, -math.inf)
        self._fresh = np.zeros(self.n, dtype=int)

    @property
    def _position(self) -> np.ndarray:
        return self._placement.to_world(self._local)

    def finish(self, action: EndAction | None = None) -> None:
        """Hand the autopilots back: hold or land them (``settings.takeover.at_end`` unless
        ``action`` says), waiting for a landing to end in disarming; once. Vehicles that are not
        autopilots are left to their own failsafe. Errors are logged and in the summary."""
        takeover = self._takeover
        if takeover is None or takeover.end is not None or not takeover.taken:
            return
        self._hold_ids = takeover.taken
        try:
            takeover.finish(action)
        finally:
            self._hold_ids = ()

    def close(self) -> None:
        """Hand the autopilots back if :meth:`finish` was not called, stop streaming and close
        the links (the vehicles' failsafe then engages)."""
        try:
            if self._streamer is not None and all(link.is_open for link in self._links):
                self.finish()
        except BridgeError as exc:
            logger.error("handing the vehicles back failed: %s", exc)
        finally:
            self._shutdown()

    def _shutdown(self) -> None:
        streamer, self._streamer = self._streamer, None
        try:
            if streamer is not None:
                streamer.stop()
        finally:
            if streamer is not None:
                self._streamer_stats = streamer.stats()
            if any(link.is_open for link in self._links):
                self._link_stats = [link.stats() for link in self._links if link.is_open]
            for link in self._links:
                link.close()

    def __enter__(self) -> MavlinkPlant:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def reset(self) -> np.ndarray:
        """Open the links, find the vehicles, take control of the autopilots, place the frames.

        Returns:
            (n, 6) the MPC state: measured position (world) and yaw, zero virtual roll, pitch.

        Raises:
            LinkError: A link cannot be opened.
            TelemetryTimeoutError: Some UAV reported no position, attitude or (takeover on)
                HEARTBEAT within ``connect_timeout_s`` (the message names the URL and the
                missing system ids).
            CommandRejectedError, CommandTimeoutError, TakeoverError: An autopilot would not
                go into offboard control or arm (the message names it, the command and the
                MAV_RESULT).
            OriginError: ``origin`` asks for what the vehicles did not give.
        """
        self.close()
        self._takeover = None
        self._monitor = VehicleMonitor()
        self._placement = Placement(np.zeros((self.n, 3)), OriginSource.LOCAL)
        self._reset_ids()
        self._clear_telemetry()
        opened: list[MavLink] = []
        try:
            for link in self._links:
                opened.append(link.open())
            self._connect()
            self._start_streaming()
            self._take_control()
            self._place()
        except BaseException:
            self.close()  # hands back any vehicle already taken
            raise
        self._virtual = np.zeros((self.n, 2))
        self._psi = self._yaw.copy()
        self._interval_start = self._wall_start = self._wall_end = time.monotonic()
        self._next_timesync = self._interval_start + 1.0 / self.settings.timesync_hz
        return self._state()

    def _connect(self) -> None:
        s = self.settings
        need_heartbeat = s.takeover.enabled
        deadline = time.monotonic() + s.connect_timeout_s
        next_ping = 0.0
        while (now := time.monotonic()) < deadline:
            if now >= next_ping:  # a TIMESYNC also tells a udpin vehicle where we are
                for k in range(len(self._links)):
                    self._send_timesync(k)
                next_ping = now + _PING_S
            self._pump(min(0.05, deadline - now))
            known = None not in self._system_ids
            if known and not self._missing() and not (need_heartbeat and self._missing_heartbeat()):
                break
        unknown = [self._links[i].url for i, sid in enumerate(self._system_ids) if sid is None]
        if unknown:
            raise TelemetryTimeoutError(
                f"no vehicle answered on {unknown} within {s.connect_timeout_s} s"
            )
        if missing := self._missing():
            raise TelemetryTimeoutError(
                f"no LOCAL_POSITION_NED and ATTITUDE from system ids {missing} on "
                f"{self.url!r} within {s.connect_timeout_s} s"
            )
        if need_heartbeat and (missing := self._missing_heartbeat()):
            raise TelemetryTimeoutError(
                f"no HEARTBEAT from system ids {missing} on {self.url!r} within "
                f"{s.connect_timeout_s} s (give --no-takeover to fly vehicles that send none)"
            )

    def _missing(self) -> list[int]:
        known = np.isfinite(self._local).all(axis=1) & np.isfinite(self._yaw)
        return [sid for i, sid in enumerate(self._system_ids) if not known[i] and sid is not None]

    def _missing_heartbeat(self) -> list[int]:
        return [
            sid
            for sid in self._system_ids
            if sid is not None and self._monitor.status(sid).autopilot is None
        ]

    def _start_streaming(self) -> None:
        s = self.settings
        identities = [MavIdentity(sid) for sid in self._system_ids if sid is not None]
        links: MavLink | dict[int, MavLink]
        if len(self._links) == 1:
            links = self._links[0]
        else:
            links = {
                ident.system_id: link for ident, link in zip(identities, self._links, strict=True)
            }
        self._identities = identities
        streamer_settings = StreamerSettings(
            rate_hz=s.rate_hz, heartbeat_hz=s.heartbeat_hz, stale_after_s=s.stale_after_s
        )
        self._streamer = SetpointStreamer(links, identities, streamer_settings)
        self._streamer.start()

    def _vehicles(self) -> list[Vehicle]:
        return [
            Vehicle(self._link_of(i), ident, ident.system_id)
            for i, ident in enumerate(self._identities)
        ]

    def _link_of(self, i: int) -> MavLink:
        return self._links[0] if len(self._links) == 1 else self._links[i]

    def _take_control(self) -> None:
        s = self.settings
        takeover = OffboardTakeover(
            self._vehicles(), s.takeover, pump=self._pump, monitor=self._monitor
        )
        self._takeover = takeover
        autopilots = [v for v in self._vehicles() if self._monitor.status(v.system_id).is_autopilot]
        if not autopilots:
            return
        if s.origin in (OriginSource.AUTO, OriginSource.HOME) and s.origins is None:
            for v in autopilots:  # answered with the message (and a COMMAND_ACK, ignored)
                for message_id in (
                    mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
                    mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
                ):
                    spec = commands.request_message(message_id)
                    v.link.send(commands.command_long(spec, target_system=v.system_id), v.sender)
        if not s.takeover.enabled:
            return
        self._hold_ids = tuple(v.system_id for v in autopilots)
        streaming_since = time.monotonic()
        self._refresh_hold()
        try:
            takeover.take_control(streaming_since)
        finally:
            self._hold_ids = ()

    def _place(self) -> None:
        s = self.settings
        autopilots = [
            sid for sid in self._system_ids if sid and self._monitor.status(sid).is_autopilot
        ]
        wants_geodetic = s.origins is None and s.origin in (OriginSource.AUTO, OriginSource.HOME)
        if wants_geodetic and autopilots:
            deadline = time.monotonic() + s.origin_wait_s
            while (now := time.monotonic()) < deadline and any(
                self._monitor.local_origin(sid) is None for sid in autopilots
            ):
                self._pump(min(0.05, deadline - now))
        geodetic = [self._monitor.local_origin(sid) for sid in self._system_ids]
        self._placement = place_origins(
            s.origin, self._local, geodetic, starts=self._starts, explicit=s.origins
        )
        logger.info(
            "vehicle frames placed by %s: origins %s m (ENU)",
            self._placement.source.value,
            np.round(self._placement.origins, 3).tolist(),
        )

    def _refresh_hold(self) -> None:
        if self._streamer is not None:
            for sid in self._hold_ids:
                self._streamer.update(sid, _HOLD)

    def _pump(self, timeout: float) -> None:
        """Read every link for at most ``timeout`` s (returning once something came)."""
        self._refresh_hold()
        if self._read_all():
            return
        wait_readable(self._links, timeout)
        self._read_all()

    def _drain(self) -> None:
        """Read every link until nothing more is pending (at most DRAIN_READS reads of each):
        telemetry that queued while the controller computed is taken in before a position is
        used, else a step that starts late leaves a backlog that grows, and the controller
        plans from positions ever older (swap-50 over the wire: up to 0.8 s)."""
        for _ in range(DRAIN_READS):
            if not self._read_all():
                return

    def _read_all(self) -> bool:
        got = False
        for k, link in enumerate(self._links):
            messages = link.receive()
            if messages:
                got = True
                self._absorb(k, messages)
        return got

    def _send_timesync(self, k: int) -> None:
        stamp = time.monotonic_ns()
        if self._links[k].send(mavlink2.MAVLink_timesync_message(0, stamp)):
            self._timesync_pending.add(stamp)

    def _learn(self, k: int, msg: mavlink2.MAVLink_message) -> None:
        sid = announced_system_id(msg)
        if sid is None:
            return
        if sid in self._system_ids:
            other = self._system_ids.index(sid)
            raise ValueError(
                f"system id {sid} answers on {self._links[k].url!r} and on "
                f"{self._links[other].url!r}: each link must reach its own vehicle"
            )
        self._system_ids[k] = sid
        self._index[(k, sid)] = k
        logger.info("uav%d is system %d on %s", k, sid, self._links[k].url)

    def _absorb(self, k: int, messages: list[mavlink2.MAVLink_message]) -> None:
        """Take in telemetry: latest position and yaw per UAV, TIMESYNC replies, status."""
        if self._takeover is not None:
            self._takeover.absorb(messages)
        else:
            self._monitor.absorb(messages)
        for msg in messages:
            kind = msg.get_type()
            if kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 in self._timesync_pending:
                self._timesync_pending.discard(msg.ts1)
                self._rtt_s.append((time.monotonic_ns() - msg.ts1) * 1e-9)
            if len(self._links) > 1 and self._system_ids[k] is None:
                self._learn(k, msg)
            i = self._index.get((k, msg.get_srcSystem()))
            if i is None:
                continue
            self._received[i][kind] += 1
            if kind == "LOCAL_POSITION_NED":
                position = ned_to_enu([msg.x, msg.y, msg.z])
                if np.all(np.isfinite(position)):
                    self._local[i] = position
                    self._position_time[i] = time.monotonic()
                    self._fresh[i] += 1
            elif kind == "ATTITUDE":
                yaw = float(attitude_ned_to_enu([msg.roll, msg.pitch, msg.yaw])[2])
                if math.isfinite(yaw):
                    self._yaw[i] = yaw

    def _state(self) -> np.ndarray:
        state = np.empty((self.n, kinematics.NX))
        state[:, : kinematics.PHI] = self._position
        state[:, kinematics.PHI : kinematics.PSI] = self._virtual
        state[:, kinematics.PSI] = self._psi
        return state

    def _publish(self, u: np.ndarray) -> None:
        attitude = np.column_stack([self._virtual, self._yaw])
        for i, identity in enumerate(self._identities):
            self._streamer.update(identity.system_id, setpoint_from_command(u[i], attitude[i]))

    def step(self, u: np.ndarray) -> PlantStep:
        """Send ``u`` (n, 6) for the next interval and collect the telemetry until its end.

        Raises:
            ValueError: ``u`` of the wrong shape or not finite.
            RuntimeError: :meth:`reset` was not called.
            TelemetryTimeoutError: A UAV sent no position for ``telemetry_timeout_s``.
            OffboardLostError: An autopilot under control left offboard control or disarmed.
            kinematics.SingularPitchError: The virtual pitch reached +-90 deg.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (self.n, kinematics.NU) or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be finite with shape ({self.n}, 6), got {u.shape}")
        if self._streamer is None:
            raise RuntimeError("MavlinkPlant.step before reset(): no link to the vehicles")
        m = self.settings.fine_steps
        h = self.T_c / m
        if time.monotonic() - self._interval_start > self.T_c:
            self._overruns += 1
            logger.warning("control step overran its interval of %.3f s", self.T_c)
            self._interval_start = time.monotonic()
        fine = np.empty((m, self.n, 3))
        self._fresh[:] = 0
        u_cols = tuple(u.T)
        for k in range(m):
            self._publish(u)
            deadline = self._interval_start + (k + 1) * h
            while (now := time.monotonic()) < deadline:
                if now >= self._next_timesync:
                    for link_index in range(len(self._links)):
                        self._send_timesync(link_index)
                    self._next_timesync = now + 1.0 / self.settings.timesync_hz
                self._pump(deadline - now)
            self._drain()  # a late step: what queued meanwhile, so the position is the newest
            fine[k] = self._position
            virtual = (None, None, None, self._virtual[:, 0], self._virtual[:, 1], self._yaw)
            rates = kinematics.derivative_entries(virtual, u_cols, np.sin, np.cos)
            self._virtual[:, 0] += h * rates[kinematics.PHI]
            self._virtual[:, 1] += h * rates[kinematics.THETA]
        self._interval_start += self.T_c
        self._steps += 1
        self._wall_end = time.monotonic()
        kinematics.check_pitch(self._virtual[:, 1])
        self._check_fresh()
        if self._takeover is not None:
            self._takeover.check()
        self._psi = self._psi + (self._yaw - self._psi + np.pi) % (2.0 * np.pi) - np.pi
        info = {"positions_received": self._fresh.copy()}
        return PlantStep(state=self._state(), fine_positions=fine, info=info)

    def _check_fresh(self) -> None:
        stale = self._fresh == 0
        self._stale += stale
        silent = time.monotonic() - self._position_time
        lost = silent > self.settings.telemetry_timeout_s
        if lost.any():
            ids = [self._system_ids[i] for i in np.flatnonzero(lost)]
            raise TelemetryTimeoutError(
                f"no LOCAL_POSITION_NED from system ids {ids} on {self.url!r} for "
                f"{float(silent.max()):.2f} s"
            )
        if stale.any():
            level = logging.DEBUG if self._warned_stale else logging.WARNING
            self._warned_stale = True
            logger.log(
                level, "no fresh position in an interval from uavs %s", np.flatnonzero(stale)
            )

    def summary(self) -> dict[str, Any]:
        """Traffic, staleness, latency, takeover and frames of the run (JSON-ready)."""
        streamer = self._streamer.stats() if self._streamer is not None else self._streamer_stats
        open_links = [link.stats() for link in self._links if link.is_open]
        links = open_links or self._link_stats
        bad: Counter[str] = Counter()
        for link in links or ():
            bad.update(link.bad_data)
        rtt = np.array(self._rtt_s)
        wall = None if self._wall_start is None else self._wall_end - self._wall_start
        takeover = self._takeover
        return {
            "url": self.url,
            "system_ids": list(self._system_ids),
            "wall_time_s": wall,
            "steps": self._steps,
            "overruns": self._overruns,
            "messages_received": {
                str(sid if sid is not None else i + 1): dict(c)
                for i, (sid, c) in enumerate(zip(self._system_ids, self._received, strict=True))
            },
            "setpoints_sent": None
            if streamer is None
            else {str(k): v for k, v in streamer.setpoints_sent.items()},
            "send_errors": None if streamer is None else streamer.send_errors,
            "stale_intervals": {
                str(sid if sid is not None else i + 1): int(c)
                for i, (sid, c) in enumerate(zip(self._system_ids, self._stale, strict=True))
            },
            "bad_data": None if links is None else dict(bad),
            "timesync_samples": len(rtt),
            "rtt_median_ms": float(np.median(rtt) * 1e3) if len(rtt) else None,
            "rtt_max_ms": float(rtt.max() * 1e3) if len(rtt) else None,
            "autopilots": {
                str(sid): self._monitor.status(sid).autopilot.value
                for sid in self._system_ids
                if sid is not None and self._monitor.status(sid).autopilot is not None
            },
            "handshakes": None
            if takeover is None
            else [record.as_dict() for record in takeover.records],
            "control_lost": None if takeover is None else takeover.lost,
            "end": None if takeover is None or takeover.end is None else takeover.end.as_dict(),
            "origin_source": self._placement.source.value,
            "origins_m": np.round(self._placement.origins, 4).tolist(),
        }


def _tlog_for(path: str | Path | None, k: int, links: int) -> Path | None:
    if path is None or links == 1:
        return None if path is None else Path(path)
    path = Path(path)
    return path.with_name(f"{path.stem}-uav{k}{path.suffix}")


def origins_from_args(args: argparse.Namespace) -> tuple[tuple[float, float, float], ...] | None:
    """The explicit origins ``--origins X,Y,Z[;X,Y,Z...]`` gives; ValueError names the flag."""
    if args.origins is None:
        return None
    origins = []
    for part in args.origins.split(";"):
        try:
            x, y, z = (float(v) for v in part.split(","))
        except ValueError:
            raise ValueError(f"--origins: expected X,Y,Z in metres, got {part!r}") from None
        if not all(math.isfinite(v) for v in (x, y, z)):
            raise ValueError(f"--origins: expected finite X,Y,Z, got {part!r}")
        origins.append((x, y, z))
    return tuple(origins)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``mjdmpc run --plant mavlink:URL[,URL...]``, and those shared with
    ``--mavlink`` streaming (takeover, end of run, signing)."""
    g = parser.add_argument_group("MAVLink plant (with --plant mavlink:URL[,URL...])")
    g.add_argument(
        "--connect-timeout",
        type=float,
        default=MavlinkPlantSettings.connect_timeout_s,
        metavar="S",
        help="longest wait for every vehicle's first position, attitude and heartbeat [s] "
        f"(default: {MavlinkPlantSettings.connect_timeout_s:g})",
    )
    g.add_argument(
        "--origin",
        choices=[s.value for s in OriginSource if s is not OriginSource.EXPLICIT],
        default=OriginSource.AUTO.value,
        help="how each vehicle's local frame is placed in the world: home (from the "
        "GPS_GLOBAL_ORIGIN or HOME_POSITION it publishes), start (it is at its scenario start "
        "now), local (its local frame is the world); auto: home where every vehicle publishes "
        "one, else start (default: auto)",
    )
    g.add_argument(
        "--origins",
        metavar="X,Y,Z[;X,Y,Z...]",
        help="each vehicle's local origin in the world, ENU [m], one per UAV (overrides --origin)",
    )
    v = parser.add_argument_group("MAVLink vehicles (with --plant mavlink: or --mavlink)")
    v.add_argument(
        "--no-takeover",
        action="store_true",
        help="only stream setpoints: do not switch PX4/ArduPilot vehicles to offboard/guided, "
        "arm them or land them (vehicles that are not autopilots are never commanded)",
    )
    v.add_argument(
        "--at-end",
        choices=[a.value for a in EndAction],
        default=TakeoverSettings.at_end.value,
        help=f"what autopilots do when the run ends (default: {TakeoverSettings.at_end.value})",
    )
    v.add_argument(
        "--land-timeout",
        type=float,
        default=TakeoverSettings.land_timeout_s,
        metavar="S",
        help="longest wait for landed vehicles to disarm [s] "
        f"(default: {TakeoverSettings.land_timeout_s:g})",
    )
    v.add_argument(
        "--mavlink-key",
        type=Path,
        metavar="PATH",
        help="sign every MAVLink 2 frame with this key (64 hex digits or 32 bytes) and drop "
        "unsigned or badly signed frames",
    )


def takeover_from_args(args: argparse.Namespace) -> TakeoverSettings:
    """The takeover settings the shared flags ask for; ValueError names the flag."""
    try:
        return TakeoverSettings(
            enabled=not args.no_takeover,
            at_end=EndAction(args.at_end),
            land_timeout_s=args.land_timeout,
        )
    except ValueError as e:
        raise ValueError(f"--land-timeout: {e}") from None


def signing_from_args(args: argparse.Namespace) -> LinkSigning | None:
    """The link signing ``--mavlink-key`` asks for; ValueError names the flag."""
    if args.mavlink_key is None:
        return None
    try:
        return LinkSigning.from_key_file(args.mavlink_key)
    except ValueError as e:
        raise ValueError(f"--mavlink-key: {e}") from None


def settings_from_args(args: argparse.Namespace) -> MavlinkPlantSettings:
    """The plant settings the flags ask for; ValueError names the flag and the value."""
    origins = origins_from_args(args)
    takeover = takeover_from_args(args)
    signing = signing_from_args(args)
    try:
        return dataclasses.replace(
            MavlinkPlantSettings(),
            connect_timeout_s=args.connect_timeout,
            takeover=takeover,
            origin=OriginSource(args.origin),
            origins=origins,
            signing=signing,
        )
    except ValueError as e:
        raise ValueError(f"--connect-timeout: {e}") from None
