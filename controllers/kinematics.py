"""The paper's 6-DOF kinematic UAV model (Section II, eqs. 5-6, corrected as in docs/paper.md).

State per UAV, ENU world frame (z up), Z-Y-X Euler angles (R = Rz(psi) Ry(theta) Rx(phi))::

    X = [x, y, z, phi, theta, psi]        metres, radians

Input per UAV, FLU body frame::

    u = [U, V, W, P, Q, R]                body velocities [m/s] and body rates [rad/s]

Dynamics::

    [x' y' z']         = R(phi, theta, psi) [U V W]
    [phi' theta' psi'] = T(phi, theta)      [P Q R]

The right-hand side is written once, element-wise, and evaluated either with numpy
(vectorised over agents: arrays of shape (n, 6)) or with CasADi symbols (for the MPCs): the
caller passes the ``sin``/``cos`` of the backend.

Discretisation: the MPCs predict with one classical Runge-Kutta (RK4) step per control interval
T_c; the kinematic plant integrates with RK4 at T_c / 10 (``mjdmpc.sim.plant.KinematicPlant``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

NX = 6
"""State size per UAV."""
NU = 6
"""Input size per UAV."""

X, Y, Z, PHI, THETA, PSI = range(6)
"""Indices into the state."""
U, V, W, P, Q, R = range(6)
"""Indices into the input."""

STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi")
INPUT_NAMES = ("U", "V", "W", "P", "Q", "R")

COS_THETA_MIN = 1e-3
"""|cos(theta)| below this (theta within ~0.06 deg of +-90 deg) is treated as singular."""


class SingularPitchError(ValueError):
    """The Euler-rate map T(phi, theta) is singular: pitch is at (or near) +-90 deg."""


def rotation_entries(phi: Any, theta: Any, psi: Any, sin: Callable, cos: Callable) -> tuple:
    """The nine entries of R(phi, theta, psi), row-major (body FLU -> world ENU)."""
    sf, cf = sin(phi), cos(phi)
    st, ct = sin(theta), cos(theta)
    sp, cp = sin(psi), cos(psi)
    return (
        ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
        ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
        -st, sf * ct, cf * ct,
    )  # fmt: skip


def derivative_entries(state: tuple, u: tuple, sin: Callable, cos: Callable) -> tuple:
    """The six entries of dX/dt for state (x, y, z, phi, theta, psi) and input u.

    Works on numpy arrays (element-wise, any shape) and on CasADi scalars alike.
    """
    _, _, _, phi, theta, psi = state
    uu, vv, ww, pp, qq, rr = u
    r = rotation_entries(phi, theta, psi, sin, cos)
    sf, cf = sin(phi), cos(phi)
    ct = cos(theta)
    tt = sin(theta) / ct
    return (
        r[0] * uu + r[1] * vv + r[2] * ww,
        r[3] * uu + r[4] * vv + r[5] * ww,
        r[6] * uu + r[7] * vv + r[8] * ww,
        pp + sf * tt * qq + cf * tt * rr,
        cf * qq - sf * rr,
        (sf * qq + cf * rr) / ct,
    )


def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """R(phi, theta, psi) as a (..., 3, 3) numpy array (body FLU -> world ENU)."""
    e = rotation_entries(np.asarray(phi), np.asarray(theta), np.asarray(psi), np.sin, np.cos)
    return np.stack(np.broadcast_arrays(*e), axis=-1).reshape(np.shape(e[0]) + (3, 3))


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """T(phi, theta) as a (3, 3) numpy array: body rates [P Q R] -> Euler rates."""
    check_pitch(np.asarray(theta))
    sf, cf = np.sin(phi), np.cos(phi)
    tt, ct = np.tan(theta), np.cos(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def check_pitch(theta: np.ndarray) -> None:
    """Raises SingularPitchError where |cos(theta)| < COS_THETA_MIN."""
    bad = np.abs(np.cos(theta)) < COS_THETA_MIN
    if np.any(bad):
        worst = float(np.ravel(theta)[np.argmax(np.ravel(bad))])
        raise SingularPitchError(
            f"pitch theta = {worst!r} rad ({np.degrees(worst):.3f} deg) is at the Euler "
            "singularity (+-90 deg): T(phi, theta) is undefined there"
        )


def derivative(state: np.ndarray, u: np.ndarray) -> np.ndarray:
    """dX/dt for (n, 6) states and (n, 6) inputs (numpy).

    Raises:
        SingularPitchError: if some agent's pitch is at +-90 deg.
    """
    state = np.asarray(state, dtype=float)
    u = np.asarray(u, dtype=float)
    check_pitch(state[..., THETA])
    d = derivative_entries(
        tuple(np.moveaxis(state, -1, 0)), tuple(np.moveaxis(u, -1, 0)), np.sin, np.cos
    )
    return np.stack(d, axis=-1)


def rk4_step(state: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
    """One RK4 step of length h [s] for (n, 6) states under the held (n, 6) input."""
    k1 = derivative(state, u)
    k2 = derivative(state + 0.5 * h * k1, u)
    k3 = derivative(state + 0.5 * h * k2, u)
    k4 = derivative(state + h * k3, u)
    return state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def casadi_rk4(state: Any, u: Any, h: float) -> Any:
    """One RK4 step of length h for a CasADi (6,) state and (6,) input (symbolic)."""
    import casadi as ca

    def f(x: Any) -> Any:
        d = derivative_entries(
            tuple(x[i] for i in range(NX)), tuple(u[i] for i in range(NU)), ca.sin, ca.cos
        )
        return ca.vertcat(*d)

    k1 = f(state)
    k2 = f(state + 0.5 * h * k1)
    k3 = f(state + 0.5 * h * k2)
    k4 = f(state + h * k3)
    return state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
