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

In each Jacobi iteration a team screens the pairs within R (:func:`screen_pairs`, compiled C:
one pass over the pairs) for how their distance changes over the look-ahead and whether they
come within the radius where a plane or the collision term can matter; only those pairs get
their planes built.
"""

from __future__ import annotations

import ctypes
import functools
import math
import os
from pathlib import Path

import numpy as np

from controllers.mpc import formulation, safe_parameters
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers import gauss_newton_native, native

_SCREEN_SOURCE = Path(__file__).with_name("pair_screen.c")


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
    the 27 cells around its own. Compiled C where a compiler works (``pair_screen.c``), else
    numpy one cell at a time: the same squared distances, the same lists.
    """
    points = np.ascontiguousarray(points, dtype=float)
    found = _neighbour_arrays(points, radius)
    if found is None:
        return _neighbours_numpy(points, radius)
    offsets, indices = found
    return np.split(indices, offsets[1:-1])


def neighbour_arrays(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`neighbours_within`'s lists, flat: (n + 1,) offsets and the indices, point i's
    ``indices[offsets[i]:offsets[i + 1]]`` (no array per point)."""
    points = np.ascontiguousarray(points, dtype=float)
    found = _neighbour_arrays(points, radius)
    if found is not None:
        return found
    lists = _neighbours_numpy(points, radius)
    offsets = np.zeros(len(lists) + 1, dtype=np.int_)
    np.cumsum([len(x) for x in lists], out=offsets[1:])
    indices = np.concatenate(lists).astype(np.int_) if lists else np.zeros(0, dtype=np.int_)
    return offsets, indices


def pairs_within(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(i, j), i < j, of every pair of the (n, 3) points within ``radius`` (the lists of
    :func:`neighbours_within`, flat: no array per point)."""
    points = np.ascontiguousarray(points, dtype=float)
    found = _neighbour_arrays(points, radius)
    if found is None:
        lists = _neighbours_numpy(points, radius)
        counts = np.array([len(x) for x in lists], dtype=int)
        indices = np.concatenate(lists) if lists else np.zeros(0, dtype=int)
    else:
        offsets, indices = found
        counts = np.diff(offsets)
    i = np.repeat(np.arange(len(points)), counts)
    ahead = indices > i
    return i[ahead], indices[ahead]


def _neighbour_arrays(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The compiled search's (n + 1,) offsets and flat indices; None without a compiler."""
    lib = _screen_or_none()
    if lib is None or not len(points):
        return None
    n = len(points)
    offsets = np.empty(n + 1, dtype=np.int_)
    while True:
        indices = np.empty(max(1, _capacity[0]), dtype=np.int_)
        total = lib.mjd_neighbours(
            n,
            native.address(points),
            float(radius),
            float(radius) * float(radius),
            native.address(offsets),
            native.address(indices),
            len(indices),
        )
        if total < 0:
            raise MemoryError(f"the neighbour search ran out of memory for {n} points")
        if total <= len(indices):
            return offsets, indices[:total]
        _capacity[0] = int(total * 1.25)


_capacity = [4096]
"""The neighbour search's output buffer [indices], grown to the largest team seen."""


def _neighbours_numpy(points: np.ndarray, radius: float) -> list[np.ndarray]:
    """:func:`neighbours_within` in numpy, one cell at a time."""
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


@functools.cache
def _screen_or_none() -> ctypes.CDLL | None:
    try:
        return screen_library()
    except native.CompilerError:
        return None


@functools.cache
def screen_library() -> ctypes.CDLL:
    """The compiled pair screen (built once, cached; raises ``native.CompilerError``)."""
    lib = native.load("mjdmpc_pair_screen", _SCREEN_SOURCE.read_text())
    vp, d = ctypes.c_void_p, ctypes.c_double  # arrays as native.address; their types below
    # (n, x: double, mine/theirs: long, band: double, radius: double, change: signed char,
    # near: unsigned char)
    lib.mjd_screen_pairs.argtypes = [ctypes.c_long, ctypes.c_int, ctypes.c_int, vp, vp, vp]
    lib.mjd_screen_pairs.argtypes += [d, vp, vp, vp, ctypes.c_int]
    lib.mjd_screen_pairs.restype = None
    # (x: double, at/theirs: long, shift/left: double, closes: signed char, three doubles,
    # reach/rows: double, keep: unsigned char)
    lib.mjd_pair_rows.argtypes = [ctypes.c_long, ctypes.c_int, ctypes.c_int, vp, vp, vp, vp, vp]
    lib.mjd_pair_rows.argtypes += [vp, d, d, d, vp, vp, vp, ctypes.c_int]
    lib.mjd_pair_rows.restype = ctypes.c_long
    # (offsets/theirs: long, change: signed char, near/holding/closes: unsigned char,
    # at/theirs_near: long, change_near: signed char)
    lib.mjd_gather_pairs.argtypes = [ctypes.c_long] + [vp] * 9
    lib.mjd_gather_pairs.restype = ctypes.c_long
    # (points: double, radius and its square, offsets/indices: long)
    lib.mjd_neighbours.argtypes = [ctypes.c_long, vp, d, d, vp, vp, ctypes.c_long]
    lib.mjd_neighbours.restype = ctypes.c_long
    return lib


def screen_pairs(
    shared: np.ndarray,
    mine: np.ndarray,
    theirs: np.ndarray,
    radius: np.ndarray,
    params: MPCParameters,
) -> tuple[np.ndarray, np.ndarray]:
    """For M pairs of agents, from every agent's last shared positions: how each pair's
    distance changes over the look-ahead (:func:`controllers.mpc.formulation.distance_change`)
    and whether it comes within its first agent's radius at some step 1..N_D.

    Args:
        shared: (n, H, 3) every agent's last message, H >= N_D [m].
        mine, theirs: (M,) the pairs' agents.
        radius: (n,) per agent [m].

    Returns:
        (M,) change, -1 / 0 / +1, and (M,) bool: min_k ||X_mine,k - X_theirs,k|| < radius[mine].
    """
    shared = np.ascontiguousarray(shared, dtype=float)
    mine = np.ascontiguousarray(mine, dtype=np.int_)
    theirs = np.ascontiguousarray(theirs, dtype=np.int_)
    radius = np.ascontiguousarray(radius, dtype=float)
    m = len(mine)
    change, near = np.empty(m, dtype=np.int8), np.empty(m, dtype=np.uint8)
    band = formulation.CLOSING_SPEED * (params.N_D - 1) * params.T_c
    screen_library().mjd_screen_pairs(
        m,
        shared.shape[1],
        params.N_D,
        native.address(shared),
        native.address(mine),
        native.address(theirs),
        band,
        native.address(radius),
        native.address(change),
        native.address(near),
        _pair_threads(m, SCREEN_WORK),
    )
    return change, near.view(bool)


def gather_pairs(
    offsets: np.ndarray, theirs: np.ndarray, change: np.ndarray, near: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What a team takes from :func:`screen_pairs` of its flat neighbour lists, in one compiled
    pass: per agent whether some pair holds its distance (change 0) and whether some closes in
    (-1), and the pairs that came near, in order.

    Args:
        offsets: (n + 1,) agent i's pairs are ``offsets[i] .. offsets[i+1] - 1``.
        theirs: (M,) each pair's neighbour.
        change, near: (M,) :func:`screen_pairs`' results for those pairs.

    Returns:
        (n,) bool holding, (n,) bool closing, and the near pairs' (K,) agents, (K,) neighbours
        and (K,) changes.
    """
    offsets = np.ascontiguousarray(offsets, dtype=np.int_)
    theirs = np.ascontiguousarray(theirs, dtype=np.int_)
    change = np.ascontiguousarray(change, dtype=np.int8)
    near = np.ascontiguousarray(near, dtype=bool)
    n, m = len(offsets) - 1, len(theirs)
    holding, closes = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
    at, theirs_near = np.empty(m, dtype=np.int_), np.empty(m, dtype=np.int_)
    change_near = np.empty(m, dtype=np.int8)
    k = screen_library().mjd_gather_pairs(
        n,
        *map(native.address, (offsets, theirs, change, near, holding, closes, at)),
        native.address(theirs_near),
        native.address(change_near),
    )
    return holding, closes, at[:k], theirs_near[:k], change_near[:k]


def pair_rows(
    shared: np.ndarray,
    at: np.ndarray,
    theirs: np.ndarray,
    change: np.ndarray,
    shift: np.ndarray,
    reach: np.ndarray,
    params: MPCParameters,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The half-plane rows of M pairs as an agent's problem takes them, and which can matter.

    Row k of pair (i, j) is j's shared position shifted by i's right-hand shift, then the
    plane of :func:`controllers.mpc.formulation.pair_planes` (the same operations in the same
    order: the same numbers). A pair can matter where some move within ``reach[i]`` of i's
    path can enter its plane or its collision term at some step (the others hold, or are zero,
    for every move of the box).

    Args:
        shared: (n, H, 3) every agent's last message, H >= N_D [m].
        at, theirs: (M,) the pairs' agents i and j.
        change: (M,) :func:`screen_pairs`' change of each pair (-1: closing in).
        shift: (n, 3) each agent's right-hand shift [m].
        reach: (n,) each agent's ``move_box_reach`` [m].
        out: a C-contiguous (>= M, N_D, 7) float array to write the rows into (a team keeps
            one from iteration to iteration: a fresh one costs its pages every time), or None.

    Returns:
        (K, N_D, 7) the rows of the K pairs that can matter, in pair order (a view of ``out``
        where given), and (M,) bool: which those are. The pairs are shared among the threads
        their number pays for (``PAIR_WORK``), the rows the same on any.
    """
    nd = params.N_D
    shared = np.ascontiguousarray(shared, dtype=float)
    left = np.ascontiguousarray(formulation.left_unit(shared[:, 0], shared[:, nd - 1]))
    at = np.ascontiguousarray(at, dtype=np.int_)
    theirs = np.ascontiguousarray(theirs, dtype=np.int_)
    change = np.ascontiguousarray(change, dtype=np.int8)
    shift = np.ascontiguousarray(shift, dtype=float)
    reach = np.ascontiguousarray(reach, dtype=float)
    m = len(at)
    fits = out is not None and len(out) >= m and out.shape[1:] == (nd, 7)
    if not (fits and out.dtype == np.float64 and out.flags.c_contiguous and out.flags.writeable):
        out = np.empty((m, nd, 7))
    rows, keep = out, np.empty(m, dtype=np.uint8)
    kept = screen_library().mjd_pair_rows(
        m,
        shared.shape[1],
        nd,
        native.address(shared),
        native.address(at),
        native.address(theirs),
        native.address(shift),
        native.address(left),
        native.address(change),
        params.right_hand,
        0.5 * safe_parameters.separation_distance(params),
        params.D_eff,
        native.address(reach),
        native.address(rows),
        native.address(keep),
        _pair_threads(m),
    )
    return rows[:kept], keep.view(bool)


PAIR_WORK = 0.02
"""One pair's rows (N_D = 8 steps) in units of ``gauss_newton_native.AGENT_WORK`` (one agent's
solve without neighbours): about 0.3 us against 14 us."""
SCREEN_WORK = 0.001
"""One pair's screen (:func:`screen_pairs`) in the same units: about 10 ns."""


def _pair_threads(m: int, per_pair: float = PAIR_WORK) -> int:
    """The threads that M pairs of ``per_pair`` work each pay for
    (``gauss_newton_native.batch_threads``)."""
    work = per_pair * m
    if work < gauss_newton_native.PARALLEL_MIN_WORK:
        return 1  # without reading the machine's load
    cores = gauss_newton_native.available_cores()
    busy = gauss_newton_native.others_running()
    return gauss_newton_native.batch_threads(work, cores, busy, os.cpu_count() or 1)
