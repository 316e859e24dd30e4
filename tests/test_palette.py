"""Agent colours: distinct up to 20 UAVs, defined for any number, the same in every view."""

import itertools

import matplotlib
import numpy as np
import pytest

from mjdmpc import palette


def least_distance(rgb):
    """Least RGB (0..1) distance between two of the colours, by all pairs."""
    return min(np.linalg.norm(a - b) for a, b in itertools.combinations(rgb, 2))


def test_the_first_ten_are_matplotlibs_tab10():
    tab10 = np.array(matplotlib.colormaps["tab10"].colors)
    np.testing.assert_allclose(palette.colors(10)[:, :3], tab10, atol=1e-3)


def test_the_first_twenty_are_distinct():
    rgb = palette.colors(20)[:, :3]
    assert least_distance(rgb) >= 0.25
    # and none is mistaken for the video's close-pair red or the ground
    for landmark in ((1.0, 0.0, 0.0), (0.27, 0.31, 0.27)):
        assert np.linalg.norm(rgb - landmark, axis=1).min() >= 0.2


@pytest.mark.parametrize("n", [0, 1, 21, 100])
def test_any_number_of_agents_gets_valid_distinct_colours(n):
    c = palette.colors(n)
    assert c.shape == (n, 4)
    assert np.all((c >= 0.0) & (c <= 1.0)) and np.all(c[:, 3] == 1.0)
    if n > 1:
        assert least_distance(c[:, :3]) >= 0.05
    # a colour does not depend on how many agents there are
    np.testing.assert_array_equal(c, palette.colors(n + 7)[:n])
    assert all(palette.color(i) == tuple(c[i]) for i in range(n))


@pytest.mark.parametrize("bad", [-1, 2.0, True, "3"])
def test_bad_counts_and_indices_are_refused(bad):
    with pytest.raises(ValueError, match=r"^n: "):
        palette.colors(bad)
    with pytest.raises(ValueError, match=r"^i: "):
        palette.color(bad)
