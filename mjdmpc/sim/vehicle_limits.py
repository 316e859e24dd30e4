"""The MPC's vehicle limits against what a MuJoCo vehicle behind its loops can follow.

The MPC moves its body-velocity input by at most ``dv_max`` per step; the velocity loop follows
such a ramp of ``a`` m/s^2 about ``a / K_v_xy`` behind (the lag of its proportional term), and a
lag beyond :data:`LAG_MAX` leaves the MPC's predictions far from the flight (the quadrotor's
1.25 m/s^2 ramps lag 0.36 m/s, measured 0.4 m/s RMS). The ramp also needs its acceleration
within the loop's bounds with a reserve, and the top speed (``sqrt(3) v_max`` in the world,
any attitude) within what thrust at the tilt bound holds against the drag.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

from controllers.parameters import RateReading, VehicleLimits
from controllers.vehicle.tuning import Tuning

LAG_MAX = 0.5
"""Largest velocity lag behind the MPC's steepest ramp (m/s)."""


ACCEL_RESERVE = 1.5
"""The loops' acceleration bounds over the steepest ramp they follow: a third is kept for the
loop's own corrections (a vehicle whose bound the ramp uses up lags further behind at each
correction; the quadrotor's 4 m/s^2 bound is 3.2 times its 1.25 m/s^2 ramps)."""


class VehicleLimitsError(ValueError):
    """The MPC's limits ask more of a vehicle than it can follow; the message gives the numbers
    and the way out."""


@dataclass(frozen=True)
class Capability:
    """What one vehicle behind its loops can follow."""

    name: str
    """The vehicle's name."""
    a_ramp_max: float
    """Steepest velocity ramp per body axis it follows within LAG_MAX (m/s^2)."""
    speed_max: float
    """Largest steady world speed at the tilt bound against the drag (m/s)."""
    yaw_rate_max: float
    """The loops' yaw-rate bound (rad/s)."""
    why: str = ""
    """What sets ``a_ramp_max``, with its numbers."""


def capability(name: str, tuning: Tuning, m: float, g: float, c_d: float) -> Capability:
    """What the vehicle ``name`` with these gains, mass (kg), gravity and drag (N s/m) follows."""
    gains = tuning.gains
    alpha = float(min(tuning.authority.alpha_max[:2]))
    bounds = {
        LAG_MAX * gains.K_v_xy: (
            f"a lag of {LAG_MAX} m/s at K_v_xy = {gains.K_v_xy:.3g} 1/s, the bandwidth its "
            f"roll/pitch authority of {alpha:.3g} rad/s^2 allows"
        ),
        gains.a_max_xy / (math.sqrt(2.0) * ACCEL_RESERVE): (
            f"its horizontal acceleration bound {gains.a_max_xy:.3g} m/s^2 with a reserve"
        ),
        gains.a_max_z / ACCEL_RESERVE: (
            f"its vertical acceleration bound {gains.a_max_z:.3g} m/s^2 with a reserve "
            f"(thrust-to-weight {tuning.authority.twr:.3g})"
        ),
    }
    a_ramp = min(bounds)
    a_hold = min(gains.a_max_xy, g * math.tan(gains.tilt_max))
    speed = math.inf if c_d == 0.0 else m * a_hold / c_d
    return Capability(name, a_ramp, speed, gains.omega_max_z, bounds[a_ramp])


def ramp(limits: VehicleLimits, T_c: float) -> float:
    """The MPC's steepest velocity ramp per axis (m/s^2)."""
    return float(limits.du_max(T_c)[0]) / T_c


def check(limits: VehicleLimits, T_c: float, capabilities: Sequence[Capability]) -> None:
    """Refuse limits a vehicle cannot follow.

    Raises:
        VehicleLimitsError: naming the vehicle, the limit, the numbers, and ``--limits
            from-vehicle``.
    """
    a = ramp(limits, T_c)
    for cap in capabilities:
        where = f"vehicle {cap.name!r} cannot follow the MPC's limits"
        hint = "; fly it with --limits from-vehicle (limits derived for it) or a stronger model"
        if a > cap.a_ramp_max * (1.0 + 1e-9):
            raise VehicleLimitsError(
                f"{where}: dv_max = {limits.dv_max:g} ({a:.3g} m/s^2 per axis) is above the "
                f"{cap.a_ramp_max:.3g} m/s^2 ramp its loops follow ({cap.why})" + hint
            )
        world = math.sqrt(3.0) * limits.v_max
        if world > cap.speed_max:
            raise VehicleLimitsError(
                f"{where}: v_max = {limits.v_max:g} m/s per axis ({world:.3g} m/s in the "
                f"world) is above its top speed {cap.speed_max:.3g} m/s" + hint
            )
        if limits.omega_max > cap.yaw_rate_max:
            raise VehicleLimitsError(
                f"{where}: omega_max = {limits.omega_max:g} rad/s is above its loops' yaw-rate "
                f"bound {cap.yaw_rate_max:.3g} rad/s" + hint
            )


def derive(limits: VehicleLimits, T_c: float, capabilities: Sequence[Capability]) -> VehicleLimits:
    """``limits`` lowered (never raised) to what every vehicle of the fleet can follow.

    The ramp ``dv_max`` comes down to the slowest vehicle's; ``v_max`` comes down by the same
    factor, so that the distance a UAV needs to stop from ``v_max``, ``v_max^2 / (2 a)``, keeps
    the preset's proportion to the distance the MPC looks ahead at it, ``N_p T_c v_max`` (the
    paper's 2.5 m/s at 1.25 m/s^2 stops within the safe preset's 1 s of look-ahead; a ramp cut
    alone would leave a weak vehicle overshooting its goal by tens of metres). ``v_max`` also
    stays within the slowest vehicle's top speed, ``omega_max`` within its yaw-rate bound.
    """
    a_max = min(c.a_ramp_max for c in capabilities)
    speed = min(c.speed_max for c in capabilities)
    yaw = min(c.yaw_rate_max for c in capabilities)
    a_preset = ramp(limits, T_c)
    a = min(a_preset, a_max)
    dv = a * T_c if limits.rate_reading is RateReading.PER_STEP else a
    return dataclasses.replace(
        limits,
        dv_max=min(limits.dv_max, dv),
        v_max=min(limits.v_max * a / a_preset, 0.9 * speed / math.sqrt(3.0)),
        omega_max=min(limits.omega_max, yaw),
    )
