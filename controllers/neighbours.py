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
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from controllers.parameters import MPCParameters, VehicleLimits


def pruning_radius(params: MPCParameters, limits: VehicleLimits) -> float:
    """R [m] between two agents' first predicted positions beyond which neither matters."""
    reach = 2.0 * math.sqrt(3.0) * limits.v_max * params.T_c * (params.N_D + 1)
    return params.D_eff + params.right_hand + reach


def neighbours_within(points: np.ndarray, radius: float) -> list[np.ndarray]:
    """For each of the (n, 3) points, the sorted indices of the others within ``radius``.

    Uses a uniform grid of cells of side ``radius``: only the 27 cells around a point are
    searched.
    """
    points = np.asarray(points, dtype=float)
    cells = np.floor(points / radius).astype(np.int64)
    grid: dict[tuple[int, int, int], list[int]] = defaultdict(list)
    for i, c in enumerate(map(tuple, cells)):
        grid[c].append(i)
    offsets = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
    out = []
    for i, (cx, cy, cz) in enumerate(cells):
        candidates = [
            j for dx, dy, dz in offsets for j in grid.get((cx + dx, cy + dy, cz + dz), ()) if j != i
        ]
        if not candidates:
            out.append(np.zeros(0, dtype=int))
            continue
        cand = np.array(sorted(candidates))
        close = np.linalg.norm(points[cand] - points[i], axis=1) <= radius
        out.append(cand[close])
    return out
