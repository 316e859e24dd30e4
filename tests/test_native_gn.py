"""The compiled Gauss-Newton solver against the Python one, the CasADi formulation and IPOPT."""

import itertools

import casadi as ca
import numpy as np
import pytest

from controllers.mpc import formulation
from controllers.mpc.agent_problem import AgentProblem
from controllers.parameters import VehicleLimits
from controllers.solvers import gauss_newton_native, native
from controllers.solvers.gauss_newton_native import NativeGaussNewton
from controllers.solvers.nlp import Solver
from mjdmpc import presets
from tests.test_gauss_newton import assert_local_minimum, box_problem_params, random_case

LIMITS = VehicleLimits()


def batch(params, n_neighbours, count, seed):
    rng = np.random.default_rng(seed)
    cases = [random_case(rng, params, n_neighbours) for _ in range(count)]
    x0, goal, u_prev = (np.array([c[i] for c in cases]) for i in range(3))
    bounds = [formulation.move_bounds(u, params, LIMITS) for u in u_prev]
    lb, ub = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    return x0, goal, u_prev, lb, ub, [c[3] for c in cases]


@pytest.mark.parametrize("preset", sorted(presets.PRESETS))
@pytest.mark.parametrize("n_neighbours", [0, 4])
def test_native_solver_takes_the_python_solvers_iterates(preset, n_neighbours):
    """Without its finishing stage it is the same algorithm with the same constants: the same
    points to rounding (1e-8) and the same verdict (converged or handed over) on random
    problems; the cost it reports is the CasADi formulation's ||r||^2 at its point (the C
    assembly of eq. 18 checked independently)."""
    p = box_problem_params(preset)
    python = AgentProblem(p, LIMITS, n_neighbours, solver=Solver.GAUSS_NEWTON)
    x0, goal, u_prev, lb, ub, others = batch(p, n_neighbours, 100, seed=12)
    solver = NativeGaussNewton(p, finish_max_iter=0, second_max_iter=0)
    sol = solver.solve(x0, goal, u_prev, lb, ub, u_prev, others)
    same_verdict = 0
    for i in range(len(x0)):
        pv = python._parameter_vector(x0[i], goal[i], u_prev[i], others[i])
        ref = python._solvers(x0[i]).fast.solve(u_prev[i], pv, lb[i], ub[i])
        np.testing.assert_allclose(sol.x[i], ref.x, atol=1e-8)
        same_verdict += ref.success == sol.success[i]
        f = python.cost(x0[i], goal[i], u_prev[i], others[i], sol.x[i])
        assert sol.cost[i] == pytest.approx(f, rel=1e-10, abs=1e-12)
    assert same_verdict >= 98
    assert np.all(sol.time_s > 0) and np.all(sol.iterations >= 1)


def test_native_solver_agrees_with_ipopt_and_stops_at_local_minima():
    """Against the reference directly (as tests/test_gauss_newton.py does for Python)."""
    p = box_problem_params("safe")
    ref = AgentProblem(p, LIMITS, 4, solver=Solver.IPOPT)
    x0, goal, u_prev, lb, ub, others = batch(p, 4, 100, seed=13)
    sol = NativeGaussNewton(p).solve(x0, goal, u_prev, lb, ub, u_prev, others)
    rng = np.random.default_rng(0)
    agree = 0
    for i in range(len(x0)):
        b = ref.solve(x0[i], goal[i], u_prev[i], others[i])
        agree += np.max(np.abs(sol.x[i] - b.moves[0])) <= 1e-5
        if sol.success[i]:
            assert_local_minimum(ref, x0[i], goal[i], u_prev[i], others[i], sol.x[i], rng)
    assert agree >= 85


@pytest.mark.parametrize("preset", sorted(presets.PRESETS))
def test_the_finishing_stage_reaches_ipopts_point_where_gauss_newton_stops_short(preset):
    """Of 1000 random problems with four neighbours, those where Gauss-Newton stops
    unconverged (a collision term about to switch on): the finishing stage converges on at
    least 80 % of them, each time to the point IPOPT reaches from the same iterate (1e-5) and
    a local minimum; where Gauss-Newton converged it changes nothing."""
    p = box_problem_params(preset)
    x0, goal, u_prev, lb, ub, others = batch(p, 4, 1000, seed=21)
    plain = NativeGaussNewton(p, finish_max_iter=0, second_max_iter=0)
    plain = plain.solve(x0, goal, u_prev, lb, ub, u_prev, others)
    full = NativeGaussNewton(p).solve(x0, goal, u_prev, lb, ub, u_prev, others)
    assert np.array_equal(full.x[plain.success], plain.x[plain.success])
    ref = AgentProblem(p, LIMITS, 4, solver=Solver.IPOPT)
    short = np.flatnonzero(~plain.success)
    assert len(short) >= 3  # the case exists in this sample
    finished = [i for i in short if full.success[i]]
    assert len(finished) >= 0.8 * len(short)
    rng = np.random.default_rng(1)
    for i in finished:
        b = ref.refine(x0[i], goal[i], u_prev[i], others[i], plain.x[i])
        np.testing.assert_allclose(full.x[i], b.moves[0], atol=1e-5)
        assert_local_minimum(ref, x0[i], goal[i], u_prev[i], others[i], full.x[i], rng)


def test_the_second_order_stage_finishes_what_the_finishing_stage_leaves_to_ipopt(monkeypatch):
    """The solves Gauss-Newton and the finishing stage leave unconverged in a flight (MuJoCo's
    paper-5, the safe preset: large tracking residuals, where Gauss-Newton steps to and fro
    across the minimum): the second-order stage converges on each, at the point IPOPT reaches
    from the same iterate (1e-5); the flight, without a hand-over to IPOPT then, keeps its
    flight time and its closest approach (1e-6 m)."""
    from mjdmpc import runner
    from mjdmpc.scenario import paper_scenario

    stalled = []
    solve = NativeGaussNewton.solve

    def capturing(self, x0, goal, u_prev, lb, ub, guess, rows, yaw=None):
        out = solve(self, x0, goal, u_prev, lb, ub, guess, rows, yaw)
        at = np.concatenate([[0], np.cumsum(rows.counts)])
        for i in np.flatnonzero(~out.success):
            problem = (x0[i], goal[i], u_prev[i], lb[i], ub[i], guess[i])
            stalled.append((*problem, rows.rows[at[i] : at[i + 1]].copy(), yaw[i], out.x[i]))
        return out

    req = runner.RunRequest(paper_scenario(5), plant="mujoco", t_max=40.0)
    with monkeypatch.context() as m:
        m.setattr(gauss_newton_native, "SECOND_MAX_ITER", 0)
        m.setattr(NativeGaussNewton, "solve", capturing)
        before = runner.execute(req, progress=False).summary()
    assert len(stalled) == before["reference_solves"] >= 3
    params, limits = req.parameters()
    solver = NativeGaussNewton(params)
    for x0, goal, u_prev, lb, ub, guess, rows, yaw, last in stalled:
        one = [a[None] for a in (x0, goal, u_prev, lb, ub, guess)]
        sol = solver.solve(*one, [rows], np.array([yaw]))
        assert sol.success[0]
        ref = AgentProblem(params, limits, len(rows), solver=Solver.IPOPT)
        b = ref.refine(x0, goal, u_prev, rows, last, yaw_weight=yaw)
        assert b.outcome.success
        np.testing.assert_allclose(sol.x[0], b.moves[0], atol=1e-5)
    after = runner.execute(req, progress=False).summary()
    assert after["reference_solves"] == 0
    assert after["flight_time_s"] == pytest.approx(before["flight_time_s"], abs=1e-9)
    assert after["min_separation_m"] == pytest.approx(before["min_separation_m"], abs=1e-6)


def test_screening_the_neighbour_terms_keeps_the_arithmetic():
    """The solver evaluates only the neighbour terms that can be non-zero near where it listed
    them (two lists: within the radius, and within SCREEN_WIDE times it, kept through the
    multiplier updates): on 300 problems of 12 neighbours each, with half-planes (rows as the
    team builds them) and without, near the origin and 5 km from it, every result is the same
    bit for bit as with every term evaluated (screen_radius 0), over several radii."""
    safe = presets.get("safe").mpc
    for p, far in itertools.product((box_problem_params("safe"), safe), (0.0, 5e3)):
        planes = p is safe
        x0, goal, u_prev, lb, ub, others = batch(p, 12, 300, seed=31)
        x0, goal = x0 + [far, 0, 0, 0, 0, 0], goal + [far, 0, 0]
        others = [o + [far, 0, 0] for o in others]
        if planes:
            own = formulation.predict_positions(x0, u_prev, p)
            others = [
                np.concatenate([o[:, : p.N_D], formulation.separation_planes(a, o, p)], axis=-1)
                for a, o in zip(own, others, strict=True)
            ]
        full = NativeGaussNewton(p, screen_radius=0.0).solve(
            x0, goal, u_prev, lb, ub, u_prev, others
        )
        for radius in (0.01, 0.2, 1.0):
            sol = NativeGaussNewton(p, screen_radius=radius).solve(
                x0, goal, u_prev, lb, ub, u_prev, others
            )
            for name in ("x", "success", "iterations", "cost", "violation"):
                assert np.array_equal(getattr(sol, name), getattr(full, name)), (radius, name)


def test_a_batch_of_mixed_neighbour_counts_equals_each_problem_alone():
    """Agents with 0, 1, 4 and 20 neighbours in one call, over two threads: each result is
    bit-identical to solving that agent alone on one thread."""
    p = box_problem_params("safe")
    rng = np.random.default_rng(5)
    cases = [random_case(rng, p, k) for k in (0, 1, 4, 20, 4, 0, 1, 20, 3)]
    x0, goal, u_prev = (np.array([c[i] for c in cases]) for i in range(3))
    bounds = [formulation.move_bounds(u, p, LIMITS) for u in u_prev]
    lb, ub = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    others = [c[3] for c in cases]
    together = NativeGaussNewton(p, threads=2, adaptive_threads=False).solve(
        x0, goal, u_prev, lb, ub, u_prev, others
    )
    alone = NativeGaussNewton(p, threads=1)
    for i in range(len(cases)):
        s = alone.solve(x0[i : i + 1], goal[i : i + 1], u_prev[i : i + 1], lb[i : i + 1],
                        ub[i : i + 1], u_prev[i : i + 1], [others[i]])  # fmt: skip
        assert np.array_equal(s.x[0], together.x[i])
        assert s.success[0] == together.success[i]


def test_an_agent_does_not_take_the_prediction_the_agent_before_it_ended_on():
    """The solver keeps a prediction with the move it was made at, for the agent it solves.
    Each agent of a batch (one thread, one after another, with half-planes) starts from the
    move the agent before it ended on, in another state: each gets the result of its problem
    solved alone, bit for bit."""
    p = presets.get("safe").mpc
    x0, goal, u_prev, lb, ub, others = batch(p, 4, 6, seed=41)
    u_prev[:], lb[:], ub[:] = u_prev[0], lb[0], ub[0]  # the same move bounds for all
    own = formulation.predict_positions(x0, u_prev, p)
    others = [
        np.concatenate([o[:, : p.N_D], formulation.separation_planes(a, o, p)], axis=-1)
        for a, o in zip(own, others, strict=True)
    ]
    solver = NativeGaussNewton(p, threads=1)

    def alone(i, guess):
        one = slice(i, i + 1)
        return solver.solve(x0[one], goal[one], u_prev[one], lb[one], ub[one], guess[None],
                            [others[i]])  # fmt: skip

    guess, solos = [u_prev[0]], []
    for i in range(len(x0)):
        solos.append(alone(i, guess[-1]))
        guess.append(solos[-1].x[0])
    together = solver.solve(x0, goal, u_prev, lb, ub, np.array(guess[:-1]), others)
    assert len({tuple(x) for x in together.x}) == len(x0)  # other problems, other answers
    for i, s in enumerate(solos):
        for name in ("x", "success", "iterations", "cost", "violation"):
            assert np.array_equal(getattr(s, name)[0], getattr(together, name)[i]), (i, name)


@pytest.mark.parametrize("preset", sorted(presets.PRESETS))
def test_native_prediction_is_the_formulations(preset):
    p = box_problem_params(preset)
    rng = np.random.default_rng(3)
    x0 = np.c_[rng.uniform(-5, 5, (20, 3)), rng.uniform(-0.3, 0.3, (20, 3))]
    u = rng.uniform(-1, 1, (20, 6)) * LIMITS.u_max
    np.testing.assert_allclose(
        NativeGaussNewton(p).predict(x0, u),
        formulation.predict_positions(x0, u[:, None], p),
        atol=1e-12,
    )


def test_native_solver_refuses_several_moves():
    with pytest.raises(ValueError, match="N_c must be 1, got 2"):
        NativeGaussNewton(presets.get("safe").centralized)


def test_a_failed_build_raises_with_the_compilers_message(tmp_path, monkeypatch):
    monkeypatch.setenv("MJDMPC_CACHE", str(tmp_path))
    with pytest.raises(native.CompilerError, match="failed on broken") as e:
        native.load("broken", "int f(void) { return undeclared; }\n")
    assert "undeclared" in str(e.value)


def test_no_compiler_is_a_clear_error(monkeypatch):
    native.compiler.cache_clear()
    monkeypatch.setattr(native.shutil, "which", lambda name: None)
    try:
        with pytest.raises(native.CompilerError, match="no C compiler found"):
            native.compiler()
    finally:
        native.compiler.cache_clear()


def test_the_cache_builds_once(tmp_path, monkeypatch):
    monkeypatch.setenv("MJDMPC_CACHE", str(tmp_path))
    src = "int mjd_answer(void) { return 42; }\n"
    assert native.load("answer", src).mjd_answer() == 42
    built = sorted(tmp_path.glob("*.so"))  # beside it: the build's lock file
    assert len(built) == 1
    mtime = built[0].stat().st_mtime_ns
    assert native.load("answer", src).mjd_answer() == 42
    assert sorted(tmp_path.glob("*.so")) == built and built[0].stat().st_mtime_ns == mtime


def test_a_generated_library_is_found_without_generating_its_c_again(tmp_path, monkeypatch):
    """The index names the library from what its generation depends on: the same inputs load
    it without calling the functions' builder; other arguments, or other Python sources,
    generate again (and find the same library where the C is the same); an index whose
    library is gone builds it again."""
    monkeypatch.setenv("MJDMPC_CACHE", str(tmp_path))
    made = []

    def functions():
        made.append(1)
        x = ca.SX.sym("x")
        return [ca.Function("t_square", [x], [x * x])]

    src = "int t_answer(void) { return 42; }\n"

    def load(built_from=(1,)):
        lib = native.load_generated("gen", functions, src, "t_gen", built_from=built_from)
        return lib.t_answer()

    assert load() == 42 and len(made) == 1
    assert load() == 42 and len(made) == 1  # the index: nothing generated
    assert load((2,)) == 42 and len(made) == 2  # other arguments: generated, the same C
    assert len(list(tmp_path.glob("*.so"))) == 1 and len(list(tmp_path.glob("*.key"))) == 2
    inputs = native._generation_inputs()
    monkeypatch.setattr(native, "_generation_inputs", lambda: ("other sources", *inputs[1:]))
    assert load() == 42 and len(made) == 3
    for built in tmp_path.glob("*.so"):
        built.unlink()
    assert load() == 42 and len(made) == 4 and len(list(tmp_path.glob("*.so"))) == 1


@pytest.mark.parametrize("cls", ["distributed", "decentralized"])
def test_teams_take_the_same_inputs_from_the_compiled_and_the_python_solver(cls):
    """Ten closed-loop steps of paper-5 (safe preset), batched C against per-agent Python."""
    from controllers.mpc.decentralized import DecentralizedMPC
    from controllers.mpc.distributed import DistributedMPC
    from mjdmpc.scenario import paper_scenario
    from mjdmpc.sim.plant import KinematicPlant

    ctrl_cls = DistributedMPC if cls == "distributed" else DecentralizedMPC
    s = paper_scenario(5)
    p = presets.get("safe")
    inputs = []
    for solver in (Solver.GAUSS_NEWTON, Solver.NATIVE):
        ctrl = ctrl_cls(s.goals, box_problem_params("safe"), p.limits, solver=solver)
        plant = KinematicPlant(s.initial_state(), p.mpc.T_c)
        state, us = plant.reset(), []
        for _ in range(10):
            step = ctrl.step(state)
            us.append(step.u)
            state = plant.step(step.u).state
        inputs.append(np.array(us))
    np.testing.assert_allclose(inputs[0], inputs[1], atol=1e-8)


def test_an_unwritable_cache_is_a_compiler_error_naming_it(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    monkeypatch.setenv("MJDMPC_CACHE", str(blocker / "cache"))
    with pytest.raises(native.CompilerError, match="set \\$MJDMPC_CACHE"):
        native.load("answer", "int mjd_answer(void) { return 42; }\n")


def test_without_a_compiler_auto_falls_back_to_python_with_a_warning(monkeypatch):
    from controllers.mpc.distributed import DistributedMPC

    def no_compiler(*args):
        raise native.CompilerError("no C compiler found (test)")

    monkeypatch.setattr(gauss_newton_native, "_library", no_compiler)
    goals = np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 5.0]])
    with pytest.warns(UserWarning, match="compiled solver is unavailable"):
        ctrl = DistributedMPC(goals)
    assert ctrl.native is None
    with pytest.raises(native.CompilerError):
        DistributedMPC(goals, solver=Solver.NATIVE)
    step = ctrl.step(np.zeros((2, 6)))
    assert step.failures == 0 and np.all(np.isfinite(step.u))


def test_a_compiler_without_openmp_builds_the_solver_serially(tmp_path, monkeypatch):
    """As Apple's clang would: the OpenMP flag is refused, the build is retried without it
    and the solver gives the same answer on one thread."""
    from controllers.solvers import gauss_newton_native

    monkeypatch.setenv("MJDMPC_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "OPENMP_FLAG", "-fno-such-flag-here")
    gauss_newton_native._library.cache_clear()
    p = presets.get("paper").mpc
    try:
        serial = NativeGaussNewton(p, threads=2, adaptive_threads=False)
        x0, goal, u_prev, lb, ub, others = batch(p, 4, 20, seed=3)
        a = serial.solve(x0, goal, u_prev, lb, ub, u_prev, others)
    finally:
        gauss_newton_native._library.cache_clear()
    b = NativeGaussNewton(p, threads=1).solve(x0, goal, u_prev, lb, ub, u_prev, others)
    assert np.array_equal(a.x, b.x)


def test_a_batch_runs_on_the_threads_its_work_pays_for():
    """One thread below PARALLEL_MIN_WORK; above it every thread on a quiet machine; on a
    busy one only the CPUs the others leave free (at least one) below LOADED_MIN_WORK."""
    small, medium = (
        gauss_newton_native.PARALLEL_MIN_WORK / 2,
        gauss_newton_native.LOADED_MIN_WORK / 2,
    )
    large = 2 * gauss_newton_native.LOADED_MIN_WORK
    assert gauss_newton_native.batch_threads(small, 4, busy=0, cpus=4) == 1
    assert gauss_newton_native.batch_threads(medium, 4, busy=0, cpus=4) == 4
    assert gauss_newton_native.batch_threads(medium, 4, busy=2, cpus=4) == 2
    assert gauss_newton_native.batch_threads(medium, 4, busy=7, cpus=4) == 1
    assert gauss_newton_native.batch_threads(large, 4, busy=7, cpus=4) == 4
    assert gauss_newton_native.batch_threads(medium, 4, busy=None, cpus=4) == 4
    assert gauss_newton_native.batch_threads(large, 1, busy=0, cpus=4) == 1
    p = presets.get("safe").mpc
    solver = NativeGaussNewton(p, threads=2)
    assert solver.threads_for(5, 20) == 1  # paper-5: one thread, whatever the load
    assert NativeGaussNewton(p, threads=2, adaptive_threads=False).threads_for(5, 20) == 2


def test_others_running_counts_a_busy_process_beside_this_one():
    import subprocess
    import sys
    import time

    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.2)
        seen = [gauss_newton_native.others_running() for _ in range(20)]
    finally:
        busy.kill()
        busy.wait()
    assert all(s is not None for s in seen)
    assert max(seen) >= 1


def _generated(lib, name, n_res):
    """Calls the CasADi-generated ``name`` of the agent library on (x0, u): its n_res
    outputs, with the sizes its _work function gives."""
    import ctypes

    cint = ctypes.c_longlong  # casadi_int
    sizes = [cint() for _ in range(4)]
    getattr(lib, f"{name}_work")(*(ctypes.byref(s) for s in sizes))
    sz_arg, sz_res, sz_iw, sz_w = (s.value for s in sizes)

    def call(x0, u, out_sizes):
        outs = [np.zeros(k) for k in out_sizes]
        arg = (ctypes.c_void_p * max(sz_arg, 2))()
        res = (ctypes.c_void_p * max(sz_res, n_res))()
        arg[0], arg[1] = x0.ctypes.data, u.ctypes.data
        for i, o in enumerate(outs):
            res[i] = o.ctypes.data
        iw = (cint * max(sz_iw, 1))()
        w = (ctypes.c_double * max(sz_w, 1))()
        assert getattr(lib, name)(arg, res, iw, w, 0) == 0
        return outs

    return call


def test_the_prediction_with_derivatives_gives_the_same_positions_and_attitudes_to_the_bit():
    """The solver keeps a prediction with its move and takes the positions and attitudes of
    either generated function (mjd_pred, mjd_pred_sens) for the other's: they must agree to the
    bit on any state and move."""
    p = box_problem_params("safe")
    horizon = max(p.N_p, p.N_D)
    lib = gauss_newton_native._library(p.T_c, horizon)
    pred = _generated(lib, "mjd_pred", 2)
    sens = _generated(lib, "mjd_pred_sens", 4)
    rng = np.random.default_rng(3)
    for _ in range(200):
        x0 = np.concatenate([rng.uniform(-30, 30, 3), rng.uniform(-1.2, 1.2, 3)])
        u = np.concatenate([rng.uniform(-2.5, 2.5, 3), rng.uniform(-0.5, 0.5, 3)])
        pos, att = pred(x0, u, [3 * horizon, 2 * horizon])
        pos_s, _, att_s, _ = sens(x0, u, [3 * horizon, 18 * horizon, 2 * horizon, 12 * horizon])
        assert np.all(np.isfinite(pos)) and np.any(pos != 0.0) and np.any(att != 0.0)
        np.testing.assert_array_equal(pos, pos_s)
        np.testing.assert_array_equal(att, att_s)
