"""Metrics on trajectories whose answers are known by construction."""

import numpy as np
import pytest

from controllers.parameters import MPCParameters, VehicleLimits
from mjdmpc import metrics


def straight(t, start, velocity):
    return np.asarray(start)[None] + t[:, None] * np.asarray(velocity)[None]


def test_flight_settle_and_overshoot_of_a_uav_that_overshoots():
    """A UAV moving at 1 m/s along x passes its goal at x = 5, overshoots to 6, comes back."""
    t = np.linspace(0, 10, 1001)
    x = np.where(t <= 6, t, 12 - t)  # out to 6 m, then back: at 5 m again at t = 7
    x = np.where(t >= 7, 5.0, x)
    pos = np.stack([x, 0 * t, 0 * t], axis=1)[:, None]
    goals = np.array([[5.0, 0, 0]])
    dist = metrics.goal_distances(pos, goals)
    assert metrics.flight_time(t, dist, 0.5) == pytest.approx(4.5, abs=0.01)
    assert metrics.settle_time(t, dist, 0.5) == pytest.approx(6.5, abs=0.011)
    assert metrics.overshoot(t, dist, 0.5) == pytest.approx(1.0, abs=1e-9)


def test_flight_time_is_the_last_uav_to_arrive_and_nan_if_one_never_does():
    t = np.linspace(0, 10, 101)
    pos = np.stack([straight(t, [0, 0, 0], [1, 0, 0]), straight(t, [0, 9, 0], [2, 0, 0])], 1)
    goals = np.array([[5.0, 0, 0], [10.5, 9, 0]])
    dist = metrics.goal_distances(pos, goals)
    assert metrics.flight_time(t, dist, 0.5) == pytest.approx(5.0)  # the second, at x = 10
    goals[1, 0] = 100.0
    assert np.isnan(metrics.flight_time(t, metrics.goal_distances(pos, goals), 0.5))


def test_min_separation_is_found_between_samples_at_the_fine_resolution():
    """Two UAVs crossing at right angles; their closest approach is at t = 5."""
    t = np.linspace(0, 10, 1001)
    a = straight(t, [-5, 0, 0], [1, 0, 0])
    b = straight(t, [0, -5, 0.3], [0, 1, 0])
    sep = metrics.min_separation(t, np.stack([a, b], 1))
    assert sep.distance_m == pytest.approx(0.3)
    assert sep.time_s == pytest.approx(5.0)
    assert sep.pair == (0, 1)
    coarse = metrics.min_separation(t[::300], np.stack([a, b], 1)[::300])
    assert coarse.distance_m > 1.4  # samples 3 s apart alone would miss it


def test_bound_violations_counts_speed_and_rate():
    p, lim = MPCParameters(), VehicleLimits()
    u = np.zeros((3, 1, 6))
    u[0, 0, 0] = 0.25
    u[1, 0, 0] = 0.5
    u[2, 0, 0] = 0.75
    assert metrics.bound_violations(u, p, lim) == 0
    u[2, 0, 0] = 0.8  # a jump of 0.3 > 0.25
    assert metrics.bound_violations(u, p, lim) == 1
    u[2, 0, 3] = 0.1  # |P| > 0.075 and a jump of 0.1 > 0.005
    assert metrics.bound_violations(u, p, lim) == 3


def test_time_stats():
    s = metrics.time_stats(np.array([1.0, 2.0, 4.0]))
    assert s == {
        "min": 1.0,
        "mean": pytest.approx(7 / 3),
        "median": 2.0,
        "max": 4.0,
        "std": pytest.approx(np.std([1, 2, 4])),
    }
    assert metrics.time_stats(np.array([]))["median"] is None


def test_min_separation_and_closest_distance_match_every_pair_by_brute_force():
    """Over more samples than one block of metrics.SAMPLES_PER_BLOCK (the last one partial)."""
    rng = np.random.default_rng(0)
    m = 2 * metrics.SAMPLES_PER_BLOCK + 57
    t = np.arange(float(m))
    pos = rng.normal(size=(m, 12, 3)) * 5
    pairs, d = metrics.pairwise_distances(pos)
    k, p = np.unravel_index(np.argmin(d), d.shape)
    sep = metrics.min_separation(t, pos)
    assert sep.distance_m == d[k, p] and sep.pair == pairs[p] and sep.time_s == t[k]
    np.testing.assert_array_equal(metrics.closest_distance(pos), d.min(axis=1))


def test_the_pruned_closest_pairs_give_every_pair_s_figures_on_continuous_flights():
    """60 UAVs on smooth random paths, some blocks of samples apart from others: the pairs left
    out by the triangle-inequality bound never held the minimum (the same floats as every
    pair's distances)."""
    rng = np.random.default_rng(4)
    m, n = 3 * metrics.SAMPLES_PER_BLOCK + 11, 60
    start = rng.uniform(-20, 20, (n, 3))
    velocity = rng.normal(0, 1, (n, 3))
    t = np.arange(m) * 0.02
    pos = start[None] + t[:, None, None] * velocity[None] + 0.3 * np.sin(t)[:, None, None]
    pairs, d = metrics.pairwise_distances(pos)
    np.testing.assert_array_equal(metrics.closest_distance(pos), d.min(axis=1))
    k, p = np.unravel_index(np.argmin(d), d.shape)
    sep = metrics.min_separation(t, pos)
    assert sep.distance_m == d[k, p] and sep.pair == pairs[p] and sep.time_s == t[k]


def test_of_equal_closest_distances_the_smaller_first_uav_then_the_earlier_sample_wins():
    t = np.arange(6.0)
    pos = np.zeros((6, 4, 3))
    pos[:, :, 0] = [0.0, 10.0, 20.0, 30.0]
    pos[5, 1, 0] = 1.0  # UAVs 0 and 1 at 1 m at t = 5
    pos[2, 3, 0] = 21.0  # UAVs 2 and 3 at 1 m at t = 2
    sep = metrics.min_separation(t, pos)
    assert (sep.distance_m, sep.pair, sep.time_s) == (1.0, (0, 1), 5.0)
    pos[1, 1, 0] = 1.0  # and at t = 1 too: the earlier sample
    assert metrics.min_separation(t, pos).time_s == 1.0


def test_a_diverged_plant_s_nan_is_its_samples_closest_distance_and_left_out_of_the_minimum():
    pos = np.stack([np.zeros((4, 3)), np.ones((4, 3)), 5 * np.ones((4, 3))], axis=1)
    pos[2, 1] = np.nan
    assert np.isnan(metrics.closest_distance(pos)[2])
    sep = metrics.min_separation(np.arange(4.0), pos)
    assert sep.distance_m == pytest.approx(np.sqrt(3.0)) and sep.pair == (0, 1)


def test_plots_of_a_large_team_draw_the_closest_pair_not_every_pair(tmp_path):
    """500 UAVs: 124 750 pairs would be as many lines (and legend entries)."""
    from mjdmpc import plots

    rng = np.random.default_rng(1)
    t = np.linspace(0, 10, 50)
    arrays = {"fine_t": t, "fine_positions": rng.normal(size=(50, 500, 3)) * 30}
    arrays["goals"] = arrays["fine_positions"][-1]
    assert plots.distances(arrays, 2.0, tmp_path / "d.png").stat().st_size > 0
    assert plots.trajectories(arrays, tmp_path / "t.png").stat().st_size > 0


def test_tilt_is_the_angle_of_the_body_z_axis_from_the_vertical():
    from controllers import kinematics

    rng = np.random.default_rng(4)
    states = np.zeros((50, 6))
    states[:, 3:6] = rng.uniform(-1.2, 1.2, (50, 3))
    body_z = np.array([kinematics.rotation_matrix(*s[3:6])[:, 2] for s in states])
    np.testing.assert_allclose(metrics.tilt(states), np.arccos(body_z[:, 2]), atol=1e-12)
    assert metrics.tilt(np.array([0, 0, 0, 0.3, 0, 2.0]))[()] == pytest.approx(0.3)


def test_prediction_error_is_the_distance_from_the_first_predicted_point_to_the_next_state():
    rng = np.random.default_rng(5)
    states = rng.normal(size=(4, 2, 6))  # K + 1 = 4 states of 2 UAVs
    predictions = np.repeat(states[1:, :, None, :3], 3, axis=2)  # (K, n, H, 3), exact
    offset = np.array([0.3, -0.4, 0.0])  # 0.5 m
    predictions[1, 0, 0] += offset
    e = metrics.prediction_errors(predictions, states)
    expected = np.zeros((3, 2))
    expected[1, 0] = 0.5
    np.testing.assert_allclose(e, expected, atol=1e-15)
    assert metrics.error_stats(e)["max"] == pytest.approx(0.5)
    assert metrics.error_stats(np.zeros(0))["median"] is None
    assert metrics.prediction_errors(np.zeros((0, 2, 0, 3)), states[:1]).shape == (0, 2)


def test_the_kinematic_plant_flies_exactly_what_the_controller_predicts():
    from mjdmpc import runner, scenario

    s = runner.execute(runner.RunRequest(scenario.load("paper-2"), t_max=3.0), progress=False)
    summary = s.summary()
    assert summary["prediction_error_m"]["max"] < 1e-9
    assert summary["D_margin_m"] == s.params.D_margin
