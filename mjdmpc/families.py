"""Generated scenario families: ``swap-N``, ``grid-N``, ``random-N[-sSEED]`` and ``wall-N``.

* ``swap-N``: N UAVs spread evenly on a sphere (a Fibonacci lattice), each flying to the
  antipodal point, so that every path crosses the centre.
* ``grid-N``: two facing vertical grids of N/2 UAVs each (N even) exchanging places: every UAV
  meets its counterpart head on.
* ``random-N[-sSEED]``: starts and goals drawn uniformly in a box, each set at least
  SPACING apart (rejection sampling, seeded; seed 0 unless given).
* ``wall-N``: N UAVs abreast in a vertical wall (rows of up to WALL_ROW along y, SPACING
  apart), all flying WALL_LEG side by side along x: parallel paths that never close in, the
  formation-flight case beside the crossing ones.

Sizes grow with N so that starts (and goals) keep at least SPACING between them. Everything is
placed above the ground (z >= Z_MIN), so the scenarios also fly on MuJoCo.
"""

from __future__ import annotations

import re

import numpy as np

from mjdmpc.scenario import Scenario, ScenarioError

SPACING = 4.0
"""Minimum distance between two starts, and between two goals [m] (twice Table I's D)."""
Z_MIN = 2.0
"""Lowest start or goal height [m]."""
BOX_SIDE_MIN = 20.0
"""Smallest box (random-N) or sphere diameter (swap-N) [m]: the paper's cube."""

WALL_ROW = 5
"""UAVs per row of ``wall-N``."""
WALL_LEG = 20.0
"""How far ``wall-N`` flies [m] (the paper's cube side)."""

NAME = re.compile(r"^(swap|grid|random|wall)-(\d+)(?:-s(\d+))?$")
DESCRIPTIONS = {
    "swap-N": "N UAVs on a sphere, each to the antipodal point (all cross the centre)",
    "grid-N": "two facing grids of N/2 UAVs exchanging places (N even)",
    "random-N[-sSEED]": f"random starts and goals in a box, >= {SPACING:g} m apart (seeded)",
    "wall-N": f"N UAVs abreast, {SPACING:g} m apart, flying {WALL_LEG:g} m side by side",
}


def min_distance(points: np.ndarray) -> float:
    """The smallest pairwise distance of (n, 3) points (inf for fewer than two).

    The squared distances are screened a row at a time (O(n) memory, no Python loop over
    pairs: swap-1000 in 0.1 s instead of seconds); the pairs within a relative 1e-9 of the
    smallest then get ``np.linalg.norm`` of their difference, so that the figure, and the
    scenarios sized by it, are those of a loop over every pair to the last bit."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return np.inf
    rows = [points[i + 1 :] - points[i] for i in range(len(points) - 1)]
    squared = [np.einsum("ij,ij->i", d, d) for d in rows]
    cut = min(float(sq.min()) for sq in squared) * (1.0 + 1e-9)
    near = [d[sq <= cut] for d, sq in zip(rows, squared, strict=True)]
    return min(float(np.linalg.norm(x)) for d in near for x in d)


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly on the sphere."""
    k = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / n)
    azimuth = np.pi * (1.0 + 5.0**0.5) * k
    return np.stack(
        [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], axis=1
    )


def swap(n: int) -> Scenario:
    """``swap-N``: the sphere's radius is the smallest (>= 10 m) that keeps SPACING."""
    unit = fibonacci_sphere(n)
    radius = max(BOX_SIDE_MIN / 2, SPACING / min_distance(unit)) if n > 1 else BOX_SIDE_MIN / 2
    centre = np.array([0.0, 0.0, Z_MIN + radius])
    starts = centre + radius * unit
    return Scenario(
        f"swap-{n}", starts, centre - radius * unit, np.zeros((n, 3)), source="generated"
    )


def grid(n: int) -> Scenario:
    """``grid-N``: grids in the planes x = -L and x = +L, L = 10 m, SPACING between UAVs."""
    if n < 2 or n % 2:
        raise ScenarioError(f"grid-N needs an even N >= 2, got N = {n}")
    half = n // 2
    cols = int(np.ceil(np.sqrt(half)))
    y = (np.arange(half) % cols - (cols - 1) / 2) * SPACING
    z = Z_MIN + (np.arange(half) // cols) * SPACING
    left = np.stack([np.full(half, -BOX_SIDE_MIN / 2), y, z], axis=1)
    right = left * [-1, 1, 1]
    starts = np.vstack([left, right])
    goals = np.vstack([right, left])
    return Scenario(f"grid-{n}", starts, goals, np.zeros((n, 3)), source="generated")


def random_box(n: int, seed: int = 0) -> Scenario:
    """``random-N-sSEED``: a box of side max(20 m, SPACING (4 n)^(1/3)), rejection-sampled."""
    rng = np.random.default_rng(seed)
    side = max(BOX_SIDE_MIN, SPACING * (4.0 * n) ** (1.0 / 3.0))
    lo = np.array([0.0, 0.0, Z_MIN])
    hi = lo + side

    def draw() -> np.ndarray:
        points: list[np.ndarray] = []
        for _ in range(1000 * n):
            p = rng.uniform(lo, hi)
            if all(np.linalg.norm(p - q) >= SPACING for q in points):
                points.append(p)
                if len(points) == n:
                    return np.array(points)
        raise ScenarioError(f"random-{n}: could not place {n} points {SPACING} m apart")

    starts = draw()
    name = f"random-{n}" + (f"-s{seed}" if seed else "")
    return Scenario(name, starts, draw(), np.zeros((n, 3)), source="generated")


def wall(n: int) -> Scenario:
    """``wall-N``: rows along y at heights Z_MIN + 8 m, + SPACING, ..., all flying +x."""
    k = np.arange(n)
    y = (k % WALL_ROW - (min(n, WALL_ROW) - 1) / 2) * SPACING
    z = Z_MIN + 8.0 + (k // WALL_ROW) * SPACING
    starts = np.stack([np.zeros(n), y, z], axis=1)
    goals = starts + [WALL_LEG, 0.0, 0.0]
    return Scenario(f"wall-{n}", starts, goals, np.zeros((n, 3)), source="generated")


def generate(name: str) -> Scenario | None:
    """The generated scenario a name asks for, or None if the name is not a family's."""
    m = NAME.match(name)
    if m is None:
        return None
    family, n, seed = m.group(1), int(m.group(2)), m.group(3)
    if n < 1:
        raise ScenarioError(f"{name}: N must be >= 1, got {n}")
    if seed is not None and family != "random":
        raise ScenarioError(f"{name}: only random-N takes a seed (-sSEED)")
    if family == "swap":
        return swap(n)
    if family == "grid":
        return grid(n)
    if family == "wall":
        return wall(n)
    return random_box(n, int(seed or 0))
