"""The centralized MPC's compiled interior-point solver against IPOPT, its reference."""

import ctypes

import casadi as ca
import numpy as np
import pytest

from controllers import kinematics
from controllers.mpc import centralized, formulation
from controllers.mpc.centralized import CentralizedMPC
from controllers.parameters import MPCParameters
from controllers.solvers import interior_point, native
from controllers.solvers.interior_point import InteriorPointSettings
from controllers.solvers.nlp import SolveOutcome, Solver
from controllers.solvers.team_problem import TeamInstance, TeamProblem, TeamStep
from mjdmpc import presets, runner
from mjdmpc.families import swap
from mjdmpc.scenario import paper_scenario

CASES = {
    "paper": presets.get("paper").params_for("centralized"),
    "safe": presets.get("safe").params_for("centralized"),
    "N_D>N_p": MPCParameters(N_p=3, N_c=2, N_D=5, D_margin=0.2, right_hand=0.1),
}
LIMITS = presets.get("safe").limits


def _casadi_terms(mpc: CentralizedMPC):
    """f, its gradient, g, its Jacobian and the Hessian of f + lam^T g of CentralizedMPC's
    own CasADi problem: the independent reference."""
    w, par, f, g = mpc.problem
    lam = ca.SX.sym("lam", g.numel())
    hess = ca.hessian(f + ca.dot(lam, g), w)[0]
    return ca.Function("ref", [w, par, lam], [f, ca.gradient(f, w), g, ca.jacobian(g, w), hess])


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("n", [1, 2, 4])
def test_the_compiled_problem_equals_casadis(case, n):
    rng = np.random.default_rng(n)
    params = CASES[case]
    goals = rng.uniform(-10, 10, (n, 3))
    mpc = CentralizedMPC(goals, params, LIMITS, solver=Solver.IPOPT)
    reference = _casadi_terms(mpc)
    team = TeamProblem(n, params, LIMITS)
    n_rate = mpc.problem[3].numel() - team.n_collisions  # CasADi's g: u_j - u_j-1, then pairs
    du = np.tile(LIMITS.du_max(params.T_c), n_rate // 6)
    for _ in range(3):
        x = rng.uniform(-1.0, 1.0, team.nx)
        pv = rng.uniform(-8.0, 8.0, mpc.problem[1].numel())
        lam_col = rng.normal(size=team.n_collisions)
        lam = np.concatenate([rng.normal(size=n_rate), lam_col])
        f, grad, g, jac, hess = (v.full() for v in reference(x, pv, lam))
        problem = team.at(TeamStep.from_parameters(pv, n))
        got_f, got_grad, got_c, got_a = problem.derivatives(x)
        rate, col = g.ravel()[:n_rate], g.ravel()[n_rate:] - params.D_eff**2
        tol = 1e-12
        assert got_f == pytest.approx(f.item(), rel=tol)
        np.testing.assert_allclose(got_grad, grad.ravel(), rtol=0, atol=tol * np.abs(grad).max())
        np.testing.assert_allclose(got_c, np.concatenate([du - rate, du + rate, col]), atol=1e-9)
        np.testing.assert_allclose(got_a, np.vstack([-jac[:n_rate], jac[:n_rate], jac[n_rate:]]))
        value, c = problem.values(x)
        assert value == got_f and np.array_equal(c, got_c)
        np.testing.assert_allclose(
            problem.hessian(x, 1.0, lam_col), hess, rtol=0, atol=tol * max(1.0, np.abs(hess).max())
        )


def _random_steps(rng, n, params, goals, count, spacing=4.0):
    """Seeded random steps of n UAVs at least ``spacing`` apart, flying, tilted a little."""
    steps = []
    while len(steps) < count:
        state = np.zeros((n, 6))
        state[:, :3] = rng.uniform(-6.0, 6.0, (n, 3)) + [0.0, 0.0, 10.0]
        gaps = np.linalg.norm(state[:, None, :3] - state[None, :, :3], axis=2)
        if np.min(gaps + np.eye(n) * 1e9) < spacing:
            continue
        state[:, 3:] = rng.normal(scale=0.1, size=(n, 3))
        u_prev = rng.uniform(-0.8, 0.8, (n, 6)) * LIMITS.u_max
        lbx, ubx = (b.ravel() for b in formulation.move_bounds(u_prev, params, LIMITS))
        shift = params.right_hand * formulation.left_unit(state[:, :3], goals)
        pv = np.concatenate([state.ravel(), goals.ravel(), u_prev.ravel(), shift.ravel()])
        guess = np.clip(np.tile(u_prev, (1, params.N_c)).ravel(), lbx, ubx)
        steps.append((guess, pv, lbx, ubx))
    return steps


def _agree_with_ipopt(n, params, limits, rng, count) -> int:
    """Solves ``count`` random steps with IPOPT and, where IPOPT converges, with the compiled
    solver: that converges too, to IPOPT's inputs within 1e-5. Returns how many IPOPT solved."""
    goals = rng.uniform(-10.0, 10.0, (n, 3)) + [0.0, 0.0, 15.0]
    mpc = CentralizedMPC(goals, params, limits, solver=Solver.IPOPT)
    team = TeamProblem(n, params, limits)
    solved = 0
    for guess, pv, lbx, ubx in _random_steps(rng, n, params, goals, count):
        ref = mpc._solvers["exact"][0].solve(guess, pv, lbx, ubx, mpc._lbg, mpc._ubg)
        if not ref.success:
            continue
        solved += 1
        fast = team.at(TeamStep.from_parameters(pv, n)).solve(guess, lbx, ubx)
        assert fast.success, fast.status
        np.testing.assert_allclose(fast.x, ref.x, rtol=0, atol=1e-5)
    return solved


@pytest.mark.parametrize("preset", ["paper", "safe"])
def test_the_compiled_solver_and_ipopt_agree_on_random_steps(preset):
    """Seeded random steps that IPOPT solves (some random states leave the hard collision
    constraints no feasible input: IPOPT reports them infeasible, and so are they for the
    compiled solver): the compiled solver converges on each, to the same inputs within 1e-5
    (both stop at a scaled KKT error of 1e-8; they differ by about 1e-7)."""
    p = presets.get(preset)
    rng = np.random.default_rng(11)
    assert _agree_with_ipopt(3, p.params_for("centralized"), p.limits, rng, 16) >= 10


@pytest.mark.parametrize(
    ("case", "n"),
    [("paper", 1), ("safe", 1), ("N_D>N_p", 3)],  # m = 0 (no pairs, N_c = 1); rate rows only
)
def test_one_uav_and_a_look_ahead_past_the_horizon_solve_as_ipopt(case, n):
    rng = np.random.default_rng(5)
    assert _agree_with_ipopt(n, CASES[case], LIMITS, rng, 6) >= 4


def test_a_non_finite_evaluation_ends_the_solve_as_failed():
    team = TeamProblem(2, CASES["paper"], LIMITS)
    pv = np.zeros(36)
    pv[12] = np.nan  # the first UAV's goal x
    problem = team.at(TeamStep.from_parameters(pv, 2))
    lbx, ubx = (
        b.ravel() for b in formulation.move_bounds(np.zeros((2, 6)), CASES["paper"], LIMITS)
    )
    out = problem.solve(np.zeros(12), lbx, ubx)
    assert (out.success, out.status) == (False, "evaluation failed")


@pytest.mark.parametrize("preset", ["paper", "safe"])
@pytest.mark.parametrize("n", [2, 5])
def test_the_compiled_solver_flies_ipopts_closed_loop(preset, n):
    """The compiled solver's acceptance criterion: the same flight time within one control step
    and the same minimum separation within 1 cm as the IPOPT reference."""
    summaries = []
    for solver in (Solver.IPOPT, Solver.NATIVE):
        req = runner.RunRequest(
            paper_scenario(n), runner.ControllerKind.CENTRALIZED, preset=preset, solver=solver
        )
        run = runner.execute(req, progress=False)
        assert run.error is None
        summaries.append(run.summary())
    ref, fast = summaries
    assert ref["reached"] and fast["reached"]
    T_c = presets.get(preset).params_for("centralized").T_c
    assert fast["flight_time_s"] == pytest.approx(ref["flight_time_s"], abs=T_c + 1e-9)
    assert fast["min_separation_m"] == pytest.approx(ref["min_separation_m"], abs=0.01)


def test_where_the_compiled_solver_does_not_converge_ipopt_solves_the_step(monkeypatch):
    p = presets.get("safe")
    scn = paper_scenario(3)
    params = p.params_for("centralized")
    reference = CentralizedMPC(scn.goals, params, p.limits, solver=Solver.IPOPT)
    mpc = CentralizedMPC(scn.goals, params, p.limits, solver=Solver.NATIVE)
    monkeypatch.setattr(centralized, "INTERIOR_POINT", InteriorPointSettings(max_iter=1))
    state = scn.initial_state()
    got, expected = mpc.step(state), reference.step(state)
    assert mpc.reference_solves == 1
    np.testing.assert_allclose(got.u, expected.u, atol=1e-9)
    assert got.failures == 0


def test_the_settings_reach_the_compiled_solver_in_order():
    params = CASES["paper"]
    team = TeamProblem(2, params, LIMITS)
    lib = team.lib
    assert lib.mjd_ipm_settings_count() == len(interior_point.as_array(InteriorPointSettings()))
    scn = paper_scenario(2)
    state = scn.initial_state()
    shift = np.zeros((2, 3))
    pv = np.concatenate([state.ravel(), scn.goals.ravel(), np.zeros(12), shift.ravel()])
    lbx, ubx = (b.ravel() for b in formulation.move_bounds(np.zeros((2, 6)), params, LIMITS))
    problem = team.at(TeamStep.from_parameters(pv, 2))
    out = problem.solve(np.zeros(12), lbx, ubx, InteriorPointSettings(max_iter=0))
    assert (out.success, out.iterations, out.status) == (False, 0, "maximum iterations")
    loose = problem.solve(np.zeros(12), lbx, ubx, InteriorPointSettings(tol=1e-3))
    tight = problem.solve(np.zeros(12), lbx, ubx)
    assert loose.success and tight.success and loose.iterations < tight.iterations


def test_bad_input_is_named():
    goals = np.zeros((2, 3))
    with pytest.raises(ValueError, match="solver must be Solver.AUTO, NATIVE or IPOPT .*GAUSS"):
        CentralizedMPC(goals, solver=Solver.GAUSS_NEWTON)
    team = TeamProblem(2, CASES["paper"], LIMITS)
    problem = team.at(TeamStep.from_parameters(np.zeros(36), 2))
    with pytest.raises(ValueError, match=r"of 2 UAVs must have shape \(36,\), got \(35,\)"):
        TeamStep.from_parameters(np.zeros(35), 2)
    with pytest.raises(ValueError, match=r"x must have shape \(12,\), got \(11,\)"):
        problem.values(np.zeros(11))
    with pytest.raises(ValueError, match=r"lam_col must have shape \(1,\), got \(2,\)"):
        problem.hessian(np.zeros(12), 1.0, np.zeros(2))
    lb, ub = -np.ones(12), np.ones(12)
    lb[3] = -np.inf
    with pytest.raises(ValueError, match=r"finite with lb < ub: lb\[3\] = -inf, ub\[3\] = 1.0"):
        problem.solve(np.zeros(12), lb, ub)
    with pytest.raises(ValueError, match=r"lb\[0\] = 1.0, ub\[0\] = 1.0"):
        problem.solve(np.zeros(12), np.ones(12), np.ones(12))
    with pytest.raises(ValueError, match="InteriorPointSettings.max_iter must be an integer >= 0"):
        InteriorPointSettings(max_iter=-1)
    with pytest.raises(
        ValueError, match=r"InteriorPointSettings.tol must be > 0 and finite, got nan"
    ):
        InteriorPointSettings(tol=float("nan"))
    with pytest.raises(ValueError, match=r"InteriorPointSettings.rho must be in \[0, 1\), got 1.0"):
        InteriorPointSettings(rho=1.0)


def test_without_a_compiler_it_warns_and_solves_with_ipopt(monkeypatch):
    def no_compiler(*args):
        raise native.CompilerError("no C compiler found")

    monkeypatch.setattr(centralized, "TeamProblem", no_compiler)
    monkeypatch.setattr(centralized, "CentralizedHessian", no_compiler)
    p = presets.get("safe")
    scn = paper_scenario(2)
    with pytest.warns(UserWarning, match="the compiled solver is unavailable, using IPOPT"):
        mpc = CentralizedMPC(scn.goals, p.params_for("centralized"), p.limits)  # and the Hessian
    assert mpc.team is None and mpc.solver is Solver.IPOPT
    step = mpc.step(scn.initial_state())
    assert step.failures == 0 and np.all(np.isfinite(step.u))
    with pytest.raises(native.CompilerError), pytest.warns(UserWarning, match="Hessian"):
        CentralizedMPC(scn.goals, p.params_for("centralized"), p.limits, solver=Solver.NATIVE)


def test_the_default_takes_the_compiled_solver_up_to_its_size_limits():
    p = presets.get("paper")
    params = p.params_for("centralized")
    rng = np.random.default_rng(3)
    small = CentralizedMPC(rng.uniform(-9, 9, (3, 3)), params, p.limits)
    assert small.solver is Solver.NATIVE and small.team is not None
    many = rng.uniform(-90, 90, (centralized.NATIVE_MAX_UAVS + 1, 3))
    assert CentralizedMPC(many, params, p.limits).solver is Solver.IPOPT
    long = MPCParameters(N_p=15, N_D=15, D_margin=0.2)  # H N_c = 15: too long to compile
    assert CentralizedMPC(many[:3], long, p.limits).solver is Solver.IPOPT
    assert CentralizedMPC(many[:3], params, p.limits, solver=Solver.IPOPT).team is None


def test_the_run_summary_counts_the_solves_handed_to_ipopt(monkeypatch):
    monkeypatch.setattr(centralized, "INTERIOR_POINT", InteriorPointSettings(max_iter=1))
    req = runner.RunRequest(paper_scenario(2), runner.ControllerKind.CENTRALIZED, t_max=1.0)
    s = runner.execute(req, progress=False).summary()
    assert s["steps"] == 5 and s["reference_solves"] == 5  # every step handed over
    req = runner.RunRequest(paper_scenario(2), runner.ControllerKind.DECENTRALIZED, t_max=1.0)
    assert isinstance(runner.execute(req, progress=False).summary()["reference_solves"], int)


@pytest.mark.parametrize("preset", ["paper", "safe"])
def test_the_reach_bounds_every_feasible_path_and_is_reached(preset):
    """No moves within the box and the rate bounds carry a UAV farther than its reach by step
    N_D (seeded random states, inputs and moves, checked on the prediction itself); a UAV
    flying level at the box's corner speed and holding it covers exactly that distance."""
    p = presets.get(preset)
    params, limits = p.params_for("centralized"), p.limits
    rng = np.random.default_rng(7)
    n, N_c, du = 64, params.N_c, limits.du_max(params.T_c)
    state = np.zeros((n, 6))
    state[:, :3] = rng.uniform(-5.0, 5.0, (n, 3))
    state[:, 3:] = rng.normal(scale=0.3, size=(n, 3))
    u_prev = rng.uniform(-1.0, 1.0, (n, 6)) * limits.u_max
    lbx, ubx = formulation.move_bounds(u_prev, params, limits)
    moves = np.empty((n, N_c, 6))
    moves[:, 0] = rng.uniform(lbx[:, :6], ubx[:, :6])
    for j in range(1, N_c):
        step = rng.uniform(-du, du, (n, 6))
        moves[:, j] = np.clip(moves[:, j - 1] + step, -limits.u_max, limits.u_max)
    reach = centralized.reach(lbx.ravel(), ubx.ravel(), params, limits)
    paths = formulation.predict_positions(state, moves, params)[:, : params.N_D]
    moved = np.linalg.norm(paths - state[:, None, :3], axis=2).max(axis=1)
    assert np.all(moved <= reach + 1e-12)
    corner = np.zeros((1, 6))
    corner[0, :3] = limits.v_max
    lb, ub = formulation.move_bounds(corner, params, limits)
    fastest = formulation.predict_positions(np.zeros((1, 6)), np.tile(corner, (1, N_c, 1)), params)
    exact = np.linalg.norm(fastest[0, params.N_D - 1])
    assert centralized.reach(lb.ravel(), ub.ravel(), params, limits)[0] == pytest.approx(exact)


def test_pairs_left_out_cannot_meet_and_leave_the_solution_unchanged():
    """Seeded random steps of six UAVs, some pairs far apart: the pairs ruled out keep D_eff
    at the solution of the problem without them, which is the full problem's solution."""
    p = presets.get("safe")
    params, limits = p.params_for("centralized"), p.limits
    rng = np.random.default_rng(4)
    n = 6
    goals = rng.uniform(-10.0, 10.0, (n, 3)) + [0.0, 0.0, 15.0]
    team = TeamProblem(n, params, limits)
    pair_index = np.triu_indices(n, 1)  # the pairs i < j in CentralizedMPC's order
    left_out = compared = 0
    for guess, pv, lbx, ubx in _random_steps(rng, n, params, goals, 8, spacing=3.0):
        step = TeamStep.from_parameters(pv, n)
        reach = centralized.reach(lbx, ubx, params, limits)
        pairs = centralized.pairs_that_can_meet(
            step.x0[:, :3], step.shift, reach, pair_index, params.D_eff
        )
        left_out += len(pair_index[0]) - len(pairs)
        full = team.at(step).solve(guess, lbx, ubx)
        pruned = team.at(step, pairs).solve(guess, lbx, ubx)
        if not (full.success and pruned.success):
            continue  # the hard constraints can leave a random step no feasible input
        compared += 1
        np.testing.assert_allclose(pruned.x, full.x, rtol=0, atol=1e-6)
        _, c = team.at(step).values(pruned.x)
        assert c.min() >= -1e-7  # every pair's rows hold, the rate rows too
    assert left_out > 0 and compared >= 4


def test_a_saddle_point_is_not_reported_as_converged():
    """paper-5 at rest, its pairs too far apart to meet in the look-ahead: every UAV holding
    its body rates at zero is a KKT point of a cost concave in them. The method stops there
    as a saddle (unconverged: IPOPT takes over), and IPOPT, from the same guess, finds moves
    of lower cost."""
    p = presets.get("safe")
    params, limits = p.params_for("centralized"), p.limits
    scn = paper_scenario(5)
    mpc = CentralizedMPC(scn.goals, params, limits, solver=Solver.NATIVE)
    state, u_prev = scn.initial_state(), np.zeros((5, 6))
    lbx, ubx = (b.ravel() for b in formulation.move_bounds(u_prev, params, limits))
    shift = params.right_hand * formulation.left_unit(state[:, :3], scn.goals)
    pv = np.concatenate([state.ravel(), scn.goals.ravel(), u_prev.ravel(), shift.ravel()])
    step = TeamStep.from_parameters(pv, 5)
    reach = centralized.reach(lbx, ubx, params, limits)
    pairs = centralized.pairs_that_can_meet(
        state[:, :3], shift, reach, mpc._pair_index, params.D_eff
    )
    assert len(pairs) == 0
    guess = np.clip(np.zeros(mpc.team.nx), lbx, ubx)
    out = mpc.team.at(step, pairs).solve(guess, lbx, ubx)
    assert (out.success, out.status) == (False, "saddle point")
    assert np.abs(out.x.reshape(5, params.N_c, 6)[:, :, 3:]).max() < 1e-6
    ref = mpc._solvers["exact"][0].solve(guess, pv, lbx, ubx, mpc._lbg, mpc._ubg)
    assert ref.success
    problem = mpc.team.at(step)
    assert problem.values(ref.x)[0] < problem.values(out.x)[0] - 1e-3


def test_bad_pairs_are_named():
    team = TeamProblem(3, CASES["paper"], LIMITS)
    step = TeamStep.from_parameters(np.zeros(54), 3)
    for bad in ([1, 0], [0, 3], [-1], [0.5]):
        with pytest.raises(ValueError, match=r"pairs must be increasing indices into the 3 pairs"):
            team.at(step, np.array(bad))
    assert team.at(step, np.array([], dtype=int)).m == team.n_rate


def _residuals(mpc: CentralizedMPC):
    """The stacked least-squares residuals r(w) of CentralizedMPC's cost (f = ||r||^2) and
    their Jacobian, from formulation's own functions: the Gauss-Newton model's reference."""
    w, par, _, _ = mpc.problem
    n, params = mpc.n, mpc.params
    nx_, nm = kinematics.NX, kinematics.NU * params.N_c
    x0 = ca.reshape(par[: nx_ * n], nx_, n)
    goal = ca.reshape(par[nx_ * n : (nx_ + 3) * n], 3, n)
    u_prev = ca.reshape(par[(nx_ + 3) * n : (nx_ + 3 + kinematics.NU) * n], kinematics.NU, n)
    r = []
    for i in range(n):
        moves = [w[i * nm + 6 * j : i * nm + 6 * j + 6] for j in range(params.N_c)]
        states = formulation.predict(x0[:, i], moves, params)
        r += [formulation.tracking_residual(states, goal[:, i], params)]
        r += [formulation.smoothness_residual(moves, u_prev[:, i], params)]
    r = ca.vertcat(*r)
    return ca.Function("residuals", [w, par], [r, ca.jacobian(r, w)])


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("n", [1, 3])
def test_the_gauss_newton_model_is_two_jt_j_of_the_cost_residuals(case, n):
    """hessian(..., gauss_newton=True) is 2 J^T J of the cost's residuals (CasADi's Jacobian
    of formulation's residuals), whatever the multipliers: positive semi-definite, where the
    exact Hessian at the same points has negative eigenvalues."""
    rng = np.random.default_rng(7 + n)
    params = CASES[case]
    goals = rng.uniform(-10, 10, (n, 3))
    mpc = CentralizedMPC(goals, params, LIMITS, solver=Solver.IPOPT)
    reference = _residuals(mpc)
    team = TeamProblem(n, params, LIMITS)
    lowest_exact = np.inf
    for _ in range(3):
        x = rng.uniform(-1.0, 1.0, team.nx)
        pv = rng.uniform(-8.0, 8.0, mpc.problem[1].numel())
        problem = team.at(TeamStep.from_parameters(pv, n))
        jac = reference(x, pv)[1].full()
        expected = 2.0 * jac.T @ jac
        for lam_col in (np.zeros(team.n_collisions), -rng.uniform(0, 5, team.n_collisions)):
            got = problem.hessian(x, 1.0, lam_col, gauss_newton=True)
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
        assert np.linalg.eigvalsh(got).min() >= -1e-9 * np.abs(got).max()
        exact = problem.hessian(x, 1.0, lam_col)
        lowest_exact = min(lowest_exact, np.linalg.eigvalsh(exact).min())
    assert lowest_exact < 0  # the model differs where it matters


@pytest.mark.parametrize("preset", ["paper", "safe"])
def test_the_gauss_newton_steps_reach_ipopts_solutions_on_random_steps(preset):
    """With the Gauss-Newton model where the exact Hessian is not positive definite, the
    compiled solver converges where IPOPT does, to its inputs within 1e-5 (a stationary point
    passes the exact second-order test); with the safe preset the model changes the path (other
    iteration counts) on some steps."""
    p = presets.get(preset)
    params, limits, n = p.params_for("centralized"), p.limits, 6
    rng = np.random.default_rng(11)
    goals = rng.uniform(-10.0, 10.0, (n, 3)) + [0.0, 0.0, 15.0]
    mpc = CentralizedMPC(goals, params, limits, solver=Solver.IPOPT)
    team = TeamProblem(n, params, limits)
    solved, other_path = 0, 0
    for guess, pv, lbx, ubx in _random_steps(rng, n, params, goals, 12):
        ref = mpc._solvers["exact"][0].solve(guess, pv, lbx, ubx, mpc._lbg, mpc._ubg)
        if not ref.success:
            continue
        solved += 1
        problem = team.at(TeamStep.from_parameters(pv, n))
        model = problem.solve(guess, lbx, ubx, InteriorPointSettings(gauss_newton=True))
        assert model.success, model.status
        np.testing.assert_allclose(model.x, ref.x, rtol=0, atol=1e-5)
        other_path += model.iterations != problem.solve(guess, lbx, ubx).iterations
    assert solved >= 8
    assert other_path > 0 if preset == "safe" else other_path == 0


def test_beyond_exact_max_uavs_the_steps_take_the_large_team_settings(monkeypatch):
    """Up to EXACT_MAX_UAVS the compiled solver takes INTERIOR_POINT and IPOPT the exact
    Hessian first; beyond it LARGE_TEAM (the Gauss-Newton model), then the elastic problem
    with it, and the limited-memory Hessian first, each failing solve handing over in that
    order."""
    p = presets.get("paper")
    params = p.params_for("centralized")
    scn_small, scn_large = paper_scenario(2), swap(centralized.EXACT_MAX_UAVS + 1)
    tried = []

    def failing(self, guess, lb, ub, settings=None, elastic=0.0):
        tried.append((settings, elastic))
        return SolveOutcome(guess, False, "maximum iterations", 0, 0.0)

    monkeypatch.setattr(TeamInstance, "solve", failing)
    large = centralized.LARGE_TEAM
    for scn, settings, order in (
        (scn_small, [(centralized.INTERIOR_POINT, 0.0)], ["exact", "bfgs"]),
        (scn_large, [(large, 0.0), (large, centralized.RELAX_WEIGHT)], ["bfgs", "exact"]),
    ):
        mpc = CentralizedMPC(scn.goals, params, p.limits)
        assert mpc.solver is Solver.NATIVE
        assert mpc.quasi_newton_first is (order[0] == "bfgs")
        called = []
        for name in ("exact", "bfgs"):
            hard = mpc._solvers[name][0]
            original = hard.solve

            def record(*args, _name=name, _original=original, _called=called):
                _called.append(_name)
                return _original(*args)

            monkeypatch.setattr(hard, "solve", record)
        tried.clear()
        step = mpc.step(scn.initial_state())
        assert tried == settings and called[:1] == order[:1]
        assert step.failures == 0 and mpc.reference_solves == 1
    assert centralized.LARGE_TEAM.gauss_newton and not centralized.INTERIOR_POINT.gauss_newton


def test_bad_model_settings_are_named():
    with pytest.raises(
        ValueError, match="InteriorPointSettings.gauss_newton must be True or False, got 1"
    ):
        InteriorPointSettings(gauss_newton=1)
    with pytest.raises(
        ValueError, match="quasi_newton_first must be True, False or None, got 'yes'"
    ):
        CentralizedMPC(np.zeros((2, 3)), quasi_newton_first="yes")


def _team_library():
    from controllers.solvers import team_problem

    p = CASES["safe"]
    return team_problem.library(p.T_c, max(p.N_p, p.N_D), p.N_c)


def _ptr(a, kind=ctypes.c_double):
    return a.ctypes.data_as(ctypes.POINTER(kind))


@pytest.mark.parametrize("n", [96, 97, 103, 200, 601])
def test_the_tiled_cholesky_is_the_row_by_row_one_bit_for_bit(n):
    lib = _team_library()
    rng = np.random.default_rng(n)
    a = rng.normal(size=(n, n))
    k = a @ a.T + n * np.eye(n)
    tiled, rows = k.copy(), k.copy()
    assert lib.mjd_ipm_cholesky(n, _ptr(tiled), 1) == 0
    assert lib.mjd_ipm_cholesky(n, _ptr(rows), 0) == 0
    np.testing.assert_array_equal(np.tril(tiled), np.tril(rows))
    np.testing.assert_allclose(np.tril(tiled), np.linalg.cholesky(k), rtol=0, atol=1e-12 * n)
    k[n // 2, n // 2] = -1.0  # not positive definite: both say so
    assert lib.mjd_ipm_cholesky(n, _ptr(k.copy()), 1) == 1
    assert lib.mjd_ipm_cholesky(n, _ptr(k.copy()), 0) == 1


def test_the_condensed_terms_are_those_of_the_rows_one_by_one():
    """Rows in groups on one pattern (a pair's look-ahead steps, and lengths of every
    remainder) and alone (rate rows): K and the right-hand side equal, bit for bit, the terms
    added row by row in Python."""
    lib = _team_library()
    rng = np.random.default_rng(7)
    n, patterns = 36, []
    for _ in range(6):  # a pair's rows: two UAVs' 12 columns, 3 to 5 rows
        i, j = sorted(rng.choice(3, 2, replace=False))
        cols = list(range(12 * i, 12 * i + 12)) + list(range(12 * j, 12 * j + 12))
        patterns += [cols] * int(rng.integers(3, 6))
    patterns += [[c, c + 6] for c in rng.integers(0, n - 6, 8)]  # rate rows
    # groups whose length leaves a scalar tail after sixteen and after four columns
    patterns += [list(range(0, 19))] * 3 + [list(range(20, 27))] * 2
    start = np.cumsum([0] + [len(c) for c in patterns]).astype(np.intc)
    col = np.concatenate(patterns).astype(np.intc)
    m = len(patterns)
    A, z, s, rp = (
        rng.normal(size=col.size),
        rng.uniform(0.1, 2, m),
        rng.uniform(0.1, 2, m),
        rng.normal(size=m),
    )
    mu = 0.01
    K0, rhs0 = rng.normal(size=(n, n)), rng.normal(size=n)
    K, rhs = K0.copy(), rhs0.copy()
    rows = (_ptr(start, ctypes.c_int), _ptr(col, ctypes.c_int), _ptr(A))
    assert (
        lib.mjd_ipm_condense(n, m, *rows, _ptr(z), _ptr(s), _ptr(rp), mu, _ptr(K), _ptr(rhs)) == 0
    )
    K_ref, rhs_ref = K0.tolist(), rhs0.tolist()
    for r in range(m):
        sig = z[r] / s[r]
        coef = mu / s[r] - sig * rp[r]
        for p in range(start[r], start[r + 1]):
            i = col[p]
            rhs_ref[i] += A[p] * coef
            ai = sig * A[p]
            for q in range(start[r], start[r + 1]):
                K_ref[i][col[q]] += ai * A[q]
    np.testing.assert_array_equal(K, np.array(K_ref))
    np.testing.assert_array_equal(rhs, np.array(rhs_ref))


def _infeasible_steps(params, limits, seeds):
    """Seeded steps of 2 to 4 UAVs within 2.4 m of each other, flying at up to 0.5 m/s
    (some can keep D_eff at every look-ahead step, most cannot): (mpc, guess, pv, lbx, ubx,
    u_prev, state) of each."""
    for seed in seeds:
        rng = np.random.default_rng(seed)
        n = int(rng.integers(2, 5))
        state = np.zeros((n, 6))
        state[:, :3] = rng.uniform(-1.2, 1.2, (n, 3)) + [0.0, 0.0, 5.0]
        goals = rng.uniform(-8.0, 8.0, (n, 3))
        goals[:, 2] = 5.0
        mpc = CentralizedMPC(goals, params, limits, solver=Solver.NATIVE)
        u_prev = np.zeros((n, 6))
        u_prev[:, :3] = rng.uniform(-0.5, 0.5, (n, 3))
        lbx, ubx = (b.ravel() for b in formulation.move_bounds(u_prev, params, limits))
        guess = np.clip(np.tile(u_prev, (1, params.N_c)).ravel(), lbx, ubx)
        shift = params.right_hand * formulation.left_unit(state[:, :3], goals)
        pv = np.concatenate([state.ravel(), goals.ravel(), u_prev.ravel(), shift.ravel()])
        yield mpc, guess, pv, lbx, ubx, u_prev, state


def test_the_elastic_problem_reaches_ipopts_elastic_solutions_where_the_hard_one_fails():
    """On seeded steps whose hard problem the compiled solver does not solve, the compiled
    elastic problem converges, relaxing the separation, and lands where IPOPT's elastic
    problem (the reference: slack variables of its own) does on at least half of them (13 of
    the 21; on the others the two end at different points of the same non-convex problem)."""
    p = presets.get("safe")
    params, limits = p.params_for("centralized"), p.limits
    failed = converged = same = 0
    for mpc, guess, pv, lbx, ubx, _, _ in _infeasible_steps(params, limits, range(36, 58)):
        problem = mpc.team.at(TeamStep.from_parameters(pv, mpc.n))
        if problem.solve(guess, lbx, ubx, centralized.INTERIOR_POINT).success:
            continue
        failed += 1
        out = problem.solve(guess, lbx, ubx, centralized.LARGE_TEAM, centralized.RELAX_WEIGHT)
        if not out.success:
            continue
        converged += 1
        assert out.violation > 0.1  # relaxed: the hard problem has no solution near here
        z = np.zeros(mpc._n_slack)
        ref = mpc._solvers["exact"][1].solve(
            np.concatenate([guess, z]), pv, np.concatenate([lbx, z]),
            np.concatenate([ubx, np.full_like(z, np.inf)]), mpc._lbg, mpc._ubg,
        )  # fmt: skip
        same += bool(ref.success and np.max(np.abs(ref.x[: len(guess)] - out.x)) <= 1e-5)
    assert failed >= 18 and converged == failed and same >= failed // 2, (failed, converged, same)


def test_the_elastic_problem_of_a_feasible_step_is_the_hard_problems_solution():
    p = presets.get("safe")
    params = p.params_for("centralized")
    rng = np.random.default_rng(3)
    goals = rng.uniform(-10.0, 10.0, (3, 3)) + [0.0, 0.0, 15.0]
    team = TeamProblem(3, params, p.limits)
    for guess, pv, lbx, ubx in _random_steps(rng, 3, params, goals, 6, spacing=2.6):
        problem = team.at(TeamStep.from_parameters(pv, 3))
        hard = problem.solve(guess, lbx, ubx)
        elastic = problem.solve(guess, lbx, ubx, elastic=centralized.RELAX_WEIGHT)
        assert hard.success and elastic.success and hard.violation == 0.0
        assert elastic.violation <= centralized.HELD_M2
        np.testing.assert_allclose(elastic.x, hard.x, rtol=0, atol=1e-5)


def test_beyond_exact_max_uavs_a_step_without_a_hard_solution_goes_to_the_elastic_problem(
    monkeypatch,
):
    """Beyond EXACT_MAX_UAVS (lowered here to fly small teams that way) a step whose hard
    problem the compiled solver does not solve goes to its elastic problem, and is relaxed;
    one it solves is not; neither is handed to IPOPT."""
    p = presets.get("safe")
    params = p.params_for("centralized")
    monkeypatch.setattr(centralized, "EXACT_MAX_UAVS", 1)
    mpc, *_, u_prev, state = next(_infeasible_steps(params, p.limits, [57]))
    scn = paper_scenario(3)
    free = CentralizedMPC(scn.goals, params, p.limits, solver=Solver.NATIVE)
    for m, u, x, relaxed in ((mpc, u_prev, state, 1), (free, None, scn.initial_state(), 0)):
        if u is not None:
            m.u_prev = u
        for hard, _ in m._solvers.values():
            monkeypatch.setattr(hard, "solve", lambda *a: pytest.fail("IPOPT was asked"))
        step = m.step(x)
        assert (step.relaxed, step.failures, m.reference_solves) == (relaxed, 0, 0)


def test_a_bad_elastic_price_is_named():
    team = TeamProblem(2, CASES["paper"], LIMITS)
    problem = team.at(TeamStep.from_parameters(np.zeros(36), 2))
    lbx, ubx = (
        b.ravel() for b in formulation.move_bounds(np.zeros((2, 6)), CASES["paper"], LIMITS)
    )
    for bad in (-1.0, float("nan"), "1e5"):
        with pytest.raises(ValueError, match=f"elastic must be a finite price >= 0, got {bad!r}"):
            problem.solve(np.zeros(12), lbx, ubx, elastic=bad)


def test_an_elastic_solution_that_keeps_the_hard_constraints_is_not_counted_as_relaxed(
    monkeypatch,
):
    """Beyond EXACT_MAX_UAVS, where the hard solve fails (made to, here) on a step whose
    constraints can be kept, the elastic problem keeps them: the step is not relaxed, and
    IPOPT is not asked."""
    p = presets.get("safe")
    params = p.params_for("centralized")
    monkeypatch.setattr(centralized, "EXACT_MAX_UAVS", 1)
    solve = TeamInstance.solve

    def hard_fails(self, guess, lb, ub, settings=None, elastic=0.0):
        if not elastic:
            return SolveOutcome(guess, False, "maximum iterations", 0, 0.0)
        out = solve(self, guess, lb, ub, settings, elastic)
        seen.append(out)
        return out

    seen = []
    monkeypatch.setattr(TeamInstance, "solve", hard_fails)
    scn = paper_scenario(3)
    mpc = CentralizedMPC(scn.goals, params, p.limits, solver=Solver.NATIVE)
    for hard, _ in mpc._solvers.values():
        monkeypatch.setattr(hard, "solve", lambda *a: pytest.fail("IPOPT was asked"))
    step = mpc.step(scn.initial_state())
    assert len(seen) == 1 and seen[0].success and seen[0].violation <= centralized.HELD_M2
    assert (step.relaxed, step.failures, mpc.reference_solves) == (0, 0, 0)


def test_after_a_relaxed_step_the_next_one_tries_the_elastic_problem_first(monkeypatch):
    """Beyond EXACT_MAX_UAVS a relaxed step is followed by one that solves the elastic
    problem before the hard one (crossings stay infeasible for several steps); a step that is
    not relaxed is followed by the hard problem first again."""
    p = presets.get("safe")
    params = p.params_for("centralized")
    monkeypatch.setattr(centralized, "EXACT_MAX_UAVS", 1)
    mpc, *_, u_prev, state = next(_infeasible_steps(params, p.limits, [57]))
    solve, prices = TeamInstance.solve, []

    def record(self, guess, lb, ub, settings=None, elastic=0.0):
        prices.append(elastic)
        return solve(self, guess, lb, ub, settings, elastic)

    monkeypatch.setattr(TeamInstance, "solve", record)
    for u, expected in (
        (u_prev, [0.0, centralized.RELAX_WEIGHT]),
        (u_prev, [centralized.RELAX_WEIGHT]),
    ):
        mpc.u_prev, mpc._warm = u.copy(), None
        prices.clear()
        assert mpc.step(state).relaxed == 1 and prices == expected
    scn = paper_scenario(3)
    free = CentralizedMPC(scn.goals, params, p.limits, solver=Solver.NATIVE)
    free._relaxed_last = True  # as if the step before had been relaxed
    prices.clear()
    assert free.step(scn.initial_state()).relaxed == 0 and prices == [centralized.RELAX_WEIGHT]
    prices.clear()
    free.step(scn.initial_state())
    assert prices == [0.0]
