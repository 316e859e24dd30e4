"""Agent colours for any number of UAVs, the same in the MuJoCo scene, the plots and the videos.

The first :data:`QUALITATIVE` colours are fixed: matplotlib's tab10, then ten colours of Sasha
Trubetskoy's and Kenneth Kelly's lists of distinct colours, each chosen in turn as the one
farthest (RGB distance) from those before it and from the video's ground, sky, edge grey and
close-pair red. Their least pairwise RGB distance is 0.256 (tab10's own is 0.265). Beyond them,
hues step by the golden ratio's conjugate (each new hue lands in the widest gap left), with three
levels of saturation and of value taking turns, so that no two colours repeat
(least pairwise RGB distance over the first 100: 0.08).
"""

from __future__ import annotations

import colorsys
import math

import numpy as np

QUALITATIVE = (
    (0.122, 0.467, 0.706, 1.0),
    (1.000, 0.498, 0.055, 1.0),
    (0.173, 0.627, 0.173, 1.0),
    (0.839, 0.153, 0.157, 1.0),
    (0.580, 0.404, 0.741, 1.0),
    (0.549, 0.337, 0.294, 1.0),
    (0.890, 0.467, 0.761, 1.0),
    (0.498, 0.498, 0.498, 1.0),
    (0.737, 0.741, 0.133, 1.0),
    (0.090, 0.745, 0.812, 1.0),
    (0.502, 0.000, 0.000, 1.0),
    (0.502, 0.502, 0.000, 1.0),
    (0.761, 0.698, 0.502, 1.0),
    (0.941, 0.196, 0.902, 1.0),
    (0.667, 1.000, 0.765, 1.0),
    (1.000, 0.882, 0.098, 1.0),
    (0.569, 0.118, 0.706, 1.0),
    (0.631, 0.792, 0.945, 1.0),
    (1.000, 0.847, 0.694, 1.0),
    (0.000, 0.533, 0.337, 1.0),
)
"""The fixed colours (RGBA in 0..1), in agent order: tab10, then ten more distinct ones."""

GOLDEN_STEP = (math.sqrt(5.0) - 1.0) / 2.0
"""Hue step beyond the fixed colours (a fraction of the hue circle)."""

FIRST_HUE = 0.1
"""Hue of the first colour beyond the fixed ones (a fraction of the hue circle: orange)."""

SATURATIONS = (0.85, 0.55, 0.7)
"""HSV saturations taken in turn beyond the fixed colours."""

VALUES = (0.95, 0.7, 0.82)
"""HSV values taken in turn (every third colour) beyond the fixed colours."""


def color(i: int) -> tuple[float, float, float, float]:
    """Agent ``i``'s colour (0-based), RGBA in 0..1.

    Raises:
        ValueError: ``i`` is not a whole number >= 0.
    """
    if isinstance(i, bool) or not isinstance(i, int | np.integer) or i < 0:
        raise ValueError(f"i: expected an agent index >= 0, got {i!r}")
    if i < len(QUALITATIVE):
        return QUALITATIVE[i]
    k = int(i) - len(QUALITATIVE)
    hue = (FIRST_HUE + k * GOLDEN_STEP) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, SATURATIONS[k % 3], VALUES[(k // 3) % 3])
    return (r, g, b, 1.0)


def colors(n: int) -> np.ndarray:
    """The first ``n`` agents' colours, (n, 4) RGBA in 0..1.

    Raises:
        ValueError: ``n`` is not a whole number >= 0.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n: expected a number of agents >= 0, got {n!r}")
    return np.array([color(i) for i in range(n)], dtype=float).reshape(n, 4)
