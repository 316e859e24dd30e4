"""Control allocation: collective thrust along body z and body torques to actuator controls.

The mapping is the pseudo-inverse of the rows (Fz, tau_x, tau_y, tau_z) of the vehicle's wrench
matrix (minimum-norm controls). When the demand does not fit the control ranges, the saturation
strategy keeps attitude authority first:

1. roll and pitch torques, scaled down only as far as needed (the thrust may move freely);
2. yaw torque, scaled down as far as needed on top of the roll/pitch torques kept;
3. collective thrust, set as near the demand as the remaining room allows.

So collective thrust is given up first, then yaw torque, and roll/pitch torque last. Each stage
is a closed-form one-parameter problem (below), vectorised over vehicles.

For the controls ``u = base + T a + s d`` (``a``: controls per newton of thrust, ``d``: a torque
direction, ``s``: its scale), an actuator i with ``a_i != 0`` bounds the thrust to
``alpha_i - beta_i <= T <= gamma_i - beta_i`` with ``alpha_i, gamma_i`` its control limits over
``a_i`` (swapped when ``a_i < 0``) and ``beta_i = (base_i + s d_i) / a_i``. Some thrust fits all
of them iff ``gamma_j - alpha_i >= beta_j - beta_i`` for every pair (i, j): linear in s, so the
largest feasible s is a minimum of ratios. Actuators with ``a_i = 0`` bound s directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.vehicle.model import ALLOCATED_ROWS, VehicleModel

_EPS = 1e-12


@dataclass(frozen=True)
class AllocationResult:
    """Controls for n vehicles and what they achieve."""

    ctrl: np.ndarray
    """Actuator controls within the ranges, (n, n_act)."""
    thrust: np.ndarray
    """Achieved collective thrust along body z, (n,) (N)."""
    torque: np.ndarray
    """Achieved torque about the centre of mass, body frame, (n, 3) (N m)."""
    s_rp: np.ndarray
    """Scale applied to the roll/pitch torque demand, (n,), 1 when met."""
    s_yaw: np.ndarray
    """Scale applied to the yaw torque demand, (n,), 1 when met."""
    saturated: np.ndarray
    """Whether the demand had to be changed to fit the control ranges, (n,) bool."""


class ControlAllocator:
    """Allocates thrust and torques to the actuators of one vehicle type, for n vehicles."""

    def __init__(self, vehicle: VehicleModel) -> None:
        """Build the allocation once from the vehicle's wrench matrix and control ranges.

        Args:
            vehicle: The vehicle model.
        """
        self._M = vehicle.B[list(ALLOCATED_ROWS)]
        A = np.linalg.pinv(self._M)
        self._a = A[:, 0]
        self._A_rp_T = A[:, 1:3].T.copy()
        self._a_yaw = A[:, 3]
        self._lo = vehicle.ctrl_min
        self._hi = vehicle.ctrl_max
        carries = np.abs(self._a) > _EPS * np.abs(self._a).max()
        self._c = np.flatnonzero(carries)
        self._idle = np.flatnonzero(~carries)
        a_c = self._a[self._c]
        lo_c, hi_c = self._lo[self._c], self._hi[self._c]
        self._a_c = a_c
        self._alpha = np.where(a_c > 0.0, lo_c, hi_c) / a_c
        self._gamma = np.where(a_c > 0.0, hi_c, lo_c) / a_c
        # room[i, j] = gamma_j - alpha_i without any base controls
        self._room = self._gamma[None, :] - self._alpha[:, None]

    def direct_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """What a compiled direct allocation (``mjdmpc.sim.compiled_loops``) reads: ``A_rp^T``
        (2, k), the right-hand side of :meth:`allocate`'s product, and rows ``a``, ``a_yaw``
        and the control ranges, (4, k); do not modify."""
        return self._A_rp_T, np.stack([self._a, self._a_yaw, self._lo, self._hi])

    def thrust_range(self, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Collective thrusts T for which ``base + T a`` is within the ranges.

        Args:
            base: Controls already committed, (n, n_act).

        Returns:
            ``(T_lo, T_hi)``, each (n,) (N); empty where ``T_lo > T_hi``.
        """
        beta = base[:, self._c] / self._a_c
        return (self._alpha - beta).max(axis=1), (self._gamma - beta).min(axis=1)

    def max_scale(self, base: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Largest s in [0, 1] such that ``base + T a + s d`` is within the ranges for some T.

        Assumes s = 0 is feasible.

        Args:
            base: Controls already committed, (n, n_act).
            d: Control direction to scale, (n, n_act).

        Returns:
            s, (n,).
        """
        n = base.shape[0]
        beta_base = base[:, self._c] / self._a_c
        beta = d[:, self._c] / self._a_c
        slope = beta[:, None, :] - beta[:, :, None]
        room = self._room - (beta_base[:, None, :] - beta_base[:, :, None])
        ratio = np.divide(room, slope, out=np.full_like(room, np.inf), where=slope > _EPS)
        s = np.minimum(ratio.reshape(n, -1).min(axis=1), 1.0)
        if self._idle.size:
            d_i, b_i = d[:, self._idle], base[:, self._idle]
            limit = np.where(d_i > 0.0, self._hi[self._idle] - b_i, self._lo[self._idle] - b_i)
            bound = np.divide(limit, d_i, out=np.full_like(d_i, np.inf), where=np.abs(d_i) > _EPS)
            s = np.minimum(s, bound.min(axis=1))
        return np.maximum(s, 0.0)

    def allocate(self, thrust: np.ndarray, torque: np.ndarray) -> AllocationResult:
        """Controls that meet the demand, or the prioritised part of it that fits.

        Args:
            thrust: Demanded collective thrust along body z, (n,) (N).
            torque: Demanded torque about the centre of mass, body frame, (n, 3) (N m).

        Returns:
            The controls and what they achieve.
        """
        u_rp = torque[:, :2] @ self._A_rp_T
        u_yaw = torque[:, 2:3] * self._a_yaw
        ctrl = thrust[:, None] * self._a + u_rp + u_yaw
        if np.all((ctrl >= self._lo) & (ctrl <= self._hi)):
            ones = np.ones_like(thrust)
            return AllocationResult(
                ctrl=ctrl,
                thrust=thrust,
                torque=torque,
                s_rp=ones,
                s_yaw=ones,
                saturated=np.zeros(thrust.shape, dtype=bool),
            )
        s_rp = self.max_scale(np.zeros_like(u_rp), u_rp)
        base = s_rp[:, None] * u_rp
        s_yaw = self.max_scale(base, u_yaw)
        base += s_yaw[:, None] * u_yaw
        T_lo, T_hi = self.thrust_range(base)
        T = np.minimum(np.maximum(thrust, T_lo), T_hi)
        ctrl = np.minimum(np.maximum(base + T[:, None] * self._a, self._lo), self._hi)
        achieved = ctrl @ self._M.T
        thrust_cut = np.abs(T - thrust) > 1e-9 * (1.0 + np.abs(thrust))
        return AllocationResult(
            ctrl=ctrl,
            thrust=achieved[:, 0],
            torque=achieved[:, 1:],
            s_rp=s_rp,
            s_yaw=s_yaw,
            saturated=(s_rp < 1.0) | (s_yaw < 1.0) | thrust_cut,
        )
