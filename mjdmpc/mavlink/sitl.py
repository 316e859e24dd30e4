"""SITL-style MAVLink endpoint: a scenario's UAVs in MuJoCo, flown over MAVLink.

What a PX4 SITL offers an offboard controller, for n vehicles behind one link: UAV ``i``
answers to system id ``i + 1`` and speaks as (``i + 1``, component 1, the autopilot). Two
faces (:class:`SitlAutopilot`, ``SitlSettings.autopilot``):

* ``PX4`` (the default): a PX4 stand-in that standard clients (MAVSDK, QGroundControl) can
  fly. Each vehicle boots disarmed and landed in HOLD and has a PX4-like commander (arming,
  DO_SET_MODE, takeoff, land, offboard entry and loss rules, who may fly it), answers every
  COMMAND_LONG / COMMAND_INT with a COMMAND_ACK, takes every SET_POSITION_TARGET_LOCAL_NED
  form PX4 takes for multicopters, and streams PX4's telemetry: see
  :mod:`mjdmpc.mavlink.px4_autopilot`, :mod:`~mjdmpc.mavlink.commander` and
  :mod:`~mjdmpc.mavlink.targets`.
* ``PLAIN``: the bare setpoint endpoint for controllers that do not arm (always armed, no
  commands, the bridge's three setpoint forms from anyone, a braking failsafe after
  ``failsafe_s``): :mod:`mjdmpc.mavlink.plain_endpoint`.

Both: LOCAL_POSITION_NED is relative to the scene's world origin, shared by all UAVs (not each
vehicle's own start, as in PX4's multi-vehicle SITL); ATTITUDE is NED/FRD with FRD body rates;
``time_boot_ms`` is the simulated time. TIMESYNC requests (``tc1 = 0``) are answered once for all
vehicles (they share one clock, in ns of simulated time), as system 1.

Bad input never stops it: the link counts garbage, truncated frames and bad CRCs; here unknown
system ids, wrong components, unsupported frames/masks, NaN/inf fields, clamped velocities,
setpoints and commands from sources that may not fly a vehicle and unhandled message types are
counted (:class:`SitlStats`) and each kind logged once.

Time: the physics runs one inner-loop period (``1 / f_inner``, 10 ms) per period of wall-clock
time; input is read between periods, so a setpoint acts at the next period boundary (the
``setpoint_latency_ms`` figures of :class:`SitlStats`). When it falls more than ``MAX_LAG_S``
behind it drops the lost time (an overrun) rather than running fast. :meth:`SitlVehicles.handle`
and :meth:`SitlVehicles.step` run the same logic in lockstep, without the clock.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import statistics
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import LinkError, LinkSigning, LinkStats, MavIdentity, MavLink, SetpointLimits
from controllers.vehicle.velocity_loops import LoopRates
from mjdmpc.mavlink.peer_link import PeerLink
from mjdmpc.mavlink.plain_endpoint import PlainEndpoint
from mjdmpc.mavlink.px4_autopilot import Px4Autopilot, Px4Settings
from mjdmpc.mavlink.sitl_stats import SitlStats, VehicleMode
from mjdmpc.sim.mujoco_plant import MujocoVehicles, quat_to_euler_zyx

__all__ = [
    "SitlAutopilot",
    "SitlSettings",
    "SitlStats",
    "SitlVehicles",
    "VehicleMode",
    "limits_for",
]

logger = logging.getLogger(__name__)

PAPER_V_MAX: Final = 2.5
"""The paper's bound on each body velocity component |U|, |V|, |W| (m/s)."""

MAX_LAG_S: Final = 0.1
"""Largest lag of the simulation behind wall-clock time before it drops the lost time (s)."""

_LATENCY_SAMPLES: Final = 10_000


def limits_for(v_max: float, yaw_rate_max: float = 1.0) -> SetpointLimits:
    """World-frame setpoint limits that pass every body command with ``|U|, |V|, |W| <= v_max``.

    A body vector bounded per axis by ``v_max`` has a norm up to ``sqrt(3) v_max`` whatever the
    attitude, so both the horizontal and the vertical world speed are bounded by that.

    Args:
        v_max: Per-axis body velocity bound (m/s), > 0.
        yaw_rate_max: Yaw-rate bound (rad/s), > 0.
    """
    return SetpointLimits(
        v_xy_max=math.sqrt(3.0) * v_max, v_z_max=math.sqrt(3.0) * v_max, yaw_rate_max=yaw_rate_max
    )


class SitlAutopilot(enum.Enum):
    """Which autopilot the simulated vehicles stand in for."""

    PX4 = "px4"
    """PX4's conventions: disarmed at boot, commands, modes, access control, PX4 telemetry."""
    PLAIN = "plain"
    """A bare setpoint endpoint: always armed, setpoints from anyone, no commands."""


@dataclasses.dataclass(frozen=True)
class SitlSettings:
    """What the simulated vehicles accept and publish, and how fast."""

    autopilot: SitlAutopilot = SitlAutopilot.PX4
    """PX4 stand-in (default) or the plain setpoint endpoint."""

    px4: Px4Settings = dataclasses.field(default_factory=Px4Settings)
    """Commander rules, allow-list and geodetic origin of the PX4 face (unused by PLAIN)."""

    limits: SetpointLimits = dataclasses.field(default_factory=lambda: limits_for(PAPER_V_MAX))
    """Bounds on the commanded world velocity and yaw rate (ENU); beyond them setpoints are
    clamped and counted. Default :func:`limits_for` the paper's 2.5 m/s per body axis."""

    K_p: float = 1.0
    """PLAIN: position gain of position + velocity setpoints, velocity per position error
    (1/s), > 0 (PX4 takes its gains from ``px4.commander.gains``)."""

    failsafe_s: float = 0.5
    """PLAIN: setpoint silence after which a UAV brakes and hovers (s), > 0 (PX4 takes
    ``px4.commander.offboard_loss_s``, COM_OF_LOSS_T)."""

    telemetry_hz: float = 50.0
    """LOCAL_POSITION_NED and ATTITUDE rate per UAV (Hz); must divide ``f_inner``."""

    heartbeat_hz: float = 1.0
    """HEARTBEAT rate per UAV (Hz); must divide ``f_inner``."""

    dt: float = 0.0025
    """Physics time step (s)."""

    f_inner: float = 100.0
    """Velocity-loop rate (Hz); its period is a whole number of ``dt``."""

    def __post_init__(self) -> None:
        if not isinstance(self.autopilot, SitlAutopilot):
            raise ValueError(f"autopilot must be a SitlAutopilot, got {self.autopilot!r}")
        if not isinstance(self.px4, Px4Settings):
            raise ValueError(f"px4 must be a Px4Settings, got {self.px4!r}")
        if not isinstance(self.limits, SetpointLimits):
            raise ValueError(f"limits must be a SetpointLimits, got {self.limits!r}")
        for name in ("K_p", "failsafe_s", "telemetry_hz", "heartbeat_hz", "dt", "f_inner"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        LoopRates(dt=self.dt, f_inner=self.f_inner, T_c=1.0 / self.f_inner)
        for name in ("telemetry_hz", "heartbeat_hz"):
            ratio = self.f_inner / getattr(self, name)
            if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9 * ratio:
                raise ValueError(
                    f"{name} must divide f_inner = {self.f_inner} Hz (a whole number of "
                    f"inner-loop periods), got {getattr(self, name)!r}"
                )

    def periods(self, rate_hz: float) -> int:
        """Inner-loop periods per period of ``rate_hz``."""
        return round(self.f_inner / rate_hz)


class SitlVehicles:
    """The UAVs of one scene behind one MAVLink link, paced to wall-clock time.

    Use as a context manager (opens and closes the link), then either :meth:`run_for` in the
    calling thread or :meth:`start` / :meth:`stop` a background thread.

    Args:
        url: Where to listen, a mavutil connection string, e.g. ``"udpin:127.0.0.1:14540"``
            (port 0 picks a free one, see :attr:`local_address`).
        starts: Start positions, world ENU, (n, 3) (m).
        yaws: Start yaws, ENU, (n,) (rad).
        settings: Autopilot face, limits, gains and rates.
        tlog_path: Where to record every frame sent and received; None records nothing.
        send_to: (host, port) pairs to send to from the start, as PX4 does (``url`` must then
            be ``udpin:``); a client that only listens hears the vehicles there.
        model_path: MJCF of every vehicle, or one per vehicle; None: the default quadrotor.
        signing: MAVLink 2 signing of the link: every frame sent is signed, unsigned and badly
            signed input is dropped and counted (``stats().link.bad_data``); None: unsigned.
    """

    def __init__(
        self,
        url: str,
        starts: np.ndarray,
        yaws: np.ndarray,
        settings: SitlSettings | None = None,
        *,
        tlog_path: str | Path | None = None,
        send_to: tuple[tuple[str, int], ...] = (),
        model_path: Path | str | Sequence[Path | str] | None = None,
        signing: LinkSigning | None = None,
    ) -> None:
        self.settings = SitlSettings() if settings is None else settings
        s = self.settings
        n = len(starts)
        if not 1 <= n <= 255:
            raise ValueError(f"starts must hold 1..255 vehicles (MAVLink system ids), got {n}")
        rates = LoopRates(dt=s.dt, f_inner=s.f_inner, T_c=1.0 / s.f_inner)
        vehicle = {} if model_path is None else {"model_path": model_path}
        self._vehicles = MujocoVehicles(starts, yaws, rates, **vehicle)
        self.n = self._vehicles.n
        self._starts = np.asarray(starts, dtype=float).copy()
        self._yaws = np.asarray(yaws, dtype=float).copy()
        self._ids = [MavIdentity(i + 1, mavlink2.MAV_COMP_ID_AUTOPILOT1) for i in range(self.n)]
        if send_to:
            self._link: MavLink = PeerLink(
                url, self._ids[0], send_to, tlog_path=tlog_path, signing=signing
            )
        else:
            self._link = MavLink(url, self._ids[0], tlog_path=tlog_path, signing=signing)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._warned: set[str] = set()
        self._last_link_stats: LinkStats | None = None
        self._reset()

    def _reset(self) -> None:
        self._vehicles.reset()
        self._ticks = 0
        self._euler = quat_to_euler_zyx(self._vehicles.quats)
        self._timesync_replies = 0
        self._overruns = 0
        self._arrivals: list[float] = []
        self._latencies: deque[float] = deque(maxlen=_LATENCY_SAMPLES)
        self._latency_count = 0
        s = self.settings
        if s.autopilot is SitlAutopilot.PX4:
            self._face: Px4Autopilot | PlainEndpoint = Px4Autopilot(
                self._ids,
                self._starts,
                self._yaws,
                s.limits,
                s.px4,
                s.f_inner,
                s.telemetry_hz,
                self._link.send,
            )
        else:
            self._face = PlainEndpoint(
                self._ids,
                s.limits,
                s.K_p,
                s.failsafe_s,
                s.periods(s.telemetry_hz),
                s.periods(s.heartbeat_hz),
                self._link.send,
            )

    @property
    def url(self) -> str:
        """The connection string listened on."""
        return self._link.url

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of the open socket; None for other links or when closed."""
        return self._link.local_address

    def open(self) -> SitlVehicles:
        """Open the link; the vehicles stand at their starts with t = 0.

        Raises:
            LinkError: The link cannot be opened (or is open).
        """
        self._link.open()
        with self._lock:
            self._reset()
        return self

    def close(self) -> None:
        """Stop the thread (if any) and close the link; counters stay readable."""
        try:
            self.stop()
        finally:
            if self._link.is_open:
                self._last_link_stats = self._link.stats()
            self._link.close()

    def __enter__(self) -> SitlVehicles:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def start(self) -> None:
        """Fly in a background thread until :meth:`stop`.

        Raises:
            LinkError: The link is not open.
            RuntimeError: Already running.
        """
        if not self._link.is_open:
            raise LinkError(f"link url={self.url!r} is not open; open() the vehicles first")
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("SitlVehicles is already running")
        self._stop.clear()
        self._error = None
        self._thread = threading.Thread(target=self._run_thread, name="mjdmpc-sitl", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the background thread and wait for it; re-raises what stopped it, if anything.

        Args:
            timeout: Longest wait for the thread (s).
        """
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is None:
            return
        thread.join(timeout)
        if thread.is_alive():
            logger.warning("SITL thread did not stop within %.1f s", timeout)
        error, self._error = self._error, None
        if error is not None:
            raise error

    def request_stop(self) -> None:
        """Ask :meth:`run_for` (or the thread) to return at its next period; safe in a signal
        handler."""
        self._stop.set()

    def _run_thread(self) -> None:
        try:
            self._fly(math.inf)
        except Exception as exc:  # thread boundary: kept for stop() to raise
            self._error = exc
            logger.exception("SITL stopped on an error")

    def run_for(self, seconds: float = math.inf) -> None:
        """Fly in the calling thread for ``seconds`` of wall-clock time, or until
        :meth:`request_stop`.

        Raises:
            ValueError: ``seconds`` is not a number > 0.
            LinkError: The link is not open.
            SimulationUnstableError: A vehicle diverged.
        """
        if not (isinstance(seconds, int | float) and seconds > 0.0):
            raise ValueError(f"seconds must be a number > 0, got {seconds!r}")
        if not self._link.is_open:
            raise LinkError(f"link url={self.url!r} is not open; open() the vehicles first")
        self._stop.clear()
        self._fly(seconds)

    def _fly(self, seconds: float) -> None:
        period = self._vehicles.rates.T_inner
        now = time.monotonic()
        end, next_tick = now + seconds, now
        while not self._stop.is_set() and now < end:
            if now >= next_tick:
                with self._lock:
                    self._latencies.extend(now - arrival for arrival in self._arrivals)
                    self._latency_count += len(self._arrivals)
                    self._arrivals.clear()
                    self._tick()
                next_tick += period
                if now - next_tick > MAX_LAG_S:
                    with self._lock:
                        self._overruns += 1
                    self._warn_once("overrun", "SITL fell %.2f s behind real time", now - next_tick)
                    next_tick = now + period
            wait = max(0.0, min(next_tick, end) - time.monotonic())
            messages = self._link.receive(timeout=wait)
            if messages:
                arrival = time.monotonic()
                with self._lock:
                    for msg in messages:
                        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                            self._arrivals.append(arrival)
                        self._handle(msg)
            now = time.monotonic()

    def handle(self, messages: Iterable[mavlink2.MAVLink_message]) -> None:
        """Act on received messages now, as the real-time loop does between periods.

        With :meth:`step`, this runs the SITL in lockstep without its clock (tests, tools);
        replies and telemetry still go out on the open link.

        Raises:
            RuntimeError: The background thread is running.
        """
        self._require_lockstep()
        with self._lock:
            for msg in messages:
                self._handle(msg)

    def step(self, periods: int = 1) -> None:
        """Fly ``periods`` inner-loop periods now, as the real-time loop does on its clock.

        Raises:
            ValueError: ``periods`` is not an int >= 1.
            RuntimeError: The background thread is running.
            LinkError: The link is not open.
        """
        if isinstance(periods, bool) or not isinstance(periods, int) or periods < 1:
            raise ValueError(f"periods must be an int >= 1, got {periods!r}")
        self._require_lockstep()
        if not self._link.is_open:
            raise LinkError(f"link url={self.url!r} is not open; open() the vehicles first")
        with self._lock:
            for _ in range(periods):
                self._tick()

    def _require_lockstep(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("SitlVehicles is running in its thread; stop() it to step it")

    def _warn_once(self, key: str, message: str, *args: object) -> None:
        if key in self._warned:
            logger.debug(message, *args)
        else:
            self._warned.add(key)
            logger.warning(message + " (further occurrences logged at DEBUG)", *args)

    def _tick(self) -> None:
        """One inner-loop period: the face's rules and targets, physics, telemetry when due."""
        vehicles = self._vehicles
        v_cmd, psi_dot_cmd = self._face.command(
            vehicles.t, vehicles.positions, vehicles.twist[:, :3], self._euler
        )
        vehicles.step(v_cmd, psi_dot_cmd)
        self._euler = quat_to_euler_zyx(vehicles.quats)
        self._ticks += 1
        twist = vehicles.twist
        self._face.publish(
            self._ticks,
            vehicles.t,
            vehicles.positions,
            twist[:, :3].copy(),
            self._euler,
            twist[:, 3:].copy(),
        )

    def _handle(self, msg: mavlink2.MAVLink_message) -> None:
        if msg.get_type() != "TIMESYNC":
            self._face.handle(msg, self._vehicles.t)
        elif msg.tc1 == 0:
            now_ns = int(self._vehicles.t * 1e9)
            self._link.send(mavlink2.MAVLink_timesync_message(now_ns, msg.ts1), self._ids[0])
            self._timesync_replies += 1

    def positions(self) -> np.ndarray:
        """Vehicle origins now, world ENU, (n, 3) (m)."""
        with self._lock:
            return self._vehicles.positions

    def velocities(self) -> np.ndarray:
        """Vehicle velocities now, world ENU, (n, 3) (m/s)."""
        with self._lock:
            return self._vehicles.twist[:, :3].copy()

    def stats(self) -> SitlStats:
        """A snapshot of the counters."""
        link = self._link.stats() if self._link.is_open else self._last_link_stats
        with self._lock:
            return SitlStats(
                sim_time_s=self._vehicles.t,
                autopilot=self.settings.autopilot.value,
                timesync_replies=self._timesync_replies,
                overruns=self._overruns,
                link=link,
                vehicles=self._vehicles.summary(),
                setpoint_latency_ms=self._latency_summary(),
                **self._face.counters(),
            )

    def _latency_summary(self) -> dict[str, float]:
        samples = sorted(self._latencies)
        if not samples:
            return {"count": 0}
        return {
            "count": self._latency_count,
            "median": 1e3 * statistics.median(samples),
            "p99": 1e3 * samples[min(len(samples) - 1, int(0.99 * len(samples)))],
            "max": 1e3 * samples[-1],
        }
