"""What an agent does with a neighbour's old news (docs/agents.md, "Stale neighbours").

A prediction that is ``m`` control steps old is shifted by ``m`` (its point for now is its
point m steps ahead) and held at its last point; the separation kept from it is widened by
``v_stale * age``, the distance the neighbour can have departed from it since. The agent's
problem has one D for all neighbours, so the widening is realised by moving the stale
neighbour's points toward the agent's own last shared points: by the widening for a distance
penalty (the effective separation along the line between them grows by exactly that much), by
twice the widening for half-plane separation (whose plane halves the segment between the two
points).
"""

from __future__ import annotations

import numpy as np

MIN_GAP_M = 1e-3
"""A moved point stops this short of the agent's own point [m] (the direction stays defined)."""


def shifted(positions: np.ndarray, steps: int) -> np.ndarray:
    """(H, 3) positions ``steps`` control steps on: X'_h = X_min(h + steps, H), held at X_H."""
    positions = np.asarray(positions, dtype=float)
    if steps <= 0:
        return positions
    h = len(positions)
    idx = np.minimum(np.arange(h) + steps, h - 1)
    return positions[idx]


def widened(own: np.ndarray, other: np.ndarray, distance_m: float) -> np.ndarray:
    """(H, 3) ``other`` moved toward the (H, 3) ``own`` by ``distance_m`` at every step (at
    most to MIN_GAP_M short of it)."""
    other = np.asarray(other, dtype=float)
    if distance_m <= 0.0:
        return other
    own = np.asarray(own, dtype=float)[: len(other)]
    rel = own - other
    dist = np.linalg.norm(rel, axis=-1, keepdims=True)
    unit = np.where(dist > 1e-9, rel / np.maximum(dist, 1e-9), 0.0)
    move = np.minimum(distance_m, np.maximum(dist - MIN_GAP_M, 0.0))
    return other + unit * move


def as_seen(
    own: np.ndarray,
    other: np.ndarray,
    age_steps: int,
    T_c: float,
    v_stale: float,
    half_planes: bool,
) -> np.ndarray:
    """A neighbour's (H, 3) positions ``age_steps`` old as the agent's problem takes them.

    Args:
        own: (H, 3) the agent's own last shared positions, ENU [m].
        other: (H, 3) the neighbour's shared positions, ENU [m].
        age_steps: control steps since the neighbour's message was current (0: fresh).
        T_c: the control step [s].
        v_stale: the widening speed [m/s].
        half_planes: whether the agent keeps half-planes (the move is twice the widening).
    """
    if age_steps <= 0:
        return np.asarray(other, dtype=float)
    widening = v_stale * age_steps * T_c
    return widened(own, shifted(other, age_steps), (2.0 if half_planes else 1.0) * widening)
