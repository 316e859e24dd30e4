"""The pieces every MPC here is made of, written once in CasADi.

Per agent, the decision variables are the N_c moves ``u_0 .. u_{N_c-1}`` (6 each); move j is
applied at prediction step j and the last move is held to the end of the horizon (Table I:
N_c = 1, one move held over N_p steps). Prediction: one RK4 step per control interval T_c of the
kinematic model (``controllers.kinematics``).
"""

from __future__ import annotations

import functools
from typing import Any

import casadi as ca
import numpy as np

from controllers import kinematics
from controllers.mpc import safe_parameters
from controllers.parameters import MPCParameters, VehicleLimits

DISTANCE_EPS = 1e-9
"""Added under the square root of distances so their gradient exists at zero [m^2]."""


def move_at(moves: list[Any], k: int) -> Any:
    """The move applied at prediction step k (0-based): the last one is held."""
    return moves[min(k, len(moves) - 1)]


def predict(x0: Any, moves: list[Any], params: MPCParameters) -> list[Any]:
    """Predicted states X_1 .. X_H (CasADi (6,) each), H = max(N_p, N_D), under the moves."""
    states = []
    x = x0
    for k in range(params.horizon):
        x = kinematics.casadi_rk4(x, move_at(moves, k), params.T_c)
        states.append(x)
    return states


@functools.lru_cache(maxsize=32)
def _prediction_function(params: MPCParameters, n: int) -> ca.Function:
    x0 = ca.SX.sym("x0", kinematics.NX)
    w = ca.SX.sym("u", kinematics.NU, params.N_c)
    states = predict(x0, [w[:, j] for j in range(params.N_c)], params)
    pos = ca.vertcat(*[s[0:3] for s in states])
    return ca.Function("predict_positions", [x0, ca.vec(w)], [pos]).map(n)


def predict_positions(x0: np.ndarray, moves: np.ndarray, params: MPCParameters) -> np.ndarray:
    """Numeric evaluation of :func:`predict` for many agents at once (the same expressions,
    one call for all agents).

    Args:
        x0: (n, 6) current states.
        moves: (n, N_c, 6) moves.

    Returns:
        (n, H, 3) predicted positions, H = max(N_p, N_D).
    """
    x0 = np.asarray(x0, dtype=float)
    n = x0.shape[0]
    w = np.asarray(moves, dtype=float).reshape(n, -1)
    out = _prediction_function(params, n)(x0.T, w.T).full()
    return out.T.reshape(n, params.horizon, 3)


def tracking_residual(states: list[Any], goal: Any, params: MPCParameters) -> Any:
    """r_T with ||r_T||^2 = sum_{k <= N_p} w_x (x_k - x_d)^2 + w_y (..)^2 + w_z (..)^2 (eq. 12)."""
    sw = np.sqrt(params.tracking_weights)
    return ca.vertcat(*[sw * (x[0:3] - goal) for x in states[: params.N_p]])


def smoothness_residual(moves: list[Any], u_prev: Any, params: MPCParameters) -> Any:
    """r_u with ||r_u||^2 = w_u sum_j ||u_j - u_{j-1}||^2, u_{-1} the previous applied input."""
    last = [u_prev] + moves[:-1]
    return ca.vertcat(*[np.sqrt(params.w_u) * (u - v) for u, v in zip(moves, last, strict=True)])


def attitude_residual(states: list[Any], w_att: float, params: MPCParameters) -> Any:
    """r_A with ||r_A||^2 = w_att sum_{k <= N_p} (phi_k^2 + theta_k^2): levels the UAV."""
    return ca.vertcat(*[np.sqrt(w_att) * x[3:5] for x in states[: params.N_p]])


def pitch_guard_residual(states: list[Any], theta_max: float, w_theta: float) -> Any:
    """r_G with ||r_G||^2 = w_theta sum_{k <= H} max(0, |theta_k| - theta_max)^2: keeps the
    predicted pitch off the Euler singularity (zero, and zero gradient, below theta_max)."""
    sw = np.sqrt(w_theta)
    return ca.vertcat(*[sw * ca.fmax(0.0, ca.fabs(x[4]) - theta_max) for x in states])


def rate_residual(moves: list[Any], w_omega: float, sqrt_w_R: Any) -> Any:
    """r_W with ||r_W||^2 = sum_j w_omega (P_j^2 + Q_j^2) + w_R R_j^2: stops the body rates
    (``sqrt_w_R`` may be a CasADi parameter: the yaw weight is the agent's own, per step)."""
    sw = np.sqrt(w_omega)
    return ca.vertcat(*[ca.vertcat(sw * u[3], sw * u[4], sqrt_w_R * u[5]) for u in moves])


CLOSING_SPEED = 0.1
"""A pair closes in (or opens) when its predicted distance changes faster than this over the
look-ahead [m/s]; slower (parallel paths, a plant's noise), it holds its distance."""


def distance_change(own: np.ndarray, others: np.ndarray, params: MPCParameters) -> np.ndarray:
    """(k,) how each neighbour's shared (>= N_D, 3) prediction moves relative to the agent's
    own (>= N_D, 3), or (k, >= N_D, 3) pair by pair, over the look-ahead: -1 closing in,
    0 holding its distance, +1 opening (symmetric in the pair: both agents compute the
    same)."""
    nd = params.N_D
    if not len(others):
        return np.zeros(0, dtype=int)
    own, others = np.asarray(own), np.asarray(others)
    own = own[None, [0, nd - 1]] if own.ndim == 2 else own[:, [0, nd - 1]]
    rel = own - others[:, [0, nd - 1]]
    d = np.sqrt(np.einsum("mkc,mkc->mk", rel, rel))
    band = CLOSING_SPEED * (nd - 1) * params.T_c
    change = d[:, 1] - d[:, 0]
    return np.where(change < -band, -1, np.where(change > band, 1, 0))


def closing(own: np.ndarray, others: np.ndarray, params: MPCParameters) -> np.ndarray:
    """(k,) whether each neighbour closes in (:func:`distance_change` is -1)."""
    return distance_change(own, others, params) < 0


def separation_planes(own: np.ndarray, others: np.ndarray, params: MPCParameters) -> np.ndarray:
    """The half-planes an agent keeps to against its neighbours (buffered Voronoi cells).

    For a neighbour j and look-ahead step k, the plane halves the segment between the agent's
    own shared prediction X_i,k and j's X_j,k, pushed back by D_s / 2 (D_s = D + D_sep_margin,
    ``safe_parameters.separation_distance``): n'X >= n'(X_i,k + X_j,k) / 2 + D_s / 2 with n
    the unit vector from X_j,k to X_i,k. Agent j builds the same plane from the same two
    messages with -n, so two plans that both keep to their planes are at least D_s apart at
    every look-ahead step. The right-hand rule
    tilts n, antisymmetrically in i and j, by right_hand (left_j - left_i) / 2 (the left of
    each agent's own predicted motion, so both compute it alike), and only for a pair whose
    predictions close in over the look-ahead: paths that do not converge keep the plain plane.

    Args:
        own: (>= N_D, 3) the agent's own last shared positions.
        others: (k, >= N_D, 3) its neighbours' (unshifted).

    Returns:
        (k, N_D, 4): n (3) and b per neighbour and step; the constraint is n'X_k >= b.
    """
    nd = params.N_D
    others = np.asarray(others, dtype=float)[:, :nd]
    own = np.asarray(own, dtype=float)[:nd]
    closes = closing(own, others, params)
    return pair_planes(np.broadcast_to(own, others.shape), others, closes, params)


def pair_planes(
    own: np.ndarray, others: np.ndarray, closes: np.ndarray, params: MPCParameters
) -> np.ndarray:
    """:func:`separation_planes` for M pairs at once: (M, N_D, 3) own and other positions and
    (M,) whether each pair closes in; returns (M, N_D, 4)."""
    rel = own - others
    if params.right_hand > 0.0 and len(others):
        left_i = left_unit(own[:, 0], own[:, -1])
        left_j = left_unit(others[:, 0], others[:, -1])
        bias = 0.5 * params.right_hand * (left_j - left_i) * closes[:, None]
        rel = rel + bias[:, None, :]
    norm = np.linalg.norm(rel, axis=-1, keepdims=True)
    n = np.where(norm > 1e-9, rel / np.maximum(norm, 1e-9), [0.0, 0.0, 1.0])
    mid = 0.5 * (own + others)
    b = np.sum(n * mid, axis=-1) + 0.5 * safe_parameters.separation_distance(params)
    return np.concatenate([n, b[..., None]], axis=-1)


def half_plane_constraints(positions: list[Any], planes: Any, active: Any, n_d: int) -> Any:
    """c with c >= 0: active_j (n_jk' X_k - b_jk) for every neighbour j and step k <= N_D.

    Args:
        positions: the agent's predicted positions (CasADi (3,) each), at least N_D of them.
        planes: CasADi (K, 4 N_D) matrix: row j holds [n (3), b] for steps 1..N_D.
        active: CasADi (K,) 0/1 flags for the neighbour slots in use.
    """
    terms = []
    for j in range(planes.shape[0]):
        for k in range(n_d):
            row = planes[j, 4 * k : 4 * k + 4].T
            terms.append(active[j] * (ca.dot(row[0:3], positions[k][0:3]) - row[3]))
    return ca.vertcat(*terms)


def safe_distance(a: Any, b: Any) -> Any:
    """||a - b|| with a gradient defined at a = b."""
    return ca.sqrt(ca.sumsqr(a - b) + DISTANCE_EPS)


def collision_residual(
    positions: list[Any], others: Any, active: Any, params: MPCParameters
) -> Any:
    """r_D with ||r_D||^2 = G_D = sum_j sum_{k <= N_D} w_ij (||X_i,k - X_j,k^P|| - D_eff)^2
    over the pairs closer than D_eff (eq. 23 with its "- D" restored).

    Args:
        positions: the agent's predicted positions (CasADi (3,) each), at least N_D of them.
        others: CasADi (K, 3 N_D) matrix: row j holds neighbour j's shared positions at steps
            1..N_D, already shifted by the right-hand rule.
        active: CasADi (K,) 0/1 flags for the neighbour slots in use.
    """
    terms = []
    for j in range(others.shape[0]):
        for k in range(params.N_D):
            d = safe_distance(positions[k][0:3], others[j, 3 * k : 3 * k + 3].T)
            terms.append(active[j] * np.sqrt(params.w_ij) * ca.fmax(0, params.D_eff - d))
    return ca.vertcat(*terms)


def move_bounds(
    u_prev: np.ndarray, params: MPCParameters, limits: VehicleLimits
) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds on the N_c moves of one agent, as flat (6 N_c,) arrays (or (n, 6 N_c) for
    (n, 6) previous inputs).

    The first move is bounded by both |u| <= u_max and |u_0 - u_prev| <= du_max; later moves by
    |u| <= u_max (their rate bound is the linear constraint of :func:`rate_constraints`).
    """
    u_prev = np.asarray(u_prev, dtype=float)
    u_max = np.broadcast_to(limits.u_max, u_prev.shape)
    du = limits.du_max(params.T_c)
    lb = [np.maximum(-u_max, u_prev - du)] + [-u_max] * (params.N_c - 1)
    ub = [np.minimum(u_max, u_prev + du)] + [u_max] * (params.N_c - 1)
    return np.concatenate(lb, axis=-1), np.concatenate(ub, axis=-1)


def rate_constraints(moves: list[Any]) -> list[Any]:
    """u_j - u_{j-1} for j >= 1 (bounded by +-du_max): empty when N_c = 1."""
    return [moves[j] - moves[j - 1] for j in range(1, len(moves))]


def rate_bounds(params: MPCParameters, limits: VehicleLimits) -> tuple[np.ndarray, np.ndarray]:
    """Bounds matching :func:`rate_constraints`, flat (6 (N_c - 1),)."""
    du = np.tile(limits.du_max(params.T_c), params.N_c - 1)
    return -du, du


def left_unit(position: np.ndarray, goal: np.ndarray, min_dist: float = 0.1) -> np.ndarray:
    """Horizontal unit vector to the left of the direction to the goal, (n, 3).

    Zero for an agent whose goal is (nearly) straight above or below it.
    """
    d = np.asarray(goal, dtype=float)[..., :2] - np.asarray(position, dtype=float)[..., :2]
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    left = np.zeros(d.shape[:-1] + (3,))
    ok = norm[..., 0] > min_dist
    left[ok, 0] = -d[ok, 1] / norm[ok, 0]
    left[ok, 1] = d[ok, 0] / norm[ok, 0]
    return left


def safe_fallback(u_prev: np.ndarray, params: MPCParameters, limits: VehicleLimits) -> np.ndarray:
    """The input applied when a solve fails: u_prev moved toward zero within the rate bound."""
    du = limits.du_max(params.T_c)
    return u_prev - np.clip(u_prev, -du, du)
