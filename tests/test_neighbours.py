"""Neighbour pruning never drops an agent that could come within D in the look-ahead."""

import dataclasses

import numpy as np
import pytest

from controllers.mpc import formulation, neighbours
from controllers.mpc.distributed import SLOT_CAP, DistributedMPC, PredictionMessage
from controllers.parameters import MPCParameters, VehicleLimits
from mjdmpc import presets
from tests.test_gauss_newton import box_problem_params, random_case


def test_grid_search_equals_all_pairs():
    rng = np.random.default_rng(4)
    points = rng.uniform(-30, 30, (300, 3))
    radius = 7.5
    found = neighbours.neighbours_within(points, radius)
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    for i in range(len(points)):
        expected = np.flatnonzero((d[i] <= radius) & (np.arange(len(points)) != i))
        np.testing.assert_array_equal(found[i], expected)


@pytest.mark.parametrize("preset", sorted(presets.PRESETS))
def test_radius_is_the_worst_case_closing_distance(preset):
    p, lim = presets.get(preset).mpc, presets.get(preset).limits
    r = neighbours.pruning_radius(p, lim)
    v = np.sqrt(3) * lim.v_max
    assert r == pytest.approx(p.D_eff + p.right_hand + 2 * v * p.T_c * (p.N_D + 1))


def head_on(gap, params):
    """Two agents flying at each other at full speed, their first predicted positions `gap`
    apart (the distance the pruning measures)."""
    v = VehicleLimits().v_max * np.sqrt(3)
    k = np.arange(1, params.horizon + 1)[:, None] * params.T_c
    mine = np.hstack([v * k, 0 * k, 0 * k])
    theirs = np.hstack([gap + 2 * v * params.T_c - v * k, 0 * k, 0 * k])
    return mine, theirs


@pytest.mark.parametrize("inside", [True, False])
def test_an_agent_just_inside_the_radius_is_kept_and_one_just_outside_is_dropped(inside):
    p = presets.get("safe").mpc
    r = neighbours.pruning_radius(p, VehicleLimits())
    gap = r - 0.01 if inside else r + 0.01
    mine, theirs = head_on(gap, p)
    near = neighbours.neighbours_within(np.array([mine[0], theirs[0]]), r)
    assert (1 in near[0]) is inside
    if not inside:  # what was dropped could not have come within D_eff in the look-ahead
        closest = np.linalg.norm(mine[: p.N_D] - theirs[: p.N_D], axis=1).min()
        assert closest > p.D_eff + p.right_hand


def test_pruned_far_agents_change_nothing():
    """Far-apart teams: with or without the far agents in the problem, the same inputs."""
    p = MPCParameters()
    goals = np.array([[10.0, 0, 0], [500.0, 0, 0], [0, 500.0, 0]])
    state = np.zeros((3, 6))
    state[1, 0], state[2, 1] = 490.0, 490.0
    ctrl = DistributedMPC(goals, p)
    step = ctrl.step(state)
    alone = DistributedMPC(goals[:1], p).step(state[:1])
    np.testing.assert_allclose(step.u[0], alone.u[0], atol=1e-12)


def test_large_teams_get_only_the_slots_they_need():
    n = SLOT_CAP + 10
    goals = np.zeros((n, 3))
    goals[:, 0] = 100.0 * np.arange(n)
    ctrl = DistributedMPC(goals, MPCParameters())
    agent = ctrl.agents[0]
    agent.begin_step(np.zeros(6))
    close = [PredictionMessage(j, np.full((agent.params.horizon, 3), 1.0 * j)) for j in (1, 2)]
    agent.iterate(close)
    assert set(ctrl.problems._built) == {SLOT_CAP}


@pytest.mark.parametrize("preset", sorted(presets.PRESETS))
def test_move_box_reach_bounds_how_far_a_move_of_the_box_moves_the_path(preset):
    """Random states (roll and pitch up to 1.3 rad, any yaw), random pairs of extreme moves
    in the same box: the predicted paths never differ by more than the estimate at that
    pitch (the reach without its safety factor), which is infinite near +-90 deg."""
    from controllers.mpc import formulation

    p, lim = presets.get(preset).mpc, presets.get(preset).limits
    rng = np.random.default_rng(8)
    worst, finite = 0.0, 0
    for _ in range(600):
        x0 = np.r_[rng.uniform(-5, 5, 3), rng.uniform(-1.3, 1.3, 2), rng.uniform(-3, 3)]
        estimate = neighbours.move_box_reach(p, lim, x0[4]) / neighbours.REACH_SAFETY
        if not np.isfinite(estimate):
            continue
        finite += 1
        u_prev = rng.uniform(-1, 1, 6) * lim.u_max
        lb, ub = formulation.move_bounds(u_prev, p, lim)
        corners = rng.integers(0, 2, (2, 6))  # the extreme moves: opposite corners mostly
        moves = np.where(corners, ub, lb)[:, None, :]
        a, b = formulation.predict_positions(np.array([x0, x0]), moves, p)
        worst = max(worst, float(np.linalg.norm(a - b, axis=-1).max()) / estimate)
    assert finite > 300 and 0.3 < worst <= 1.0
    assert neighbours.move_box_reach(p, lim, 1.45) == np.inf


def test_the_ipopt_finish_of_a_large_team_keeps_only_the_neighbours_it_can_reach():
    """A team of 20 (no fixed slots): an agent with 3 neighbours close and 30 far from its
    path. The IPOPT finish builds a problem with the smallest slot count and reaches the same
    point as IPOPT given every row (the far ones cannot enter the collision term)."""
    from controllers.mpc import formulation
    from controllers.mpc.distributed import AgentRequest

    preset = presets.get("safe")
    p, lim = box_problem_params("safe"), preset.limits  # position rows: the collision term
    ctrl = DistributedMPC(np.zeros((20, 3)), p, lim)
    rng = np.random.default_rng(6)
    state = np.r_[0.0, 0.0, 5.0, 0.05, -0.1, 0.2]
    u_prev = np.array([1.0, 0.5, 0.0, 0.01, 0.0, -0.01])
    path = formulation.predict_positions(state[None], u_prev[None, None], p)[0, : p.N_D]
    close = path[None] + rng.normal(0, 1.0, (3, 1, 3))
    offsets = rng.normal(size=(30, 1, 3))
    offsets *= rng.uniform(8, 30, (30, 1, 1)) / np.linalg.norm(offsets, axis=-1, keepdims=True)
    rows = np.concatenate([close, path[None] + offsets])
    request = AgentRequest(state, np.array([20.0, 0.0, 5.0]), u_prev, rows, None, None)
    finished = ctrl._finish(request, u_prev, 0.0)
    assert set(ctrl.problems._built) == {SLOT_CAP}
    full = ctrl.problems.get(len(rows)).refine(state, request.goal, u_prev, rows, u_prev)
    np.testing.assert_allclose(finished.moves, full.moves, atol=1e-6)


def random_team(rng, n, params):
    """n agents' shared paths in a 12 m box (moving up to 3 m/s, some pairs coincident at a
    step, so a plane has no direction there) and their right-hand shifts."""
    start = rng.uniform(0, 12, (n, 1, 3))
    v = rng.uniform(-3, 3, (n, 1, 3))
    steps = np.arange(1, params.horizon + 1)[None, :, None] * params.T_c
    shared = start + v * steps
    shared[1] = shared[0]  # one pair meets at every step
    shift = params.right_hand * formulation.left_unit(shared[:, 0], rng.uniform(0, 12, (n, 3)))
    return shared, shift


def all_pairs(n):
    mine, theirs = np.nonzero(~np.eye(n, dtype=bool))
    return mine, theirs


def test_the_compiled_pair_screen_equals_the_formulations_distance_change():
    """The change of each pair's distance is formulation.distance_change's; a pair is near
    where its closest predicted distance is under its first agent's radius."""
    p = presets.get("safe").mpc
    rng = np.random.default_rng(8)
    shared, _ = random_team(rng, 60, p)
    mine, theirs = all_pairs(60)
    radius = rng.uniform(1, 8, 60)
    change, near = neighbours.screen_pairs(shared, mine, theirs, radius, p)
    expected = formulation.distance_change(shared[mine, : p.N_D], shared[theirs, : p.N_D], p)
    np.testing.assert_array_equal(change, expected)
    assert (change == -1).any() and (change == 0).any() and (change == 1).any()
    gaps = np.linalg.norm(shared[mine, : p.N_D] - shared[theirs, : p.N_D], axis=-1)
    np.testing.assert_array_equal(near, gaps.min(axis=1) < radius[mine])
    assert near.any() and not near.all()


def test_the_gathered_pairs_are_numpys_counts_and_indices():
    """Per agent: some pair holding (change 0), some closing in (-1); the near pairs in order,
    with their agents, neighbours and changes; agents without pairs or without near ones too."""
    rng = np.random.default_rng(12)
    n = 40
    counts = rng.integers(0, 9, n)
    counts[[3, 17]] = 0
    offsets = np.concatenate([[0], np.cumsum(counts)])
    m = int(offsets[-1])
    theirs = rng.integers(0, n, m)
    change = rng.integers(-1, 2, m).astype(np.int8)
    near = rng.uniform(size=m) < 0.4
    near[offsets[5] : offsets[6]] = False
    holding, closes, at, near_theirs, near_change = neighbours.gather_pairs(
        offsets, theirs, change, near
    )
    mine = np.repeat(np.arange(n), counts)
    np.testing.assert_array_equal(holding, np.bincount(mine, change == 0, minlength=n) > 0)
    np.testing.assert_array_equal(closes, np.bincount(mine, change < 0, minlength=n) > 0)
    picked = np.flatnonzero(near)
    for got, expected in ((at, mine), (near_theirs, theirs), (near_change, change)):
        np.testing.assert_array_equal(got, expected[picked])
    assert holding.any() and not holding.all() and closes.any() and not closes.all()


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_the_pair_screen_and_rows_are_the_same_on_any_threads(threads, monkeypatch):
    """The pairs shared among threads (and the rows written into a kept buffer, larger than
    needed and holding an earlier call's rows): the same screen and the same rows, bit for bit,
    in pair order, as on one thread into a fresh array."""
    p = presets.get("safe").mpc
    rng = np.random.default_rng(10)
    n = 50
    shared, shift = random_team(rng, n, p)
    mine, theirs = all_pairs(n)
    radius, reach = rng.uniform(1, 8, n), rng.uniform(0.5, 4, n)

    def both():
        change, near = neighbours.screen_pairs(shared, mine, theirs, radius, p)
        rows, keep = neighbours.pair_rows(shared, mine, theirs, change, shift, reach, p, out)
        return change, near, rows.copy(), keep

    out = None
    one = both()
    monkeypatch.setattr(neighbours, "_pair_threads", lambda m, per_pair=0.0: threads)
    out = np.full((len(mine) + 7, p.N_D, 7), np.nan)
    neighbours.pair_rows(shared, mine[::-1], theirs[::-1], one[0][::-1], shift, reach, p, out)
    many = both()
    assert 0 < len(one[2]) < len(mine)
    for a, b in zip(one, many, strict=True):
        assert a.shape == b.shape and np.array_equal(a, b)


def test_pair_rows_write_only_into_a_buffer_that_fits():
    """A buffer too short, of another dtype or read-only is left as it is and the rows come in
    a fresh array, the same rows as without a buffer."""
    p = presets.get("safe").mpc
    rng = np.random.default_rng(11)
    shared, shift = random_team(rng, 20, p)
    mine, theirs = all_pairs(20)
    change = formulation.distance_change(shared[mine, : p.N_D], shared[theirs, : p.N_D], p)
    reach = rng.uniform(0.5, 4, 20)
    expected, keep = neighbours.pair_rows(shared, mine, theirs, change, shift, reach, p)
    frozen = np.zeros((len(mine), p.N_D, 7))
    frozen.flags.writeable = False
    for out in (
        np.zeros((len(mine) - 1, p.N_D, 7)),
        np.zeros((len(mine), p.N_D, 7), dtype=np.float32),
        frozen,
    ):
        before = out.copy()
        rows, k = neighbours.pair_rows(shared, mine, theirs, change, shift, reach, p, out)
        assert np.array_equal(rows, expected) and np.array_equal(k, keep)
        assert np.array_equal(out, before) and not np.shares_memory(rows, out)


@pytest.mark.parametrize("right_hand", [0.0, 0.2])
def test_the_compiled_pair_rows_are_the_formulations_planes_bit_for_bit(right_hand):
    """Rows: the neighbour's positions with the agent's shift, then formulation.pair_planes,
    bit for bit; which can matter: distributed._can_matter's answer."""
    from controllers.mpc.distributed import _can_matter

    p = dataclasses.replace(presets.get("safe").mpc, right_hand=right_hand)
    rng = np.random.default_rng(9)
    n = 40
    shared, shift = random_team(rng, n, p)
    mine, theirs = all_pairs(n)
    change = formulation.distance_change(shared[mine, : p.N_D], shared[theirs, : p.N_D], p)
    reach = rng.uniform(0.5, 4, n)
    rows, keep = neighbours.pair_rows(shared, mine, theirs, change, shift, reach, p)
    own, other = shared[mine, : p.N_D], shared[theirs, : p.N_D]
    planes = formulation.pair_planes(own, other, change < 0, p)
    expected = np.concatenate([other + shift[mine][:, None, :], planes], axis=-1)
    np.testing.assert_array_equal(keep, _can_matter(expected, own, reach[mine], p))
    assert keep.any() and not keep.all()
    assert np.array_equal(rows, expected[keep])


@pytest.mark.parametrize("spread_n", [300, 6000])
def test_the_compiled_grid_search_equals_the_numpy_one(spread_n):
    """The same lists, pairs exactly at the radius included (a lattice of spacing radius),
    crowds in one cell and points on both sides of the origin's cell boundaries; with 6000
    points spread wide the sparse points' lists are sorted by comparison, the crowd's through
    the bitmap."""
    rng = np.random.default_rng(12)
    lattice = np.stack(np.meshgrid(*[np.arange(-3, 4) * 2.5] * 3), axis=-1).reshape(-1, 3)
    crowd = rng.normal(0, 0.5, (200, 3))
    spread = rng.uniform(-40, 40, (300, 3)) * (spread_n / 300) ** (1 / 3)
    spread = np.concatenate([spread, rng.uniform(-40, 40, (spread_n - 300, 3)) * 20])
    points = np.concatenate([lattice, crowd, spread])
    for radius in (2.5, 7.0):
        compiled = neighbours.neighbours_within(points, radius)
        reference = neighbours._neighbours_numpy(points, radius)
        assert len(compiled) == len(reference)
        for a, b in zip(compiled, reference, strict=True):
            np.testing.assert_array_equal(a, b)
    assert len(neighbours.neighbours_within(lattice, 2.5)[171]) == 6  # the centre's 6 at 2.5 m


def test_a_team_holds_its_most_recent_problems_and_builds_a_given_up_one_the_same(monkeypatch):
    """At most PROBLEMS_KEPT slot counts are held (the least recently used given up); a
    problem built again solves the same request bit for bit, and the hand-overs of the given
    up ones still count."""
    from controllers.mpc import distributed
    from controllers.solvers.nlp import Solver

    monkeypatch.setattr(distributed, "PROBLEMS_KEPT", 2)
    p, lim = presets.get("paper").mpc, presets.get("paper").limits
    cache = distributed.ProblemCache(p, lim, 100, solver=Solver.IPOPT)
    rng = np.random.default_rng(3)
    x0, goal, u_prev, others = random_case(rng, p, 10)
    first = cache.get(10)
    a = first.refine(x0, goal, u_prev, others, u_prev)
    cache.get(20)
    cache.get(30)
    assert list(cache._built) == [24, 32] and cache.builds == 3
    again = cache.get(10)
    assert again is not first and list(cache._built) == [32, 16] and cache.builds == 4
    b = again.refine(x0, goal, u_prev, others, u_prev)
    assert np.array_equal(a.moves, b.moves)
    assert cache.reference_solves == 2


def test_a_problem_with_its_pitch_guard_built_counts_two_ipopt_solvers(monkeypatch):
    """The safe preset's agent problem builds a second IPOPT solver (with the pitch guard) for
    an agent near theta_max; the team's bound counts solvers, so it then holds one problem
    fewer."""
    import dataclasses

    from controllers.mpc import distributed, safe_parameters
    from controllers.solvers.nlp import Solver

    monkeypatch.setattr(distributed, "PROBLEMS_KEPT", 3)
    p = dataclasses.replace(presets.get("safe").mpc, separation=safe_parameters.Separation.PENALTY)
    cache = distributed.ProblemCache(p, presets.get("safe").limits, 100, solver=Solver.IPOPT)
    rng = np.random.default_rng(3)
    x0, goal, u_prev, others = random_case(rng, p, 10)
    level = cache.get(10)
    level.solve(x0, goal, u_prev, others)
    assert level.solvers_built == 1
    steep = np.r_[x0[:4], p.theta_max - 0.01, x0[5]]
    level.solve(steep, goal, u_prev, others)
    assert level.solvers_built == 2
    cache.get(20)
    assert list(cache._built) == [16, 24]
    cache.get(30)
    assert list(cache._built) == [24, 32]


def test_prepare_builds_every_slot_count_and_bounds_the_ipopt_hand_overs():
    """Before a run on the wall clock every problem a step can ask for is built, each IPOPT
    solve held to the given wall time; a hand-over out of time is a failed solve."""
    from controllers.mpc import distributed

    p, lim = presets.get("safe").params_for("distributed"), presets.get("safe").limits
    cache = distributed.ProblemCache(p, lim, 30)
    assert cache.slot_counts() == [16, 24, 32]
    assert distributed.ProblemCache(p, lim, 5).slot_counts() == [4]
    cache.prepare(1e-6)
    assert cache.builds == 3 and list(cache._built) == [16, 24, 32]
    built = cache.builds
    for k in (3, 16, 17, 30):
        cache.get(k)
    assert cache.builds == built  # nothing left to build inside a step
    rng = np.random.default_rng(3)
    x0, goal, u_prev, _ = random_case(rng, p, 0)
    out = cache.get(0).refine(x0, goal, u_prev, None, u_prev)
    assert not out.outcome.success and "time" in out.outcome.status.lower()


def test_a_run_held_to_the_wall_clock_prepares_its_controller_and_no_other(monkeypatch):
    """The runner builds the solvers before the first step where an observer holds the run to
    the wall clock (a paced MAVLink stream) or the plant is behind MAVLink, never otherwise."""
    from controllers.mpc import distributed
    from mjdmpc import runner, scenario
    from mjdmpc.mavlink.stream import RealtimePacer

    calls = []
    monkeypatch.setattr(
        distributed.DistributedMPC, "prepare", lambda self, realtime=True: calls.append(realtime)
    )
    req = runner.RunRequest(scenario.load("paper-2"), t_max=0.4)
    runner.execute(req, progress=False)
    assert calls == []
    runner.execute(req, progress=False, observers=[RealtimePacer(speed=100.0)])
    assert calls == [True]


@pytest.mark.parametrize("compiled", [True, False])
def test_pairs_within_are_every_pair_within_the_radius_once(compiled, monkeypatch):
    """Against all pairs, compiled and in numpy (points on a lattice at the radius too)."""
    if not compiled:
        monkeypatch.setattr(neighbours, "_screen_or_none", lambda: None)
    rng = np.random.default_rng(5)
    points = np.concatenate([rng.uniform(0, 10, (200, 3)), np.arange(4.0)[:, None] * [1.5, 0, 0]])
    i, j = neighbours.pairs_within(points, 1.5)
    assert np.all(i < j)
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    want = {(a, b) for a, b in zip(*np.nonzero(d <= 1.5), strict=True) if a < b}
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == want and len(i) == len(want)


def test_a_given_up_problem_is_freed_at_once_and_the_heap_trimmed(monkeypatch):
    """No reference cycle keeps a problem the team gave up (its IPOPT solvers are 20 to 50 MiB):
    with the cycle collector off it is gone as the team lets it go, and the C heap's freed
    pages are handed back then."""
    import gc
    import weakref

    from controllers.mpc import distributed
    from controllers.solvers import nlp

    trims = []
    monkeypatch.setattr(distributed, "PROBLEMS_KEPT", 1)
    monkeypatch.setattr(nlp, "release_freed_memory", lambda: trims.append(1))
    p, lim = presets.get("safe").params_for("distributed"), presets.get("safe").limits
    cache = distributed.ProblemCache(p, lim, 100)
    gc.collect()
    gc.disable()
    try:
        first = weakref.ref(cache.get(10))
        assert first() is not None and not trims
        cache.get(30)
        assert first() is None and trims == [1]
    finally:
        gc.enable()


@pytest.mark.parametrize("compiled", [True, False])
def test_the_flat_neighbour_arrays_are_the_neighbour_lists(compiled, monkeypatch):
    """neighbour_arrays' offsets and indices hold neighbours_within's lists, in order."""
    if not compiled:
        monkeypatch.setattr(neighbours, "_screen_or_none", lambda: None)
    rng = np.random.default_rng(8)
    points = np.concatenate([rng.uniform(0, 10, (150, 3)), [[50.0, 50.0, 50.0]]])  # one alone
    offsets, indices = neighbours.neighbour_arrays(points, 1.7)
    lists = neighbours.neighbours_within(points, 1.7)
    assert offsets.shape == (len(points) + 1,) and offsets[0] == 0
    for i, want in enumerate(lists):
        np.testing.assert_array_equal(indices[offsets[i] : offsets[i + 1]], want)
    assert offsets[-1] == len(indices) == sum(len(x) for x in lists)
