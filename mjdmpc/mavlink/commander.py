"""One simulated vehicle's PX4-like commander: arming, flight modes, offboard rules, land
detection, and who may fly it.

A plain state machine, no I/O: :class:`Px4Autopilot <mjdmpc.mavlink.px4_autopilot.Px4Autopilot>`
feeds it commands and setpoints and asks it, every inner-loop period, for the velocity and yaw
rate to fly. Rules, as PX4's commander has them:

* It boots disarmed, landed, in HOLD (AUTO.LOITER).
* Offboard (as PX4 main of 2025 answers, measured): armed, OFFBOARD is entered only while
  setpoints stream (one from an accepted source within ``offboard_stream_s``), else
  TEMPORARILY_REJECTED ("Switching to Offboard is currently not available"); disarmed, the
  mode is taken at once and arming then needs the stream. In OFFBOARD it flies the latest
  setpoint of an accepted source, and armed, after ``offboard_loss_s`` (COM_OF_LOSS_T)
  without one, it switches to HOLD and says so (a failsafe; PX4's default COM_OBL_RC_ACT
  goes to POSCTL, which without sticks holds the same way). Disarming in the air is
  TEMPORARILY_REJECTED unless forced; NAV_TAKEOFF while disarmed selects TAKEOFF, flown
  once armed.
* TAKEOFF climbs to the asked height at ``takeoff_speed`` (MPC_TKO_SPEED) and, within
  ``takeoff_acceptance_m`` of it, switches to HOLD at that height; LAND descends at
  ``land_speed`` (MPC_LAND_SPEED) over the point where it started; a vehicle that lands (in
  any mode) after having flown disarms ``disarm_land_s`` later (COM_DISARM_LAND); one that
  does not take off within ``disarm_preflight_s`` of arming (COM_DISARM_PRFLT) disarms too.
* HOLD and POSCTL (no sticks: the same) hold the position and yaw where they were entered.
* Disarmed, or armed on the ground outside OFFBOARD and TAKEOFF, it flies zero velocity: the
  velocity loops keep running (idle motors are not modelled), which keeps a grounded vehicle
  standing.

Who may fly it (:meth:`Commander.accepts`): the source that armed it or took it into offboard
(its controller, until it disarms), and every source of the allow-list. Before it has a
controller and without an allow-list anyone may; with an allow-list only those on it. Setpoints
and flight commands from anyone else change nothing: they are counted per source
(:attr:`Commander.foreign`), logged once per source, and commands are DENIED.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import SetpointLimits
from bridge.codec.modes import PX4_HOLD, PX4_LAND, PX4_OFFBOARD, PX4_POSCTL, PX4_TAKEOFF, Px4Mode
from mjdmpc.mavlink.access import AcceptEntry, Source
from mjdmpc.mavlink.targets import Target, TrackingGains, track

__all__ = ["Commander", "CommanderSettings", "LandedState", "Notice", "Outcome"]

logger = logging.getLogger(__name__)

_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
_DENIED = mavlink2.MAV_RESULT_DENIED
_LATER = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE, as EXTENDED_SYS_STATE reports it."""

    ON_GROUND = mavlink2.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mavlink2.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mavlink2.MAV_LANDED_STATE_TAKEOFF
    LANDING = mavlink2.MAV_LANDED_STATE_LANDING


@dataclass(frozen=True)
class CommanderSettings:
    """The commander's rules and speeds; PX4's parameter in each field's docstring."""

    offboard_loss_s: float = 1.0
    """Setpoint silence in OFFBOARD after which it switches to HOLD (s), > 0 (COM_OF_LOSS_T)."""

    offboard_stream_s: float = 0.5
    """Entering OFFBOARD needs a setpoint within this (s), > 0 (PX4: 0.5 s, fixed)."""

    takeoff_alt_m: float = 2.5
    """Takeoff height above home when NAV_TAKEOFF gives none (m), > 0 (MIS_TAKEOFF_ALT)."""

    takeoff_speed: float = 1.5
    """Climb rate of TAKEOFF (m/s), > 0 (MPC_TKO_SPEED)."""

    takeoff_acceptance_m: float = 0.8
    """TAKEOFF is done, and HOLD takes over (holding the asked height), this close below the
    asked height (m), > 0 (NAV_MC_ALT_RAD)."""

    land_speed: float = 0.7
    """Descent rate of LAND (m/s), > 0 (MPC_LAND_SPEED)."""

    disarm_land_s: float = 2.0
    """Time on the ground after a flight before it disarms (s), > 0 (COM_DISARM_LAND)."""

    disarm_preflight_s: float = 10.0
    """Time after arming without a takeoff before it disarms (s), > 0 (COM_DISARM_PRFLT)."""

    ground_height_m: float = 0.1
    """A vehicle origin below this height (m), world ENU z, and slower than
    ``ground_speed`` is on the ground, > 0 (the MuJoCo floor is at z = 0)."""

    ground_speed: float = 0.25
    """Speed below which a low vehicle is on the ground (m/s), > 0."""

    land_detect_s: float = 0.2
    """How long the ground condition must hold before it counts as landed (s), > 0."""

    gains: TrackingGains = dataclasses.field(default_factory=TrackingGains)
    """Outer position and yaw loop gains."""

    accept: tuple[AcceptEntry, ...] = ()
    """Allow-list: sources that may always fly the vehicle (``--accept``)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name in ("gains", "accept"):
                continue
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{f.name} must be a finite number > 0, got {value!r}")
        if not isinstance(self.gains, TrackingGains):
            raise ValueError(f"gains must be a TrackingGains, got {self.gains!r}")
        if not all(isinstance(entry, AcceptEntry) for entry in self.accept):
            raise ValueError(f"accept must hold AcceptEntry values, got {self.accept!r}")


@dataclass(frozen=True)
class Outcome:
    """How a command went: a MAV_RESULT and, when denied, why."""

    result: int
    reason: str = ""


@dataclass(frozen=True)
class Notice:
    """Something the vehicle tells its ground station (a STATUSTEXT)."""

    severity: int
    """MAV_SEVERITY."""
    text: str


class Commander:
    """The PX4-like commander of one vehicle (see the module docstring).

    Args:
        system_id: The vehicle's MAVLink system id (for messages and logs).
        settings: Rules and speeds.
        limits: Bounds on the world velocity and yaw rate it flies.
        position: Start position, world ENU, (3,) (m).
        yaw: Start yaw (rad), ENU.
    """

    def __init__(
        self,
        system_id: int,
        settings: CommanderSettings,
        limits: SetpointLimits,
        position: np.ndarray,
        yaw: float,
    ) -> None:
        self.system_id = system_id
        self.settings = settings
        self.limits = limits
        self.armed = False
        self.mode: Px4Mode = PX4_HOLD
        self.controller: Source | None = None
        self.foreign: Counter[Source] = Counter()
        """Setpoints and commands ignored, per source that may not fly the vehicle."""
        self.failsafes = 0
        """Times offboard was lost and it switched to HOLD."""
        self.in_failsafe = False
        self.notices: list[Notice] = []
        """STATUSTEXTs to send; the autopilot empties the list."""
        self.home = np.array(position, dtype=float)
        self._position = np.array(position, dtype=float)
        self._velocity = np.zeros(3)
        self._yaw = float(yaw)
        self._t = 0.0
        self.landed = bool(position[2] < settings.ground_height_m)
        self._ground_since: float | None = 0.0 if self.landed else None
        self._streams: dict[Source, tuple[float, Target]] = {}
        self._hold = self._hold_here()
        self._takeoff_z = math.nan
        self._armed_at = 0.0
        self._flown = False
        self._warned: set[Source] = set()

    # --- who may fly it ---------------------------------------------------------------------

    def accepts(self, source: Source) -> bool:
        """Whether ``source`` may send this vehicle setpoints and flight commands."""
        if any(entry.matches(source) for entry in self.settings.accept):
            return True
        if self.controller is not None:
            return source == self.controller
        return not self.settings.accept

    def refuse(self, source: Source, what: str) -> Outcome:
        """Count, log (once per source) and deny ``what`` from a source that may not fly it."""
        self.foreign[source] += 1
        owner = f"its controller is {self.controller}" if self.controller else "an allow-list"
        reason = f"{what} denied: {source} may not fly system {self.system_id} ({owner})"
        if source in self._warned:
            logger.debug(reason)
        else:
            self._warned.add(source)
            self.notices.append(Notice(mavlink2.MAV_SEVERITY_WARNING, reason))
            logger.warning(reason + " (further ones from it logged at DEBUG)")
        return Outcome(_DENIED, reason)

    def _deny(self, reason: str, result: int = _DENIED) -> Outcome:
        self.notices.append(Notice(mavlink2.MAV_SEVERITY_CRITICAL, reason))
        logger.info("system %d: %s", self.system_id, reason)
        return Outcome(result, reason)

    def _say(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        self.notices.append(Notice(severity, text))
        logger.info("system %d: %s", self.system_id, text)

    # --- state ------------------------------------------------------------------------------

    @property
    def landed_state(self) -> LandedState:
        """What EXTENDED_SYS_STATE reports."""
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode == PX4_TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == PX4_LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def attitude_controlled(self) -> bool:
        """Whether the attitude is under control (the heartbeat's STABILIZE flag): always but
        in OFFBOARD without setpoints, as PX4 reports it."""
        if self.mode != PX4_OFFBOARD:
            return True
        return self._fresh_target(self._t, self.settings.offboard_loss_s) is not None

    def _hold_here(self) -> Target:
        x, y, z = (float(p) for p in self._position)
        return Target(position=(x, y, z), yaw=self._yaw)

    def _fresh_target(self, t: float, within: float) -> Target | None:
        """The latest setpoint of a source it accepts, if it came within ``within`` s."""
        best: tuple[float, Target] | None = None
        for source, (stamp, target) in self._streams.items():
            if self.accepts(source) and (best is None or stamp > best[0]):
                best = (stamp, target)
        if best is None or t - best[0] > within:
            return None
        return best[1]

    def _enter(self, mode: Px4Mode) -> None:
        if mode != self.mode:
            logger.info("system %d: %s -> %s", self.system_id, self.mode.name, mode.name)
        self.mode = mode
        self.in_failsafe = False
        if mode in (PX4_HOLD, PX4_POSCTL):
            self._hold = self._hold_here()

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.controller = None
        self._say(f"Disarmed {why}")

    # --- commands ---------------------------------------------------------------------------

    def arm(self, source: Source, t: float) -> Outcome:
        """COMPONENT_ARM_DISARM with param1 = 1."""
        if not self.accepts(source):
            return self.refuse(source, "Arming")
        if self.armed:
            return Outcome(_ACCEPTED)
        if (
            self.mode == PX4_OFFBOARD
            and self._fresh_target(t, self.settings.offboard_loss_s) is None
        ):
            return self._deny("Arming denied: offboard mode without setpoints")
        self.armed, self._armed_at, self._flown = True, t, not self.landed
        self.controller = self.controller or source
        self.home = self._position.copy()
        logger.info("system %d: armed by %s", self.system_id, source)
        self._say("Armed by external command")
        return Outcome(_ACCEPTED)

    def disarm(self, source: Source, force: bool = False) -> Outcome:
        """COMPONENT_ARM_DISARM with param1 = 0 (param2 = 21196 forces it in the air)."""
        if not self.accepts(source):
            return self.refuse(source, "Disarming")
        if not self.armed:
            return Outcome(_ACCEPTED)
        if not self.landed and not force:
            return self._deny("Disarming denied: not landed", _LATER)
        logger.info("system %d: disarmed by %s", self.system_id, source)
        self._disarm("by external command")
        return Outcome(_ACCEPTED)

    def set_mode(self, mode: Px4Mode, source: Source, t: float) -> Outcome:
        """DO_SET_MODE with a PX4 custom mode."""
        if not self.accepts(source):
            return self.refuse(source, f"Switching to {mode.name}")
        if mode == PX4_OFFBOARD:
            streaming = self._fresh_target(t, self.settings.offboard_stream_s) is not None
            if self.armed and not streaming:
                return self._deny("Switching to Offboard is currently not available", _LATER)
            self.controller = self.controller or source
            self._enter(mode)
            return Outcome(_ACCEPTED)
        if mode == PX4_TAKEOFF:
            return self.takeoff(source, math.nan)
        if mode in (PX4_HOLD, PX4_POSCTL, PX4_LAND):
            self._enter(mode)
            return Outcome(_ACCEPTED)
        return self._deny(f"Switching to {mode.name} denied: not supported by mjdmpc sitl")

    def takeoff(self, source: Source, z: float) -> Outcome:
        """NAV_TAKEOFF to world ENU height ``z`` (m); NaN: ``takeoff_alt_m`` above home."""
        if not self.accepts(source):
            return self.refuse(source, "Takeoff")
        self._takeoff_z = self.home[2] + self.settings.takeoff_alt_m if math.isnan(z) else z
        self._enter(PX4_TAKEOFF)
        self._hold = self._hold_here()
        return Outcome(_ACCEPTED)

    def land(self, source: Source) -> Outcome:
        """NAV_LAND: descend where it is, land, disarm."""
        if not self.accepts(source):
            return self.refuse(source, "Landing")
        self._enter(PX4_LAND)
        self._hold = self._hold_here()
        return Outcome(_ACCEPTED)

    def setpoint(self, source: Source, t: float, target: Target) -> bool:
        """A decoded SET_POSITION_TARGET_LOCAL_NED; returns whether it was taken."""
        if not self.accepts(source):
            self.refuse(source, "Setpoint")
            return False
        self._streams[source] = (t, target)
        return True

    # --- every inner-loop period ------------------------------------------------------------

    def update(
        self, t: float, position: np.ndarray, velocity: np.ndarray, yaw: float
    ) -> tuple[np.ndarray, float]:
        """Observe the vehicle, apply the timed rules, and say what to fly.

        Args:
            t: Simulated time (s).
            position: World ENU position (3,) (m).
            velocity: World ENU velocity (3,) (m/s).
            yaw: ENU yaw (rad).

        Returns:
            World ENU velocity (3,) (m/s) and ENU yaw rate (rad/s) for the velocity loops.
        """
        s = self.settings
        self._t, self._position, self._velocity, self._yaw = t, position, velocity, yaw
        low = position[2] < s.ground_height_m and float(np.linalg.norm(velocity)) < s.ground_speed
        if not low:
            self._ground_since = None
            self.landed = False
        elif self._ground_since is None:
            self._ground_since = t
        elif t - self._ground_since >= s.land_detect_s:
            self.landed = True
        if self.armed and not self.landed and not self._flown:
            self._flown = True
            self._say("Takeoff detected")
        self._timed_rules(t)
        return self._command(t)

    def _timed_rules(self, t: float) -> None:
        s = self.settings
        lost = self._fresh_target(t, s.offboard_loss_s) is None
        if self.armed and self.mode == PX4_OFFBOARD and lost:
            self._enter(PX4_HOLD)
            self.failsafes += 1
            self.in_failsafe = True
            logger.warning(
                "system %d: no offboard setpoint for %g s, holding",
                self.system_id,
                s.offboard_loss_s,
            )
            self._say(
                "Failsafe activated: no offboard setpoint, holding", mavlink2.MAV_SEVERITY_WARNING
            )
        if (
            self.mode == PX4_TAKEOFF
            and self._position[2] >= self._takeoff_z - s.takeoff_acceptance_m
        ):
            self._enter(PX4_HOLD)
            self._hold = Target(position=(*self._hold.position[:2], self._takeoff_z), yaw=self._yaw)
            self._say("Takeoff complete, holding")
        if not self.armed:
            return
        if self._flown and self.landed and t - (self._ground_since or t) >= s.disarm_land_s:
            self._disarm("by landing")
        elif not self._flown and t - self._armed_at >= s.disarm_preflight_s:
            self._disarm("(no takeoff)")

    def _command(self, t: float) -> tuple[np.ndarray, float]:
        s, limits = self.settings, self.limits
        if not self.armed or (self.landed and self.mode not in (PX4_OFFBOARD, PX4_TAKEOFF)):
            return np.zeros(3), 0.0
        if self.mode == PX4_OFFBOARD:
            target = self._fresh_target(t, s.offboard_loss_s) or self._hold
        elif self.mode == PX4_TAKEOFF:
            x, y, _ = self._hold.position
            target = Target(position=(x, y, self._takeoff_z), yaw=self._hold.yaw)
            limits = dataclasses.replace(limits, v_z_max=min(limits.v_z_max, s.takeoff_speed))
        elif self.mode == PX4_LAND:
            x, y, _ = self._hold.position
            target = Target(
                position=(x, y, math.nan),
                velocity=(math.nan, math.nan, -s.land_speed),
                yaw=self._hold.yaw,
            )
        else:
            target = self._hold
        return track(target, self._position, self._yaw, limits, s.gains)
