"""The fast Gauss-Newton path against the IPOPT reference on the same agent problems."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from controllers.mpc import formulation, safe_parameters
from controllers.mpc.agent_problem import AgentProblem
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers.gauss_newton import BoxGaussNewton
from controllers.solvers.nlp import Solver
from mjdmpc import presets


def box_problem_params(preset: str) -> MPCParameters:
    """The preset's agent parameters as the box-bounded Gauss-Newton solves them: the safe
    preset's hard half-planes (tests/test_safety.py) left out, its levelling terms kept."""
    p = presets.get(preset).mpc
    if safe_parameters.half_planes(p):
        p = dataclasses.replace(p, separation=safe_parameters.Separation.PENALTY)
    return p


def random_case(rng, params, n_neighbours):
    x0 = np.r_[rng.uniform(0, 20, 3), rng.uniform(-0.05, 0.05, 3)]
    u_prev = rng.uniform(-1, 1, 6) * [2.5, 2.5, 2.5, 0.075, 0.075, 0.075]
    goal = rng.uniform(0, 20, 3)
    others = []
    for _ in range(n_neighbours):
        v = rng.uniform(-2.5, 2.5, 3)
        q = x0[:3] + rng.normal(0, 3, 3)
        others.append([q + v * params.T_c * (k + 1) for k in range(params.horizon)])
    return x0, goal, u_prev, np.array(others) if others else None


@pytest.mark.parametrize("preset", sorted(presets.PRESETS))
def test_gauss_newton_agrees_with_ipopt_without_neighbours(preset):
    """Without neighbours the problem is a smooth, nearly linear least squares: one optimum.

    Tolerance 1e-5: the cost is flat in the body rates P, Q (they move the position only
    through the attitude), where both solvers stop within ~1e-6 of each other."""
    p = box_problem_params(preset)
    lim = VehicleLimits()
    fast = AgentProblem(p, lim, 0, solver=Solver.GAUSS_NEWTON)
    ref = AgentProblem(p, lim, 0, solver=Solver.IPOPT)
    rng = np.random.default_rng(11)
    for _ in range(100):
        x0, goal, u_prev, _ = random_case(rng, p, 0)
        a = fast.solve(x0, goal, u_prev)
        b = ref.solve(x0, goal, u_prev)
        assert a.outcome.success and b.outcome.success
        np.testing.assert_allclose(a.moves, b.moves, atol=1e-5)
    assert fast.reference_solves <= 5  # hand-overs to IPOPT where Gauss-Newton crawls


@pytest.mark.parametrize("preset", sorted(presets.PRESETS))
def test_gauss_newton_matches_ipopt_with_neighbours(preset):
    """With neighbours the collision term makes the problem non-convex, so two solvers may
    stop at different local optima: on at least 85 % of random cases they agree to 1e-5, and
    every point the fast path returns is a local minimum (no feasible point nearby is
    better)."""
    p = box_problem_params(preset)
    lim = VehicleLimits()
    fast = AgentProblem(p, lim, 4, solver=Solver.GAUSS_NEWTON)
    ref = AgentProblem(p, lim, 4, solver=Solver.IPOPT)
    rng = np.random.default_rng(12)
    agree = 0
    for _ in range(100):
        x0, goal, u_prev, others = random_case(rng, p, 4)
        a = fast.solve(x0, goal, u_prev, others)
        b = ref.solve(x0, goal, u_prev, others)
        agree += np.max(np.abs(a.moves - b.moves)) <= 1e-5
        assert_local_minimum(fast, x0, goal, u_prev, others, a.moves.ravel(), rng)
    assert agree >= 85


def assert_local_minimum(problem, x0, goal, u_prev, others, u, rng, radius=1e-3):
    lbx, ubx = formulation.move_bounds(u_prev, problem.params, problem.limits)
    f0 = problem.cost(x0, goal, u_prev, others, u)
    for _ in range(30):
        trial = np.clip(u + rng.uniform(-radius, radius, u.shape), lbx, ubx)
        assert problem.cost(x0, goal, u_prev, others, trial) >= f0 - 1e-9 * max(1.0, f0)


def test_box_gauss_newton_solves_a_bounded_linear_least_squares_exactly():
    """min ||A x - b||^2 s.t. 0 <= x <= 1, against the solution worked out by hand."""
    x = ca.SX.sym("x", 2)
    p = ca.SX.sym("p", 0)
    solver = BoxGaussNewton("lsq", x, p, ca.vertcat(x[0] - 2.0, x[1] - 0.25, 0.1 * (x[0] + x[1])))
    out = solver.solve(np.zeros(2), np.zeros(0), np.zeros(2), np.ones(2))
    assert out.success
    # x0 is pushed to its upper bound 1; then x1 minimises (x1 - .25)^2 + .01 (1 + x1)^2
    np.testing.assert_allclose(out.x, [1.0, (0.25 - 0.01) / 1.01], atol=1e-9)


def test_gauss_newton_refuses_a_control_horizon_above_one():
    with pytest.raises(ValueError, match="N_c must be 1, got 2"):
        AgentProblem(MPCParameters(N_c=2), VehicleLimits(), 0, solver=Solver.GAUSS_NEWTON)
    assert AgentProblem(MPCParameters(N_c=2), VehicleLimits(), 0).solver is Solver.IPOPT


@pytest.mark.parametrize(
    "preset,n", [("paper", 2), ("paper", 3), ("paper", 4), ("paper", 5), ("safe", 2), ("safe", 4)]
)
def test_fast_and_reference_paths_fly_the_same_closed_loop(preset, n):
    """Python and compiled Gauss-Newton against IPOPT: the same flight time within one control
    step and separation within 1 cm. (Not asserted for the safe preset's paper-3 and paper-5:
    there the inputs agree to 1e-7 for 14-15 steps and then jump apart in one step, 10.32 vs
    11.72 s on paper-3, separations 2.168 vs 2.156 m on paper-5; README.)"""
    from controllers.mpc.distributed import DistributedMPC
    from mjdmpc.loop import Run, run_closed_loop
    from mjdmpc.scenario import paper_scenario
    from mjdmpc.sim.plant import KinematicPlant

    s = paper_scenario(n)
    p = presets.get(preset)
    params = box_problem_params(preset)
    out = []
    for solver in (Solver.IPOPT, Solver.GAUSS_NEWTON, Solver.NATIVE):
        ctrl = DistributedMPC(s.goals, params, p.limits, solver=solver)
        rec, outcome, err = run_closed_loop(
            ctrl, KinematicPlant(s.initial_state(), params.T_c), s.goals, t_max=30.0
        )
        out.append(
            Run(
                s.name, "distributed", preset, "kinematic", params, p.limits, rec, outcome, {}, err
            ).summary()
        )
    for fast in out[1:]:
        assert abs(out[0]["flight_time_s"] - fast["flight_time_s"]) <= params.T_c
        assert abs(out[0]["min_separation_m"] - fast["min_separation_m"]) <= 0.01


def test_the_run_summary_counts_the_agents_solves_handed_to_ipopt(monkeypatch):
    """The distributed MPC's summary counts its agents' hand-overs (its problem cache's count):
    on MuJoCo's paper-5, without the compiled solver's second-order stage, a few agents' solves
    stall and IPOPT finishes them."""
    from controllers.solvers import gauss_newton_native
    from mjdmpc import runner
    from mjdmpc.scenario import paper_scenario

    monkeypatch.setattr(gauss_newton_native, "SECOND_MAX_ITER", 0)

    req = runner.RunRequest(paper_scenario(5), plant="mujoco", t_max=40.0)
    handed = runner.execute(req, progress=False).summary()["reference_solves"]
    assert isinstance(handed, int) and handed > 0
