"""Which neighbours can matter to an agent: a pruning radius and a spatial grid.

An agent's collision term looks N_D steps ahead. Two UAVs each move at most sqrt(3) v_max per
second (the box bound |U|, |V|, |W| <= v_max in the body frame, whatever the attitude), so two
whose predicted first positions are farther apart than

    R = D_eff + right_hand + 2 sqrt(3) v_max N_D T_c          (+ 2 sqrt(3) v_max T_c, since
                                                               the first positions are 1 step
                                                               ahead of the states)

cannot come within D_eff (seen through the right-hand shift) at any step of the look-ahead:
their collision terms are exactly zero and leaving them out changes nothing. A uniform grid of
cells of side R finds the candidates in O(n) instead of comparing all pairs.

Within one solve the move is also confined to its box (|u - u_prev| <= du_max): two moves of
the box differ by at most 2 du_max per component, so over t = H T_c the predicted path can
move by at most about 2 sqrt(3) (dv t + F v_max domega t^2): the velocity, then the attitude
turning it, where F = ||T(phi, theta)||_F = sqrt(2 + tan^2 theta + 1 / cos^2 theta) is the
Euler-rate map's gain (sqrt(3) when level), taken at the largest pitch the horizon can reach.
:func:`move_box_reach` is twice that; a neighbour farther than D_eff plus it from the path at
every step of the look-ahead cannot enter the solve's collision term (used to keep the
reference problem small in large teams). Near theta = +-90 deg F is unbounded and the reach
is infinite: such an agent keeps every neighbour.
"""

from __future__ import annotations

import math

import numpy as np

from controllers.parameters import MPCParameters, VehicleLimits


def pruning_radius(params: MPCParameters, limits: VehicleLimits) -> float:
    """R [m] between two agents' first predicted positions beyond which neither matters."""
    reach = 2.0 * math.sqrt(3.0) * limits.v_max * params.T_c * (params.N_D + 1)
    return params.D_eff + params.right_hand + reach


REACH_SAFETY = 2.0
"""Factor on the estimated path movement within the move box (tests check the estimate)."""
REACH_MAX_PITCH = 1.5
"""Pitch [rad] beyond which the reach is infinite (T(phi, theta) is singular at pi/2)."""


def _euler_rate_gain(theta: float) -> float:
    """||T(phi, theta)||_F, the same for every roll."""
    return math.sqrt(2.0 + math.tan(theta) ** 2 + 1.0 / math.cos(theta) ** 2)


def move_box_reach(params: MPCParameters, limits: VehicleLimits, theta: float = 0.0) -> float:
    """How far [m] any move of the box can move the predicted path of an agent at pitch
    ``theta`` (REACH_SAFETY times the estimate above; inf near theta = +-90 deg)."""
    du = limits.du_max(params.T_c)
    t = params.horizon * params.T_c
    dv, dw = float(du[0]), float(du[3])
    pitch = abs(theta)
    for _ in range(2):  # the largest pitch reachable over the horizon, refined once
        gain = _euler_rate_gain(min(pitch, REACH_MAX_PITCH))
        pitch = abs(theta) + gain * limits.omega_max * t
    if pitch >= REACH_MAX_PITCH:
        return math.inf
    estimate = 2.0 * math.sqrt(3.0) * (dv * t + _euler_rate_gain(pitch) * limits.v_max * dw * t * t)
    return REACH_SAFETY * estimate


def reachable(path: np.ndarray, others: np.ndarray, distance: float) -> np.ndarray:
    """(k,) True for the neighbours that come within ``distance`` of the (>= N_D, 3) path at
    some step; ``others`` is (k, N_D, 3)."""
    nd = others.shape[1]
    return (np.linalg.norm(others - path[None, :nd], axis=-1) < distance).any(axis=1)


def neighbours_within(points: np.ndarray, radius: float) -> list[np.ndarray]:
    """For each of the (n, 3) points, the sorted indices of the others within ``radius``.

    Uses a uniform grid of cells of side ``radius``: a point's candidates are the points of
    the 27 cells around its own, and the distances are computed one cell at a time.
    """
    points = np.asarray(points, dtype=float)
    n = len(points)
    out: list[np.ndarray] = [np.zeros(0, dtype=int)] * n
    if n == 0:
        return out
    cells = np.floor(points / radius).astype(np.int64)
    occupied, cell_of = np.unique(cells, axis=0, return_inverse=True)
    cell_of = cell_of.ravel()
    order = np.argsort(cell_of, kind="stable")
    members = np.split(order, np.cumsum(np.bincount(cell_of, minlength=len(occupied)))[:-1])
    index = {tuple(c): k for k, c in enumerate(occupied.tolist())}
    offsets = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
    for k, (cx, cy, cz) in enumerate(occupied.tolist()):
        around = [index.get((cx + dx, cy + dy, cz + dz)) for dx, dy, dz in offsets]
        cand = np.sort(np.concatenate([members[j] for j in around if j is not None]))
        own = members[k]
        d2 = ((points[own, None, :] - points[None, cand, :]) ** 2).sum(axis=-1)
        close = (d2 <= radius * radius) & (own[:, None] != cand[None, :])
        for row, i in enumerate(own):
            out[i] = cand[close[row]]
    return out
