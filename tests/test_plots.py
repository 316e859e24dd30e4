"""Trajectory plots: UAV colours from the palette, a line style per run, legends that say which."""

import matplotlib.colors
import numpy as np
import pytest
from matplotlib.legend import Legend
from PIL import Image

from mjdmpc import palette, plots


def converging(n, M=40):
    """n UAVs from a circle of radius 10 m towards points near its centre, 5 m up."""
    s = np.linspace(0.0, 1.0, M)[:, None, None]
    angle = 2 * np.pi * np.arange(n) / n
    start = np.stack([10 * np.cos(angle), 10 * np.sin(angle), 0 * angle], axis=1)
    goal = 0.2 * start + [0.0, 0.0, 5.0]
    return {"fine_positions": start + s * (goal - start), "goals": goal}


@pytest.fixture
def figures(monkeypatch):
    """The figures the plots make, kept open instead of written."""
    kept = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: kept.append(fig) or path)
    yield kept
    for fig in kept:
        plots.plt.close(fig)


def legend_texts(ax):
    return [[t.get_text() for t in legend.get_texts()] for legend in ax.findobj(Legend)]


@pytest.mark.parametrize("n", [3, 20])
def test_each_uav_has_its_palette_colour_and_a_legend_entry(figures, n):
    plots.trajectories(converging(n), "t.png")
    (ax,) = figures[0].axes
    lines = [line for line in ax.get_lines() if len(line.get_xdata())]
    assert len(lines) == n
    for i, line in enumerate(lines):
        assert matplotlib.colors.to_rgba(line.get_color()) == pytest.approx(palette.color(i))
    uavs, key = legend_texts(ax)
    assert uavs == [f"UAV {i + 1}" for i in range(n)]
    assert key == ["start", "goal"]


def test_each_run_has_its_own_line_style_named_in_the_legend(figures):
    first = converging(3)
    moved = {
        k: dict(first, fine_positions=first["fine_positions"] + d)
        for k, d in (("mujoco", 0.3), ("mujoco + disturbances", -0.3))
    }
    plots.trajectories(first, "v.png", others=moved, label="kinematic")
    (ax,) = figures[0].axes
    styles = {}
    for line in ax.get_lines():
        if len(line.get_xdata()):
            styles.setdefault(line.get_linestyle(), []).append(line.get_color())
    assert len(styles) == 3 and all(len(colours) == 3 for colours in styles.values())
    _, key = legend_texts(ax)
    assert key == ["start", "goal", "kinematic", "mujoco", "mujoco + disturbances"]
    handles = ax.get_legend().legend_handles
    assert len({h.get_linestyle() for h in handles[2:]}) == 3


def test_twenty_uavs_are_told_apart_in_the_picture(tmp_path):
    """The written PNG holds each of the 20 colours (lines 1.5 px wide, antialiased)."""
    path = plots.trajectories(converging(20), tmp_path / "t.png")
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(int)
    for i, colour in enumerate(palette.colors(20)):
        target = np.round(colour[:3] * 255)
        assert (np.abs(rgb - target).max(axis=2) <= 8).sum() >= 30, f"UAV {i + 1}"
