"""Figures in the paper's form (headless matplotlib): trajectories, distances, compute time."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mjdmpc import metrics  # noqa: E402

MAX_LABELLED = 10
"""Up to this many UAVs the plots label each (and draw every pair's distance)."""


def trajectories(
    arrays: dict[str, np.ndarray],
    path: str | Path,
    title: str = "",
    others: dict[str, dict[str, np.ndarray]] | None = None,
) -> Path:
    """3-D paths with starts (o) and goals (x), like the paper's Figs. 5-17.

    Args:
        arrays: a run's arrays (``fine_positions`` (M, n, 3), ``goals`` (n, 3)).
        others: further runs drawn dashed, by label (e.g. another plant).
    """
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    pos, goals = arrays["fine_positions"], arrays["goals"]
    for i in range(pos.shape[1]):
        (line,) = ax.plot(pos[:, i, 0], pos[:, i, 1], pos[:, i, 2], label=f"UAV {i + 1}")
        ax.scatter(*pos[0, i], marker="o", color=line.get_color())
        ax.scatter(*goals[i], marker="x", s=60, color=line.get_color())
        for label, other in (others or {}).items():
            p = other["fine_positions"]
            ax.plot(
                p[:, i, 0],
                p[:, i, 1],
                p[:, i, 2],
                "--",
                color=line.get_color(),
                label=f"UAV {i + 1} ({label})" if i == 0 else None,
                alpha=0.7,
            )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    if pos.shape[1] <= MAX_LABELLED:
        ax.legend(fontsize=7, loc="upper left")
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
