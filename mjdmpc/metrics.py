"""Run metrics: the paper's flight time (Table III), settling, separation, compute time."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from controllers.mpc import neighbours
from controllers.parameters import MPCParameters, VehicleLimits

R_GOAL = 0.5
"""Default arrival radius r_goal [m]."""

BOUND_TOLERANCE = 1e-6
"""Slack on the input bounds when counting violations (solver tolerance) [m/s, rad/s]."""


@dataclass(frozen=True)
class Separation:
    """The closest approach of any pair over the run, at the plant's resolution."""

    distance_m: float
    pair: tuple[int, int]
    time_s: float


def goal_distances(fine_positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(M, n) distance of each UAV from its goal at each fine sample."""
    return np.linalg.norm(fine_positions - goals[None], axis=-1)


def arrival_times(fine_t: np.ndarray, dist: np.ndarray, r_goal: float) -> np.ndarray:
    """(n,) first time each UAV is within r_goal of its goal (NaN if never)."""
    inside = dist <= r_goal
    first = np.argmax(inside, axis=0)
    return np.where(inside.any(axis=0), fine_t[first], np.nan)


def flight_time(fine_t: np.ndarray, dist: np.ndarray, r_goal: float = R_GOAL) -> float:
    """The first time by which every UAV has come within r_goal of its goal (Table III)."""
    return float(np.max(arrival_times(fine_t, dist, r_goal)))


def settle_time(fine_t: np.ndarray, dist: np.ndarray, r_goal: float = R_GOAL) -> float:
    """The time from which every UAV stays within r_goal to the end of the run (NaN if not)."""
    outside = np.any(dist > r_goal, axis=1)
    if outside[-1]:
        return float("nan")
    if not outside.any():
        return float(fine_t[0])
    return float(fine_t[np.flatnonzero(outside)[-1] + 1])


def overshoot(fine_t: np.ndarray, dist: np.ndarray, r_goal: float = R_GOAL) -> float:
    """The largest distance from its goal of any UAV after its first arrival [m] (NaN if none)."""
    arrive = arrival_times(fine_t, dist, r_goal)
    worst = float("nan")
    for i, ta in enumerate(arrive):
        if np.isfinite(ta):
            d = float(dist[fine_t >= ta, i].max())
            worst = d if not np.isfinite(worst) else max(worst, d)
    return worst


SAMPLES_PER_BLOCK = 16
"""Samples a block of :func:`_closest_pairs` spans: the pairs that can be closest anywhere in a
block are found from its first sample and how far each UAV moves within it."""


def pairs_around(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(i, j), i < j, of every pair of the (n, 3) points whose distance (as ``np.linalg.norm``
    gives it) is within ``radius``, and maybe a few beyond: the grid's test is on squared
    distances, so the radius is widened by its rounding. The MPC's neighbour grid (compiled
    where a compiler works)."""
    span = float(np.ptp(points, axis=0).max()) if len(points) else 0.0
    radius = max(radius * (1.0 + 1e-9) + 1e-12, 1e-6 * span)  # no cell finer than the span's
    return neighbours.pairs_within(points, radius)


def _closest_pairs(fine_positions: np.ndarray):
    """Per block of samples: (first sample, (B, P) distances, (P,) i, (P,) j) of the pairs
    i < j that can be the closest pair at some sample of the block, every other pair left out.

    Exact pruning (triangle inequality): with d0 a pair's distance at the block's first
    sample and m_i the farthest UAV i gets from its position there within the block, the pair's
    distance stays within d0 +- (m_i + m_j) over the block; any pair's d0 + m_i + m_j bounds
    the block's smallest distance, and a pair whose d0 - (m_i + m_j) exceeds that bound is never
    the closest. The pairs are looked up in a grid around each UAV, and the distances kept are
    computed as for all pairs (the same floats), so the results are those of every pair's."""
    m, n = fine_positions.shape[:2]
    radius = 1.0
    for k0 in range(0, m, SAMPLES_PER_BLOCK):
        block = fine_positions[k0 : k0 + SAMPLES_PER_BLOCK]
        if not np.isfinite(block).all():  # a diverged plant's NaN: every pair, as it is
            i, j = np.triu_indices(n, 1)
            yield k0, np.linalg.norm(block[:, j] - block[:, i], axis=-1), i, j
            continue
        p0 = block[0]
        moved = np.linalg.norm(block - p0, axis=-1).max(axis=0)  # (n,) m_i
        while True:  # some pair within the radius, for a first bound
            i, j = pairs_around(p0, radius)
            if len(i):
                break
            radius *= 2.0
        d0 = np.linalg.norm(p0[j] - p0[i], axis=-1)
        bound = np.min(d0 + moved[i] + moved[j]) * (1.0 + 1e-12) + 1e-12
        radius = max(float(d0.min()), 1e-3)  # the next block's first try
        i, j = pairs_around(p0, bound + 2.0 * float(moved.max()))
        d0 = np.linalg.norm(p0[j] - p0[i], axis=-1)
        keep = d0 - (moved[i] + moved[j]) <= bound
        i, j = i[keep], j[keep]
        yield k0, np.linalg.norm(block[:, j] - block[:, i], axis=-1), i, j


def min_separation(fine_t: np.ndarray, fine_positions: np.ndarray) -> Separation:
    """The smallest pairwise distance at the plant's resolution (inf for one UAV); of equal
    distances, the pair with the smaller first UAV, then the earlier sample, then the smaller
    second UAV."""
    best = Separation(float("inf"), (-1, -1), float("nan"))
    if fine_positions.shape[1] < 2:
        return best
    key = None
    for k0, d, i, j in _closest_pairs(fine_positions):
        if np.isnan(d).all():
            continue
        value = np.nanmin(d)  # a diverged plant's NaN samples left out
        if value > best.distance_m:
            continue
        k, p = np.nonzero(d == value)
        order = np.lexsort((j[p], k, i[p]))[0]  # by i, then k, then j
        candidate = (int(i[p[order]]), k0 + int(k[order]), int(j[p[order]]))
        if value < best.distance_m or candidate < key:
            key = candidate
            best = Separation(float(value), (key[0], key[2]), float(fine_t[key[1]]))
    return best


def closest_distance(fine_positions: np.ndarray) -> np.ndarray:
    """(M,) the smallest pairwise distance at each sample (inf for one UAV)."""
    out = np.full(len(fine_positions), np.inf)
    if fine_positions.shape[1] < 2:
        return out
    for k0, d, _, _ in _closest_pairs(fine_positions):
        out[k0 : k0 + len(d)] = d.min(axis=1)
    return out


def tilt(states: np.ndarray) -> np.ndarray:
    """Tilt of each body z axis from the vertical, arccos(cos(phi) cos(theta)) [rad], for
    (..., 6) states [x, y, z, phi, theta, psi]."""
    states = np.asarray(states, dtype=float)
    c = np.cos(states[..., 3]) * np.cos(states[..., 4])
    return np.arccos(np.clip(c, -1.0, 1.0))


def pairwise_distances(fine_positions: np.ndarray) -> tuple[list[tuple[int, int]], np.ndarray]:
    """All pairs and their (M, n_pairs) distances over time."""
    n = fine_positions.shape[1]
    pairs = list(itertools.combinations(range(n), 2))
    d = (
        np.stack(
            [
                np.linalg.norm(fine_positions[:, i] - fine_positions[:, j], axis=-1)
                for i, j in pairs
            ],
            axis=1,
        )
        if pairs
        else np.zeros((len(fine_positions), 0))
    )
    return pairs, d


def bound_violations(inputs: np.ndarray, params: MPCParameters, limits: VehicleLimits) -> int:
    """Applied inputs (K, n, 6) outside |u| <= u_max or |u_k - u_{k-1}| <= du_max (from u = 0)."""
    if len(inputs) == 0:
        return 0
    over = np.abs(inputs) > limits.u_max + BOUND_TOLERANCE
    prev = np.concatenate([np.zeros_like(inputs[:1]), inputs[:-1]])
    jump = np.abs(inputs - prev) > limits.du_max(params.T_c) + BOUND_TOLERANCE
    return int(over.sum() + jump.sum())


def prediction_errors(predictions: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(K, n) how far [m] each UAV ended each step from where the controller predicted it
    would: ``|| predictions[k, i, 0] - states[k + 1, i, :3] ||``.

    Zero on the kinematic plant (the model is the plant); on a vehicle it is the tracking
    error of one control step. Where a step's plan keeps D_eff = D + D_margin between two
    UAVs whose errors are e_i and e_j, they are at least D_eff - e_i - e_j apart at its end:
    a D_margin of at least e_i + e_j keeps D on the vehicles (docs/runs.md)."""
    k = min(len(predictions), len(states) - 1)
    if k <= 0 or predictions.ndim != 4 or predictions.shape[2] == 0:
        return np.zeros((0, states.shape[1] if states.ndim == 3 else 0))
    return np.linalg.norm(predictions[:k, :, 0] - states[1 : k + 1, :, :3], axis=-1)


def error_stats(errors: np.ndarray) -> dict[str, float | None]:
    """median / 95th percentile / max of errors [m] (None each without any)."""
    if errors.size == 0:
        return {k: None for k in ("median", "p95", "max")}
    return {
        "median": float(np.median(errors)),
        "p95": float(np.percentile(errors, 95)),
        "max": float(np.max(errors)),
    }


def time_stats(times: np.ndarray) -> dict[str, float | None]:
    """min / mean / median / max / std of per-step times [s] (Table II's form, plus median)."""
    if len(times) == 0:
        return {k: None for k in ("min", "mean", "median", "max", "std")}
    return {
        "min": float(np.min(times)),
        "mean": float(np.mean(times)),
        "median": float(np.median(times)),
        "max": float(np.max(times)),
        "std": float(np.std(times)),
    }
