"""Figures in the paper's form (headless matplotlib): trajectories, distances, compute time.

UAVs are numbered 1..n and coloured as in the videos (:mod:`mjdmpc.palette`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from mjdmpc import metrics, palette  # noqa: E402

MAX_LABELLED = 10
"""Up to this many UAVs the distance plot draws every pair's distance."""
MAX_LEGEND_UAVS = 20
"""Up to this many UAVs the trajectory plot's legend names each (the palette's fixed colours)."""
LINE_STYLES = ("-", "--", ":", "-.")
"""Line style of each run in a trajectory plot, in order (the first run solid)."""
KEY_COLOR = "0.3"
"""Colour of the legend's symbols for markers and line styles (not a UAV's colour)."""


def trajectories(
    arrays: dict[str, np.ndarray],
    path: str | Path,
    title: str = "",
    others: dict[str, dict[str, np.ndarray]] | None = None,
    label: str | None = None,
) -> Path:
    """3-D paths with starts (o) and goals (x), like the paper's Figs. 5-17.

    Each UAV has its palette colour, each run its line style (:data:`LINE_STYLES`, the first
    solid). One legend names the UAVs (up to :data:`MAX_LEGEND_UAVS`), another the start and goal
    markers and, with ``others``, which line style is which run.

    Args:
        arrays: a run's arrays (``fine_positions`` (M, n, 3), ``goals`` (n, 3)).
        path: the PNG to write.
        title: the figure's title.
        others: further runs of the same UAVs by label (e.g. another plant), each in the next
            line style.
        label: what the first run is (e.g. its plant), for the line-style legend.
    """
    runs = [(label or "first run", arrays), *(others or {}).items()]
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    pos, goals = arrays["fine_positions"], arrays["goals"]
    n = pos.shape[1]
    colors = palette.colors(n)
    for r, (_, run) in enumerate(runs):
        p = run["fine_positions"]
        style = LINE_STYLES[r % len(LINE_STYLES)]
        for i in range(n):
            ax.plot(
                p[:, i, 0],
                p[:, i, 1],
                p[:, i, 2],
                style,
                color=colors[i],
                label=f"UAV {i + 1}" if r == 0 else None,
                alpha=1.0 if r == 0 else 0.8,
            )
    ax.scatter(*pos[0].T, marker="o", color=colors, depthshade=False)
    ax.scatter(*goals.T, marker="x", s=60, color=colors, depthshade=False)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    key = [
        Line2D([], [], color=KEY_COLOR, marker="o", linestyle="none", label="start"),
        Line2D([], [], color=KEY_COLOR, marker="x", markersize=7, linestyle="none", label="goal"),
    ]
    if len(runs) > 1:
        key += [
            Line2D([], [], color=KEY_COLOR, linestyle=LINE_STYLES[r % len(LINE_STYLES)], label=t)
            for r, (t, _) in enumerate(runs)
        ]
    if n <= MAX_LEGEND_UAVS:
        uavs = ax.legend(fontsize=7, loc="upper left", ncol=1 if n <= 10 else 2)
        ax.add_artist(uavs)
    ax.legend(handles=key, fontsize=7, loc="upper right")
    return _save(fig, path)


def distances(arrays: dict[str, np.ndarray], D: float, path: str | Path, title: str = "") -> Path:
    """Pairwise distances over time with the D line, like the paper's Figs. 8-18 (for more
    than MAX_LABELLED UAVs, the closest pair's distance at each instant instead)."""
    pos = arrays["fine_positions"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if pos.shape[1] <= MAX_LABELLED:
        pairs, d = metrics.pairwise_distances(pos)
        for k, (i, j) in enumerate(pairs):
            ax.plot(arrays["fine_t"], d[:, k], label=f"{i + 1}-{j + 1}")
    else:
        n_pairs = pos.shape[1] * (pos.shape[1] - 1) // 2
        closest = metrics.closest_distance(pos)
        ax.plot(arrays["fine_t"], closest, label=f"closest of {n_pairs} pairs")
    ax.axhline(D, color="k", linestyle="--", label=f"D = {D:g} m")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance [m]")
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=4)
    return _save(fig, path)


def compute_time(
    series: dict[str, tuple[Sequence[int], Sequence[float]]],
    path: str | Path,
    title: str = "Mean computation time per control step",
) -> Path:
    """Mean compute time against the number of UAVs (the paper's Fig. 19), log-log.

    Args:
        series: label -> (numbers of UAVs, mean step times [s]).
    """
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for label, (ns, values) in series.items():
        ax.plot(ns, values, "o-", label=label)
    ax.set_xlabel("number of UAVs")
    ax.set_ylabel("time per step [s]")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=7)
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
