"""Velocity-loop gains derived from the vehicle: mass, inertia and actuator authority.

The reference is the cascade tuned for ``models/quadrotor.xml`` at 100 Hz (the defaults of
:class:`VelocityLoopGains`): rate loop ``K_omega`` = 20 1/s, attitude ``K_R`` = 8 1/s, velocity
``K_v_xy`` = 3.5 1/s. A vehicle with less angular authority gets the same cascade slowed down
by a factor ``s`` in time: every bandwidth times ``s``, every integral gain times ``s^2``, the
rate bounds times ``s``. The closed loop keeps its shape (overshoot, damping) and runs ``1/s``
times slower, and the angular acceleration it asks for at a full rate command,
``K_omega * omega_max``, shrinks by ``s^2``. ``s`` is chosen so that this demand stays within
a margin of what the actuators give at hover thrust:

    s_rp  = min(1, sqrt(MARGIN_RP  * alpha_rp / (K_omega_xy * omega_max_xy)))
    s_yaw = min(1, sqrt(MARGIN_YAW * alpha_z  / (K_omega_z  * omega_max_z)))

with ``alpha_rp`` the smaller of the roll and pitch accelerations and the reference gains in the
denominators. A full roll/pitch rate command from rest, the largest demand the rate loop makes in
normal flight, may ask 80 % of the authority (roll and pitch must not saturate); yaw may ask
for twice its own (the allocation gives yaw up before roll and pitch, and yaw rate
commands are small). Vertical gains act on thrust directly and are kept; the vertical
acceleration and tilt bounds follow the thrust-to-weight ratio. For the reference quadrotor
``s_rp = s_yaw = 1``: the derived gains are the defaults.

Frames: body FLU. Units SI, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.vehicle.model import ALLOCATED_ROWS, FZ, TX, TY, VehicleModel
from controllers.vehicle.velocity_loops import LoopRates, VelocityLoopGains

MARGIN_RP = 0.8
"""Share of the roll/pitch angular acceleration at hover that a full rate command may ask."""
MARGIN_YAW = 2.0
"""Yaw angular acceleration a full yaw-rate command may ask, over what the actuators give."""
REFERENCE = VelocityLoopGains()
"""The reference cascade (the quadrotor's tuning at 100 Hz)."""
REFERENCE_F_INNER = 100.0
"""Loop rate of the reference cascade (Hz); slower loops scale the bandwidths down with it."""


@dataclass(frozen=True)
class Authority:
    """What the actuators of one vehicle can do about hover."""

    alpha_max: np.ndarray
    """Largest angular acceleration about each body axis alone at hover thrust, both signs,
    (3,) (rad/s^2)."""
    tau_max: np.ndarray
    """The torques behind ``alpha_max``, (3,) (N m)."""
    T_max: float
    """Largest collective thrust with zero torque (N)."""
    twr: float
    """Thrust-to-weight ratio ``T_max / (m g)``."""
    a_up_max: float
    """Largest upward acceleration at level attitude, ``T_max / m - g`` (m/s^2)."""
    arm_length: float
    """Largest distance of a thrust-producing actuator's line from the centre of mass (m); 0
    for a vehicle whose thrust and moments come from one wrench site."""


def authority(vehicle: VehicleModel) -> Authority:
    """The vehicle's authority about hover (roll, pitch, yaw each alone, thrust at m g)."""
    M = vehicle.B[list(ALLOCATED_ROWS)]
    A = np.linalg.pinv(M)
    u0 = vehicle.T_hover * A[:, 0]
    tau = np.empty(3)
    for k in range(3):
        d = A[:, 1 + k]
        up = _largest_step(u0, d, vehicle.ctrl_min, vehicle.ctrl_max)
        down = _largest_step(u0, -d, vehicle.ctrl_min, vehicle.ctrl_max)
        tau[k] = min(up, down)
    J_diag = np.diag(vehicle.J)
    thrusting = vehicle.B[FZ] > 1e-9
    lever = np.hypot(vehicle.B[TX], vehicle.B[TY])
    arm = float(np.max(lever[thrusting] / vehicle.B[FZ, thrusting])) if thrusting.any() else 0.0
    return Authority(
        alpha_max=tau / J_diag,
        tau_max=tau,
        T_max=vehicle.T_max,
        twr=vehicle.T_max / vehicle.T_hover,
        a_up_max=vehicle.T_max / vehicle.m - vehicle.g,
        arm_length=arm,
    )


def _largest_step(u0: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest s >= 0 with ``lo <= u0 + s d <= hi`` (inf when d is zero)."""
    room = np.where(d > 0.0, hi - u0, lo - u0)
    moving = np.abs(d) > 1e-15
    if not moving.any():
        return math.inf
    return float(max(np.min(room[moving] / d[moving]), 0.0))


@dataclass(frozen=True)
class Tuning:
    """Gains derived for one vehicle and the numbers behind them."""

    gains: VelocityLoopGains
    """The derived gains."""
    authority: Authority
    """The vehicle's authority."""
    s_rp: float
    """Time scale of the roll/pitch and horizontal cascade against the reference (1: as fast)."""
    s_yaw: float
    """Time scale of the yaw cascade against the reference."""

    @property
    def demand_rp(self) -> float:
        """Roll/pitch angular acceleration asked at a full rate command (rad/s^2)."""
        return self.gains.K_omega_xy * self.gains.omega_max_xy

    @property
    def demand_yaw(self) -> float:
        """Yaw angular acceleration asked at a full yaw-rate command (rad/s^2)."""
        return self.gains.K_omega_z * self.gains.omega_max_z


def derive_gains(vehicle: VehicleModel, rates: LoopRates | None = None) -> Tuning:
    """Gains for ``vehicle`` (see the module docstring).

    Args:
        vehicle: The vehicle model.
        rates: The loop rates; a loop slower than the reference's 100 Hz scales every
            bandwidth down with it.

    Returns:
        The gains and the authority and scales they come from.
    """
    rates = LoopRates() if rates is None else rates
    auth = authority(vehicle)
    ref = REFERENCE
    s_rate = min(1.0, rates.f_inner / REFERENCE_F_INNER)
    alpha_rp = float(min(auth.alpha_max[0], auth.alpha_max[1]))
    s_rp = min(s_rate, math.sqrt(MARGIN_RP * alpha_rp / (ref.K_omega_xy * ref.omega_max_xy)))
    s_yaw = min(
        s_rate, math.sqrt(MARGIN_YAW * float(auth.alpha_max[2]) / (ref.K_omega_z * ref.omega_max_z))
    )
    # Tilt: keep 20 % of the angle at which the thrust would just carry the weight.
    tilt_thrust = 0.8 * math.acos(min(1.0, 1.0 / auth.twr))
    a_max_z = min(ref.a_max_z, 0.5 * auth.a_up_max, 0.9 * vehicle.g)
    gains = VelocityLoopGains(
        K_v_xy=ref.K_v_xy * s_rp,
        K_v_z=ref.K_v_z * s_rate,
        K_i_xy=ref.K_i_xy * s_rp**2,
        K_i_z=ref.K_i_z * s_rate**2,
        a_i_max=min(ref.a_i_max, 0.75 * a_max_z),
        a_max_xy=ref.a_max_xy,
        a_max_z=a_max_z,
        tilt_max=min(ref.tilt_max, tilt_thrust),
        K_R=ref.K_R * s_rp,
        K_yaw=ref.K_yaw * s_yaw,
        psi_err_max=ref.psi_err_max,
        omega_max_xy=ref.omega_max_xy * s_rp,
        omega_max_z=ref.omega_max_z * s_yaw,
        K_omega_xy=ref.K_omega_xy * s_rp,
        K_omega_z=ref.K_omega_z * s_yaw,
    )
    return Tuning(gains=gains, authority=auth, s_rp=s_rp, s_yaw=s_yaw)
