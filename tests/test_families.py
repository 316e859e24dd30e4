"""Generated scenario families: geometry, spacing, reproducibility, names."""

import numpy as np
import pytest

from mjdmpc import families, scenario
from mjdmpc.scenario import ScenarioError


@pytest.mark.parametrize("n", [1, 2, 5, 20, 100])
def test_swap_goes_to_the_antipodes_with_spacing(n):
    s = scenario.load(f"swap-{n}")
    centre = (s.starts + s.goals) / 2  # antipodal: every pair's midpoint is the centre
    np.testing.assert_allclose(centre, np.broadcast_to(centre[0], centre.shape), atol=1e-9)
    radii = np.linalg.norm(s.starts - centre[0], axis=1)
    assert np.ptp(radii) < 1e-9  # all on one sphere
    assert families.min_distance(s.starts) >= families.SPACING - 1e-9
    assert s.starts[:, 2].min() >= families.Z_MIN - 1e-9
    assert s.goals[:, 2].min() >= families.Z_MIN - 1e-9


@pytest.mark.parametrize("n", [2, 10, 50])
def test_grid_exchanges_places_head_on(n):
    s = scenario.load(f"grid-{n}")
    half = n // 2
    np.testing.assert_allclose(s.goals[:half], s.starts[half:])
    np.testing.assert_allclose(s.goals[half:], s.starts[:half])
    np.testing.assert_allclose(s.starts[:half, 1:], s.starts[half:, 1:])  # facing pairs
    assert families.min_distance(s.starts) >= families.SPACING - 1e-9


@pytest.mark.parametrize("n", [1, 5, 12])
def test_wall_flies_abreast_on_parallel_paths(n):
    s = scenario.load(f"wall-{n}")
    legs = s.goals - s.starts
    np.testing.assert_allclose(legs, np.broadcast_to([families.WALL_LEG, 0, 0], legs.shape))
    np.testing.assert_allclose(s.starts[:, 0], 0.0)  # one vertical plane
    if n > 1:
        assert families.min_distance(s.starts) == pytest.approx(families.SPACING)
    assert s.starts[:, 2].min() >= families.Z_MIN


@pytest.mark.parametrize("n", [3, 30])
def test_random_is_reproducible_from_its_seed_and_keeps_spacing(n):
    a, b = scenario.load(f"random-{n}-s7"), scenario.load(f"random-{n}-s7")
    np.testing.assert_array_equal(a.starts, b.starts)
    np.testing.assert_array_equal(a.goals, b.goals)
    other = scenario.load(f"random-{n}-s8")
    assert not np.array_equal(a.starts, other.starts)
    np.testing.assert_array_equal(
        scenario.load(f"random-{n}").starts, scenario.load(f"random-{n}-s0").starts
    )
    for points in (a.starts, a.goals):
        assert families.min_distance(points) >= families.SPACING
        assert points[:, 2].min() >= families.Z_MIN


@pytest.mark.parametrize(
    "name,message",
    [
        ("grid-5", "even N"),
        ("swap-0", "N must be >= 1"),
        ("swap-4-s2", "only random-N takes"),
    ],
)
def test_bad_family_names(name, message):
    with pytest.raises(ScenarioError, match=message):
        scenario.load(name)


def test_min_distance_is_the_loop_over_every_pair_to_the_last_bit():
    import itertools

    rng = np.random.default_rng(11)
    for n in (2, 3, 7, 40):
        points = rng.uniform(-50, 50, (n, 3))
        loop = min(
            float(np.linalg.norm(points[i] - points[j]))
            for i, j in itertools.combinations(range(n), 2)
        )
        assert families.min_distance(points) == loop
    assert families.min_distance(np.zeros((1, 3))) == np.inf
