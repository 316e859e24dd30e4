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

Latency: TIMESYNC requests (1 Hz) measure the round trip to the vehicle; the summary reports it.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    LinkStats,
    MavIdentity,
    MavLink,
    SetpointStreamer,
    StreamerSettings,
    StreamerStats,
    setpoint_from_command,
)
from bridge.frames import attitude_ned_to_enu, ned_to_enu
from controllers import kinematics
from mjdmpc.sim.plant import PlantStep

__all__ = ["MavlinkPlant", "MavlinkPlantSettings", "TelemetryTimeoutError"]

logger = logging.getLogger(__name__)


class TelemetryTimeoutError(TimeoutError):
    """Vehicles did not report (at reset) or stopped reporting (during a run) their state."""


@dataclass(frozen=True)
class MavlinkPlantSettings:
    """Rates, grid and timeouts of a :class:`MavlinkPlant`."""

    rate_hz: float = 20.0
    """Setpoint rate per UAV (Hz), in (2, 1000]."""
    heartbeat_hz: float = 1.0
    """HEARTBEAT rate per UAV (Hz), in (0, rate_hz]."""
    fine_steps: int = 20
    """Samples per control interval of ``fine_positions`` and of the virtual-attitude
    integration (20 at T_c = 0.2 s: MujocoPlant's 100 Hz), >= 1."""
    connect_timeout_s: float = 5.0
    """Longest wait in :meth:`MavlinkPlant.reset` for every UAV's first position and attitude
    (s), > 0."""
    telemetry_timeout_s: float = 1.0
    """A UAV silent this long ends the run with :class:`TelemetryTimeoutError` (s), > 0."""
    stale_after_s: float = 0.3
    """The streamer withholds setpoints older than this (s), > 0, so the vehicle's failsafe
    engages when the loop stops."""
    timesync_hz: float = 1.0
    """TIMESYNC request rate (Hz), > 0."""

    def __post_init__(self) -> None:
        StreamerSettings(rate_hz=self.rate_hz, heartbeat_hz=self.heartbeat_hz)
        steps = self.fine_steps
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"fine_steps must be an int >= 1, got {steps!r}")
        for name in ("connect_timeout_s", "telemetry_timeout_s", "stale_after_s", "timesync_hz"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


class MavlinkPlant:
    """n UAVs over one MAVLink link behind the :class:`mjdmpc.sim.plant.Plant` interface.

    The link opens at :meth:`reset`; :meth:`close` (or the context manager) closes it.

    Args:
        url: mavutil connection string of the vehicles, e.g. ``"udpout:127.0.0.1:14540"``.
        n: Number of UAVs (system ids 1..n), 1..255.
        T_c: Control interval (s), > 0.
        settings: Rates, grid and timeouts.
        tlog_path: Where to record every frame sent and received; None records nothing.
    """

    def __init__(
        self,
        url: str,
        n: int,
        T_c: float,
        settings: MavlinkPlantSettings | None = None,
        *,
        tlog_path: str | Path | None = None,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 255:
            raise ValueError(f"n must be an int in 1..255, got {n!r}")
        if not (isinstance(T_c, int | float) and math.isfinite(T_c) and T_c > 0.0):
            raise ValueError(f"T_c must be a finite number > 0, got {T_c!r}")
        self.n = n
        self.T_c = float(T_c)
        self.settings = MavlinkPlantSettings() if settings is None else settings
        self._identities = [MavIdentity(i + 1) for i in range(n)]
        self._link = MavLink(url, self._identities[0], tlog_path=tlog_path)
        self._streamer: SetpointStreamer | None = None
        self._streamer_stats: StreamerStats | None = None
        self._link_stats: LinkStats | None = None
        self._timesync_pending: set[int] = set()
        self._warned_stale = False
        self._received: list[Counter[str]] = [Counter() for _ in range(n)]
        self._stale = np.zeros(n, dtype=int)
        self._rtt_s: list[float] = []
        self._overruns = 0
        self._steps = 0
        self._wall_start: float | None = None
        self._wall_end: float | None = None
        self._clear_telemetry()

    @property
    def url(self) -> str:
        """The vehicles' connection string."""
        return self._link.url

    def _clear_telemetry(self) -> None:
        self._position = np.full((self.n, 3), np.nan)
        self._yaw = np.full(self.n, np.nan)
        self._position_time = np.full(self.n, -math.inf)
        self._fresh = np.zeros(self.n, dtype=int)

    def close(self) -> None:
        """Stop streaming and close the link (the vehicles' failsafe then engages)."""
        streamer, self._streamer = self._streamer, None
        try:
            if streamer is not None:
                streamer.stop()
        finally:
            if streamer is not None:
                self._streamer_stats = streamer.stats()
            if self._link.is_open:
                self._link_stats = self._link.stats()
            self._link.close()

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
        """Open the link, start streaming heartbeats and wait for every UAV's state.

        Returns:
            (n, 6) the MPC state: measured position and yaw, zero virtual roll and pitch.

        Raises:
            LinkError: The link cannot be opened.
            TelemetryTimeoutError: Some UAV reported no position or attitude within
                ``connect_timeout_s`` (the message names the URL and the missing system ids).
        """
        self.close()
        self._link.open()
        s = self.settings
        streamer_settings = StreamerSettings(
            rate_hz=s.rate_hz, heartbeat_hz=s.heartbeat_hz, stale_after_s=s.stale_after_s
        )
        self._streamer = SetpointStreamer(self._link, self._identities, streamer_settings)
        self._streamer.start()
        self._clear_telemetry()
        deadline = time.monotonic() + s.connect_timeout_s
        next_ping = 0.0
        while (missing := self._missing()) and (now := time.monotonic()) < deadline:
            if now >= next_ping:  # a TIMESYNC also tells a udpin vehicle where we are
                self._send_timesync()
                next_ping = now + 0.2
            self._absorb(self._link.receive(timeout=min(0.05, deadline - now)))
        if missing:
            self.close()
            raise TelemetryTimeoutError(
                f"no LOCAL_POSITION_NED and ATTITUDE from system ids {missing} on "
                f"{self.url!r} within {s.connect_timeout_s} s"
            )
        self._virtual = np.zeros((self.n, 2))
        self._psi = self._yaw.copy()
        self._interval_start = self._wall_start = self._wall_end = time.monotonic()
        self._next_timesync = self._interval_start + 1.0 / s.timesync_hz
        return self._state()

    def _missing(self) -> list[int]:
        known = np.isfinite(self._position).all(axis=1) & np.isfinite(self._yaw)
        return [int(i) + 1 for i in np.flatnonzero(~known)]

    def _send_timesync(self) -> None:
        stamp = time.monotonic_ns()
        if self._link.send(mavlink2.MAVLink_timesync_message(0, stamp)):
            self._timesync_pending.add(stamp)

    def _absorb(self, messages: list[mavlink2.MAVLink_message]) -> None:
        """Take in telemetry: latest position and yaw per UAV, TIMESYNC replies, counts."""
        for msg in messages:
            kind, i = msg.get_type(), msg.get_srcSystem() - 1
            if kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 in self._timesync_pending:
                self._timesync_pending.discard(msg.ts1)
                self._rtt_s.append((time.monotonic_ns() - msg.ts1) * 1e-9)
            if not 0 <= i < self.n:
                continue
            self._received[i][kind] += 1
            if kind == "LOCAL_POSITION_NED":
                position = ned_to_enu([msg.x, msg.y, msg.z])
                if np.all(np.isfinite(position)):
                    self._position[i] = position
                    self._position_time[i] = time.monotonic()
                    self._fresh[i] += 1
            elif kind == "ATTITUDE":
                yaw = float(attitude_ned_to_enu([msg.roll, msg.pitch, msg.yaw])[2])
                if math.isfinite(yaw):
                    self._yaw[i] = yaw
            elif kind == "STATUSTEXT":
                logger.warning("uav%d (system %d) says: %s", i, i + 1, msg.text)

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
                    self._send_timesync()
                    self._next_timesync = now + 1.0 / self.settings.timesync_hz
                self._absorb(self._link.receive(timeout=deadline - now))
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
        self._psi = self._psi + (self._yaw - self._psi + np.pi) % (2.0 * np.pi) - np.pi
        info = {"positions_received": self._fresh.copy()}
        return PlantStep(state=self._state(), fine_positions=fine, info=info)

    def _check_fresh(self) -> None:
        stale = self._fresh == 0
        self._stale += stale
        silent = time.monotonic() - self._position_time
        lost = silent > self.settings.telemetry_timeout_s
        if lost.any():
            ids = [int(i) + 1 for i in np.flatnonzero(lost)]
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
        """Traffic, staleness and latency of the run (JSON-ready)."""
        streamer = self._streamer.stats() if self._streamer is not None else self._streamer_stats
        link = self._link.stats() if self._link.is_open else self._link_stats
        rtt = np.array(self._rtt_s)
        wall = None if self._wall_start is None else self._wall_end - self._wall_start
        return {
            "url": self.url,
            "wall_time_s": wall,
            "steps": self._steps,
            "overruns": self._overruns,
            "messages_received": {str(i + 1): dict(c) for i, c in enumerate(self._received)},
            "setpoints_sent": None
            if streamer is None
            else {str(k): v for k, v in streamer.setpoints_sent.items()},
            "send_errors": None if streamer is None else streamer.send_errors,
            "stale_intervals": {str(i + 1): int(c) for i, c in enumerate(self._stale)},
            "bad_data": None if link is None else dict(link.bad_data),
            "timesync_samples": len(rtt),
            "rtt_median_ms": float(np.median(rtt) * 1e3) if len(rtt) else None,
            "rtt_max_ms": float(rtt.max() * 1e3) if len(rtt) else None,
        }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``mjdmpc run --plant mavlink:URL``."""
    g = parser.add_argument_group("MAVLink plant (with --plant mavlink:URL)")
    g.add_argument(
        "--connect-timeout",
        type=float,
        default=MavlinkPlantSettings.connect_timeout_s,
        metavar="S",
        help="longest wait for every vehicle's first position and attitude [s] "
        f"(default: {MavlinkPlantSettings.connect_timeout_s:g})",
    )


def settings_from_args(args: argparse.Namespace) -> MavlinkPlantSettings:
    """The plant settings the flags ask for; ValueError names the flag and the value."""
    try:
        return dataclasses.replace(MavlinkPlantSettings(), connect_timeout_s=args.connect_timeout)
    except ValueError as e:
        raise ValueError(f"--connect-timeout: {e}") from None
