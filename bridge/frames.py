"""Frame conversions between the testbed (ENU world, FLU body) and MAVLink (NED world, FRD body).

Conventions:
    * World: ENU is x east, y north, z up; NED is x north, y east, z down.
    * Body: FLU is x forward, y left, z up; FRD is x forward, y right, z down.
    * Attitude: Z-Y-X Euler angles ``(phi, theta, psi)`` (roll, pitch, yaw) in radians with
      ``R = Rz(psi) @ Ry(theta) @ Rx(phi)`` mapping body vectors to world vectors. In ENU/FLU the
      yaw is counter-clockwise from east; in NED/FRD it is clockwise from north.

Both frame changes are fixed, symmetric, self-inverse permutation matrices (``M = M.T = M^-1``),
so ``R_NED_FRD = M @ R_ENU_FLU @ M_b``. For angles this works out to
``(phi, -theta, pi/2 - psi)``; :func:`attitude_enu_to_ned` goes through the matrices and the tests
check it against that closed form.

Every function accepts arrays with any leading shape: vectors are ``(..., 3)``, rotation matrices
``(..., 3, 3)``, angles ``(...)``. All values are SI (m, m/s, rad, rad/s).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ENU_TO_NED",
    "FLU_TO_FRD",
    "attitude_enu_to_ned",
    "attitude_ned_to_enu",
    "body_to_world",
    "enu_to_ned",
    "euler_from_rotation",
    "flu_to_frd",
    "frd_to_flu",
    "geodetic_to_ecef",
    "geodetic_to_enu",
    "ned_to_enu",
    "rotation_from_euler",
    "wrap_angle",
    "yaw_enu_to_ned",
    "yaw_ned_to_enu",
    "yaw_rate_enu_to_ned",
    "yaw_rate_from_body_rates",
    "yaw_rate_ned_to_enu",
]

FloatArray = NDArray[np.float64]


def _constant(matrix: list[list[float]]) -> FloatArray:
    array = np.array(matrix, dtype=float)
    array.setflags(write=False)
    return array


ENU_TO_NED: FloatArray = _constant([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""(3, 3) matrix M taking ENU world vectors to NED (and back: M is its own inverse)."""

FLU_TO_FRD: FloatArray = _constant([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
"""(3, 3) matrix M_b taking FLU body vectors to FRD (and back: M_b is its own inverse)."""


def _vectors(v: ArrayLike, name: str) -> FloatArray:
    array = np.asarray(v, dtype=float)
    if array.ndim == 0 or array.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got shape {array.shape}")
    return array


def _matrices(r: ArrayLike, name: str) -> FloatArray:
    array = np.asarray(r, dtype=float)
    if array.ndim < 2 or array.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3), got shape {array.shape}")
    return array


def enu_to_ned(v: ArrayLike) -> FloatArray:
    """World vectors ENU -> NED: ``[e, n, u] -> [n, e, -u]``.

    Args:
        v: (..., 3) vectors in ENU (any unit).

    Returns:
        (..., 3) the same vectors in NED.
    """
    return _vectors(v, "v") @ ENU_TO_NED.T


def ned_to_enu(v: ArrayLike) -> FloatArray:
    """World vectors NED -> ENU: ``[n, e, d] -> [e, n, -d]``.

    Args:
        v: (..., 3) vectors in NED (any unit).

    Returns:
        (..., 3) the same vectors in ENU.
    """
    return _vectors(v, "v") @ ENU_TO_NED.T


def flu_to_frd(v: ArrayLike) -> FloatArray:
    """Body vectors FLU -> FRD: ``[f, l, u] -> [f, -l, -u]``.

    Args:
        v: (..., 3) vectors in the FLU body frame (any unit).

    Returns:
        (..., 3) the same vectors in FRD.
    """
    return _vectors(v, "v") @ FLU_TO_FRD.T


def frd_to_flu(v: ArrayLike) -> FloatArray:
    """Body vectors FRD -> FLU: ``[f, r, d] -> [f, -r, -d]``.

    Args:
        v: (..., 3) vectors in the FRD body frame (any unit).

    Returns:
        (..., 3) the same vectors in FLU.
    """
    return _vectors(v, "v") @ FLU_TO_FRD.T


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles to ``[-pi, pi)``.

    Args:
        angle: (...) angles, rad.

    Returns:
        (...) the wrapped angles, rad.
    """
    return np.mod(np.asarray(angle, dtype=float) + np.pi, 2.0 * np.pi) - np.pi


def yaw_enu_to_ned(psi_enu: ArrayLike) -> FloatArray:
    """Yaw ENU (counter-clockwise from east) -> NED (clockwise from north): ``pi/2 - psi``.

    Args:
        psi_enu: (...) ENU yaw, rad.

    Returns:
        (...) NED yaw wrapped to ``[-pi, pi)``, rad.
    """
    return wrap_angle(np.pi / 2.0 - np.asarray(psi_enu, dtype=float))


def yaw_ned_to_enu(psi_ned: ArrayLike) -> FloatArray:
    """Yaw NED (clockwise from north) -> ENU (counter-clockwise from east): ``pi/2 - psi``.

    Args:
        psi_ned: (...) NED yaw, rad.

    Returns:
        (...) ENU yaw wrapped to ``[-pi, pi)``, rad.
    """
    return wrap_angle(np.pi / 2.0 - np.asarray(psi_ned, dtype=float))


def yaw_rate_enu_to_ned(psi_dot_enu: ArrayLike) -> FloatArray:
    """Yaw rate ENU -> NED; the yaw axes point opposite ways (up vs down), so it changes sign.

    Args:
        psi_dot_enu: (...) ENU yaw rate (counter-clockwise seen from above), rad/s.

    Returns:
        (...) NED yaw rate (clockwise seen from above), rad/s.
    """
    return -np.asarray(psi_dot_enu, dtype=float)


def yaw_rate_ned_to_enu(psi_dot_ned: ArrayLike) -> FloatArray:
    """Yaw rate NED -> ENU (a sign change, see :func:`yaw_rate_enu_to_ned`).

    Args:
        psi_dot_ned: (...) NED yaw rate, rad/s.

    Returns:
        (...) ENU yaw rate, rad/s.
    """
    return -np.asarray(psi_dot_ned, dtype=float)


def rotation_from_euler(euler: ArrayLike) -> FloatArray:
    """Rotation matrix ``R = Rz(psi) @ Ry(theta) @ Rx(phi)`` (body -> world).

    The same formula serves ENU/FLU and NED/FRD angles; the result maps body vectors to world
    vectors of the matching pair.

    Args:
        euler: (..., 3) Euler angles ``(phi, theta, psi)``, rad.

    Returns:
        (..., 3, 3) rotation matrices.
    """
    angles = _vectors(euler, "euler")
    sp, st, ss = np.sin(angles[..., 0]), np.sin(angles[..., 1]), np.sin(angles[..., 2])
    cp, ct, cs = np.cos(angles[..., 0]), np.cos(angles[..., 1]), np.cos(angles[..., 2])
    r = np.empty(angles.shape[:-1] + (3, 3))
    r[..., 0, 0] = ct * cs
    r[..., 0, 1] = sp * st * cs - cp * ss
    r[..., 0, 2] = cp * st * cs + sp * ss
    r[..., 1, 0] = ct * ss
    r[..., 1, 1] = sp * st * ss + cp * cs
    r[..., 1, 2] = cp * st * ss - sp * cs
    r[..., 2, 0] = -st
    r[..., 2, 1] = sp * ct
    r[..., 2, 2] = cp * ct
    return r


def euler_from_rotation(r: ArrayLike) -> FloatArray:
    """Z-Y-X Euler angles of rotation matrices (inverse of :func:`rotation_from_euler`).

    Singular at ``|theta| = pi/2`` (gimbal lock), where only ``psi - phi`` (or ``psi + phi``) is
    defined; there the split between roll and yaw is arbitrary.

    Args:
        r: (..., 3, 3) rotation matrices (body -> world).

    Returns:
        (..., 3) ``(phi, theta, psi)`` with ``phi, psi`` in ``[-pi, pi]`` and ``theta`` in
        ``[-pi/2, pi/2]``, rad.
    """
    m = _matrices(r, "r")
    phi = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    theta = np.arctan2(-m[..., 2, 0], np.hypot(m[..., 0, 0], m[..., 1, 0]))
    psi = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    return np.stack([phi, theta, psi], axis=-1)


def attitude_enu_to_ned(euler_enu_flu: ArrayLike) -> FloatArray:
    """Attitude of the FLU body in ENU -> attitude of the FRD body in NED.

    Computed as ``R_NED_FRD = M @ R_ENU_FLU @ M_b`` followed by Z-Y-X extraction; equal to
    ``(phi, -theta, pi/2 - psi)`` away from gimbal lock.

    Args:
        euler_enu_flu: (..., 3) ``(phi, theta, psi)`` ENU/FLU, rad.

    Returns:
        (..., 3) ``(phi, theta, psi)`` NED/FRD, rad.
    """
    return euler_from_rotation(ENU_TO_NED @ rotation_from_euler(euler_enu_flu) @ FLU_TO_FRD)


def attitude_ned_to_enu(euler_ned_frd: ArrayLike) -> FloatArray:
    """Attitude of the FRD body in NED -> attitude of the FLU body in ENU.

    Args:
        euler_ned_frd: (..., 3) ``(phi, theta, psi)`` NED/FRD, rad.

    Returns:
        (..., 3) ``(phi, theta, psi)`` ENU/FLU, rad.
    """
    return euler_from_rotation(ENU_TO_NED @ rotation_from_euler(euler_ned_frd) @ FLU_TO_FRD)


def body_to_world(euler: ArrayLike, v_body: ArrayLike) -> FloatArray:
    """Rotate body vectors into the world frame: ``R(phi, theta, psi) @ v``.

    Args:
        euler: (..., 3) attitude ``(phi, theta, psi)``, rad (ENU/FLU or NED/FRD).
        v_body: (..., 3) body vectors in the matching body frame; broadcast against ``euler``.

    Returns:
        (..., 3) world vectors in the matching world frame.
    """
    return np.einsum("...ij,...j->...i", rotation_from_euler(euler), _vectors(v_body, "v_body"))


def yaw_rate_from_body_rates(euler: ArrayLike, body_rates: ArrayLike) -> FloatArray:
    """Euler yaw rate from body angular rates: ``psi_dot = (sin(phi) q + cos(phi) r) / cos(theta)``.

    Holds in either frame pair as long as angles and rates share it. Singular at
    ``|theta| = pi/2``.

    Args:
        euler: (..., 3) attitude ``(phi, theta, psi)``, rad.
        body_rates: (..., 3) body rates ``(p, q, r)``, rad/s, in the matching body frame.

    Returns:
        (...) yaw rate, rad/s.
    """
    angles = _vectors(euler, "euler")
    rates = _vectors(body_rates, "body_rates")
    phi, theta = angles[..., 0], angles[..., 1]
    return (np.sin(phi) * rates[..., 1] + np.cos(phi) * rates[..., 2]) / np.cos(theta)


WGS84_A = 6378137.0
"""WGS-84 semi-major axis, m."""

WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""

_WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> FloatArray:
    """WGS-84 geodetic coordinates -> Earth-centred, Earth-fixed position.

    Args:
        lat_deg: (...) latitude, degrees north.
        lon_deg: (...) longitude, degrees east.
        alt_m: (...) height above the ellipsoid, m (an AMSL altitude works the same for points
            a few km apart: the geoid offset cancels).

    Returns:
        (..., 3) ECEF position, m.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    alt = np.asarray(alt_m, dtype=float)
    n = WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(lat) ** 2)
    return np.stack(
        [
            (n + alt) * np.cos(lat) * np.cos(lon),
            (n + alt) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - _WGS84_E2) + alt) * np.sin(lat),
        ],
        axis=-1,
    )


def geodetic_to_enu(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    ref: tuple[float, float, float],
) -> FloatArray:
    """Geodetic points -> ENU in the tangent frame at ``ref`` (exact, through ECEF).

    Args:
        lat_deg, lon_deg, alt_m: (...) the points, degrees and m.
        ref: ``(lat_deg, lon_deg, alt_m)`` of the tangent frame's origin.

    Returns:
        (..., 3) ENU position relative to ``ref``, m.
    """
    ref_lat, ref_lon, ref_alt = (float(v) for v in ref)
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - geodetic_to_ecef(ref_lat, ref_lon, ref_alt)
    sl, cl = np.sin(np.radians(ref_lat)), np.cos(np.radians(ref_lat))
    so, co = np.sin(np.radians(ref_lon)), np.cos(np.radians(ref_lon))
    ecef_to_enu = np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])
    return d @ ecef_to_enu.T
