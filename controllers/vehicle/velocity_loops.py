"""Cascaded velocity loops for n multirotors, vectorised: world velocity to actuator controls.

Cascade, all at the inner-loop rate:
world velocity error -> desired acceleration (PI, with acceleration and tilt limits) -> thrust
direction and attitude (desired yaw integrated from the commanded yaw rate) -> body rates (P on
the geometric attitude error) -> body torques (P on the rate error, scaled by the inertia, plus
the gyroscopic term) -> control allocation.

Frames: world ENU (z up); body FLU; ``R`` maps body to world. Units SI, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from controllers.vehicle.allocation import AllocationResult, ControlAllocator
from controllers.vehicle.model import VehicleModel

_VEE_ROW = np.array([2, 0, 1])
_VEE_COL = np.array([1, 2, 0])
_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


@dataclass(frozen=True)
class VelocityLoopGains:
    """Gains and limits of the velocity cascade."""

    K_v_xy: float = 3.5
    """Horizontal velocity proportional gain (1/s)."""
    K_v_z: float = 5.0
    """Vertical velocity proportional gain (1/s)."""
    K_i_xy: float = 0.7
    """Horizontal velocity integral gain (1/s^2)."""
    K_i_z: float = 1.5
    """Vertical velocity integral gain (1/s^2)."""
    a_i_max: float = 3.0
    """Bound on each axis of the integral term (m/s^2)."""
    a_max_xy: float = 4.0
    """Bound on the norm of the horizontal acceleration command (m/s^2)."""
    a_max_z: float = 4.0
    """Bound on the vertical acceleration command, both signs (m/s^2); below g."""
    tilt_max: float = 0.6
    """Bound on the angle between the thrust direction and world z (rad)."""
    K_R: float = 8.0
    """Roll/pitch attitude gain, attitude error to body rate (1/s)."""
    K_yaw: float = 2.0
    """Yaw attitude gain (1/s)."""
    psi_err_max: float = 0.5
    """Bound on the yaw reference's lead over the measured yaw (rad)."""
    omega_max_xy: float = 4.0
    """Bound on the commanded roll and pitch body rates (rad/s)."""
    omega_max_z: float = 1.5
    """Bound on the commanded yaw body rate (rad/s)."""
    K_omega_xy: float = 20.0
    """Roll/pitch rate gain, rate error to angular acceleration (1/s)."""
    K_omega_z: float = 20.0
    """Yaw rate gain (1/s)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{f.name} must be positive and finite, got {value}")
        if self.tilt_max >= math.pi / 2.0:
            raise ValueError(f"tilt_max must be below pi/2 rad, got {self.tilt_max}")


@dataclass(frozen=True)
class LoopRates:
    """Time steps of the simulation, of the inner loops and of the MPC."""

    dt: float = 0.0025
    """Physics time step (s)."""
    f_inner: float = 100.0
    """Rate of the velocity cascade (Hz); its period must be a whole number of ``dt``."""
    T_c: float = 0.2
    """MPC sampling time (s); a whole number of inner-loop periods."""

    def __post_init__(self) -> None:
        for name in ("dt", "f_inner", "T_c"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        _whole_multiple(self.T_inner, self.dt, "1/f_inner", "dt")
        _whole_multiple(self.T_c, self.T_inner, "T_c", "1/f_inner")

    @property
    def T_inner(self) -> float:
        """Inner-loop period (s)."""
        return 1.0 / self.f_inner

    @property
    def n_physics(self) -> int:
        """Physics steps per inner-loop period."""
        return round(self.T_inner / self.dt)

    @property
    def n_inner(self) -> int:
        """Inner-loop periods per MPC step."""
        return round(self.T_c / self.T_inner)


def _whole_multiple(long: float, short: float, long_name: str, short_name: str) -> None:
    n = round(long / short)
    if n < 1 or abs(n * short - long) > 1e-9 * long:
        raise ValueError(
            f"{long_name} = {long} s must be a whole multiple of {short_name} = {short} s "
            f"(ratio {long / short:.6g})"
        )


@dataclass(frozen=True)
class LoopOutput:
    """One inner-loop update for n vehicles."""

    ctrl: np.ndarray
    """Actuator controls, (n, n_act)."""
    a_cmd: np.ndarray
    """Acceleration command after the limits, world frame, (n, 3) (m/s^2)."""
    accel_limited: np.ndarray
    """Whether an acceleration or tilt limit was active, (n,) bool."""
    allocation: AllocationResult
    """The allocation of the thrust and torques."""


def yaw_of(R: np.ndarray) -> np.ndarray:
    """Z-Y-X yaw of rotation matrices (n, 3, 3), (n,) (rad)."""
    return np.arctan2(R[:, 1, 0], R[:, 0, 0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross is slow on small arrays)."""
    return a[:, _NEXT] * b[:, _PREV] - a[:, _PREV] * b[:, _NEXT]


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


class VelocityLoopController:
    """Tracks world velocity and yaw rate commands for n identical vehicles.

    The plant runs the same cascade compiled (``mjdmpc.sim.compiled_loops``), with this one as
    its reference.
    """

    def __init__(
        self,
        vehicle: VehicleModel,
        n: int,
        gains: VelocityLoopGains | None = None,
        rates: LoopRates | None = None,
    ) -> None:
        """Build the loops for ``n`` vehicles described by ``vehicle``.

        Raises:
            ValueError: ``n`` not positive, or ``a_max_z`` not below the model's ``g``.
        """
        self.gains = VelocityLoopGains() if gains is None else gains
        self.rates = LoopRates() if rates is None else rates
        if n < 1:
            raise ValueError(f"n must be positive, got {n}")
        if self.gains.a_max_z >= vehicle.g:
            raise ValueError(f"a_max_z must be below g = {vehicle.g}, got {self.gains.a_max_z}")
        self.vehicle = vehicle
        self.n = n
        self.allocator = ControlAllocator(vehicle)
        gn = self.gains
        self._K_v = np.array([gn.K_v_xy, gn.K_v_xy, gn.K_v_z])
        self._K_i = np.array([gn.K_i_xy, gn.K_i_xy, gn.K_i_z])
        self._K_R = np.array([gn.K_R, gn.K_R, gn.K_yaw])
        self._omega_max = np.array([gn.omega_max_xy, gn.omega_max_xy, gn.omega_max_z])
        self._v_int_max = gn.a_i_max / self._K_i
        self._tan_tilt_max = math.tan(gn.tilt_max)
        self._JK_omega_T = (vehicle.J * np.array([gn.K_omega_xy, gn.K_omega_xy, gn.K_omega_z])).T
        self._J_T = vehicle.J.T.copy()
        self.integrators = np.zeros((n, 4))
        """The integrators, [v_int (3), psi_ref] per vehicle, (n, 4) (m/s, rad); updated in
        place (a compiled cascade shares them)."""
        self._v_int = self.integrators[:, :3]
        self._psi_ref = self.integrators[:, 3]

    def constants(self) -> np.ndarray:
        """The cascade's constants packed for a compiled cascade, (23,): K_v, K_i, K_R,
        omega_max, v_int_max (3 each), a_max_z, a_max_xy, tan(tilt_max), psi_err_max, g,
        T_inner, m, pi."""
        gn = self.gains
        scalars = [gn.a_max_z, gn.a_max_xy, self._tan_tilt_max, gn.psi_err_max]
        scalars += [self.vehicle.g, self.rates.T_inner, self.vehicle.m, np.pi]
        gains = (self._K_v, self._K_i, self._K_R, self._omega_max, self._v_int_max)
        return np.concatenate([*gains, scalars])

    def rate_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """The rate loop's matrices as :meth:`update` multiplies by them (right-hand side),
        ``(J K_omega)^T`` and ``J^T``, each (3, 3); do not modify."""
        return self._JK_omega_T, self._J_T

    def reset(self, R: np.ndarray) -> None:
        """Clear the integrators and hold the current yaw.

        Args:
            R: Body-to-world rotations, (n, 3, 3).
        """
        self._v_int[:] = 0.0
        self._psi_ref[:] = yaw_of(R)

    def update(
        self,
        R: np.ndarray,
        v: np.ndarray,
        omega: np.ndarray,
        v_cmd: np.ndarray,
        psi_dot_cmd: np.ndarray,
    ) -> LoopOutput:
        """One inner-loop step.

        Args:
            R: Body-to-world rotations, (n, 3, 3).
            v: Velocity of the body origin, world frame, (n, 3) (m/s).
            omega: Angular velocity, body frame, (n, 3) (rad/s).
            v_cmd: Commanded velocity, world frame, (n, 3) (m/s).
            psi_dot_cmd: Commanded yaw rate (Z-Y-X Euler rate), (n,) (rad/s).

        Returns:
            The controls and the loop's diagnostics.
        """
        gn, g, T, m = self.gains, self.vehicle.g, self.rates.T_inner, self.vehicle.m
        e_v = v_cmd - v
        a_p = self._K_v * e_v + self._K_i * self._v_int
        a_z = np.minimum(np.maximum(a_p[:, 2], -gn.a_max_z), gn.a_max_z)
        a_xy_max = np.minimum((g + a_z) * self._tan_tilt_max, gn.a_max_xy)
        xy_scale = np.minimum(a_xy_max / np.maximum(np.hypot(a_p[:, 0], a_p[:, 1]), 1e-12), 1.0)
        a_cmd = a_p * xy_scale[:, None]
        a_cmd[:, 2] = a_z
        limited_xy = xy_scale < 1.0
        limited_z = a_z != a_p[:, 2]
        # Conditional integration (anti-windup): hold an axis' integral while its limit is active.
        e_v *= T
        if limited_xy.any():
            e_v[limited_xy, :2] = 0.0
        if limited_z.any():
            e_v[limited_z, 2] = 0.0
        self._v_int += e_v
        np.minimum(np.maximum(self._v_int, -self._v_int_max), self._v_int_max, out=self._v_int)

        f = m * a_cmd
        f[:, 2] += m * g
        b3 = f / np.sqrt((f * f).sum(axis=1))[:, None]

        psi = yaw_of(R)
        lead = _wrap(self._psi_ref + psi_dot_cmd * T - psi)
        np.add(
            psi, np.minimum(np.maximum(lead, -gn.psi_err_max), gn.psi_err_max), out=self._psi_ref
        )
        # b2 = b3 x heading, heading = [cos psi_ref, sin psi_ref, 0]
        cos_ref, sin_ref = np.cos(self._psi_ref), np.sin(self._psi_ref)
        R_d = np.empty_like(R)
        b2 = R_d[:, :, 1]
        b2[:, 0] = -b3[:, 2] * sin_ref
        b2[:, 1] = b3[:, 2] * cos_ref
        b2[:, 2] = b3[:, 0] * sin_ref - b3[:, 1] * cos_ref
        b2 /= np.sqrt((b2 * b2).sum(axis=1))[:, None]
        R_d[:, :, 0] = _cross(b2, b3)
        R_d[:, :, 2] = b3

        RdT_R = R_d.transpose(0, 2, 1) @ R
        e_R = 0.5 * (RdT_R[:, _VEE_ROW, _VEE_COL] - RdT_R[:, _VEE_COL, _VEE_ROW])
        omega_d = psi_dot_cmd[:, None] * R[:, 2, :] - self._K_R * e_R
        omega_d = np.minimum(np.maximum(omega_d, -self._omega_max), self._omega_max)
        torque = (omega_d - omega) @ self._JK_omega_T + _cross(omega, omega @ self._J_T)
        thrust = np.maximum((f * R[:, :, 2]).sum(axis=1), 0.0)
        allocation = self.allocator.allocate(thrust, torque)
        return LoopOutput(
            ctrl=allocation.ctrl,
            a_cmd=a_cmd,
            accel_limited=limited_xy | limited_z,
            allocation=allocation,
        )
