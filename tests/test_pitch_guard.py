"""The safe preset's pitch guard (``SafeMPCParameters.theta_max``, ``w_theta``): the predicted
pitch beyond theta_max is priced, which keeps the model's Euler angles off their singularity
at +-90 deg; far from theta_max an agent solves the problem without it."""

import dataclasses

import numpy as np
import pytest

from controllers import kinematics
from controllers.mpc import formulation, safe_parameters
from controllers.mpc.agent_problem import AgentProblem
from controllers.parameters import VehicleLimits
from controllers.solvers.gauss_newton_native import NativeGaussNewton
from controllers.solvers.nlp import Solver
from mjdmpc import presets
from tests.test_gauss_newton import assert_local_minimum

LIMITS = VehicleLimits()
# A lone UAV steeply pitched and still pitching up, far from its goal: the tracking term, which
# gains from the tilted body-velocity box, drives the pitch on to the singularity.
X0 = np.array([0.076, -1.69, -1.947, -0.411, 1.29, 1.984])
GOAL = np.array([-43.5, -12.1, -64.5])
U_PREV = np.array([2.335, -0.902, -1.917, 0.05, 0.066, 0.022])


def agent_params(theta_max: float | None = None):
    """The safe preset's agent parameters, box-bounded (half-planes out, tests/test_safety.py)."""
    p = dataclasses.replace(presets.get("safe").mpc, separation=safe_parameters.Separation.PENALTY)
    return p if theta_max is None else dataclasses.replace(p, theta_max=theta_max)


def fly(problem: AgentProblem, steps: int) -> float:
    """The largest |pitch| of the closed loop of one UAV on the kinematic model."""
    x, u, top = X0.copy(), U_PREV.copy(), abs(X0[4])
    for _ in range(steps):
        u = problem.solve(x, GOAL, u).moves[0]
        x = kinematics.rk4_step(x, u, problem.params.T_c)
        top = max(top, abs(x[4]))
    return top


def pitch_path(x0: np.ndarray, u: np.ndarray, params) -> np.ndarray:
    x, out = x0.copy(), []
    for _ in range(params.horizon):
        x = kinematics.rk4_step(x, u, params.T_c)
        out.append(x[4])
    return np.abs(out)


def test_the_guard_holds_a_pitch_that_the_tracking_term_drives_to_the_singularity():
    """15 s of flight: guarded at 1.4 rad, the pitch stays within 5 mrad of it; with the guard
    moved up to 1.499 rad, the same UAV flies past 1.45 rad: the guard, not the other terms,
    is what holds it."""
    p = agent_params()
    assert p.theta_max == 1.4
    guarded = fly(AgentProblem(p, LIMITS, 0, solver=Solver.GAUSS_NEWTON), 75)
    loose = fly(AgentProblem(agent_params(1.499), LIMITS, 0, solver=Solver.GAUSS_NEWTON), 75)
    assert guarded <= p.theta_max + 5e-3
    assert loose > 1.45


def test_near_theta_max_the_solvers_agree_and_brake_the_pitch():
    """Random agents within 0.2 rad of theta_max. The guard makes the cost non-convex (the
    pitch's hinge through the roll, where R moves the pitch too), so the Python Gauss-Newton and
    IPOPT may stop at different local optima: they agree to 1e-5 on at least 90 % of the
    cases, and every Gauss-Newton point is a local minimum; the compiled batch solver finds the
    Python Gauss-Newton's moves. Where the guard at 1.499 rad would let the predicted pitch
    past 1.4 rad, the guard at 1.4 rad brings it lower."""
    p, loose = agent_params(), agent_params(1.499)
    fast = AgentProblem(p, LIMITS, 0, solver=Solver.GAUSS_NEWTON)
    ref = AgentProblem(p, LIMITS, 0, solver=Solver.IPOPT)
    free = AgentProblem(loose, LIMITS, 0, solver=Solver.GAUSS_NEWTON)
    rng = np.random.default_rng(3)
    x0s, goals, u_prevs, moves, braked, agree = [], [], [], [], 0, 0
    for _ in range(60):
        x0 = np.r_[rng.uniform(-5, 5, 3), rng.uniform(-0.5, 0.5), rng.uniform(1.2, 1.38), 0.3]
        goal = x0[:3] + rng.normal(0, 30, 3)
        u_prev = np.r_[rng.uniform(-2.5, 2.5, 3), rng.uniform(-0.075, 0.075, 3)]
        a, b = fast.solve(x0, goal, u_prev), ref.solve(x0, goal, u_prev)
        assert a.outcome.success and b.outcome.success
        agree += np.max(np.abs(a.moves - b.moves)) <= 1e-5
        assert_local_minimum(fast, x0, goal, u_prev, None, a.moves.ravel(), rng)
        unguarded = pitch_path(x0, free.solve(x0, goal, u_prev).moves[0], p).max()
        if unguarded > p.theta_max:
            braked += 1
            assert pitch_path(x0, a.moves[0], p).max() < unguarded - 1e-4
        x0s.append(x0), goals.append(goal), u_prevs.append(u_prev), moves.append(a.moves[0])
    assert braked >= 3 and agree >= 54
    bounds = [formulation.move_bounds(u, p, LIMITS) for u in u_prevs]
    batch = NativeGaussNewton(p, threads=1).solve(
        np.array(x0s),
        np.array(goals),
        np.array(u_prevs),
        np.array([lb for lb, _ in bounds]),
        np.array([ub for _, ub in bounds]),
        np.array(u_prevs),
        [None] * len(x0s),
    )
    np.testing.assert_allclose(batch.x, np.array(moves), atol=1e-5)


def test_far_from_theta_max_an_agent_solves_without_the_guard():
    """Below theta_max less the pitch's reach over the look-ahead (sqrt(2) omega_max H T_c)
    the guard is zero for every move in the bounds: the problem without it is solved there,
    with the moves of the guarded problem; nearer, the guarded problem is built (once)."""
    p = agent_params()
    reach = np.sqrt(2.0) * LIMITS.omega_max * p.horizon * p.T_c
    far = np.r_[X0[:4], p.theta_max - reach - 1e-3, X0[5]]
    problem = AgentProblem(p, LIMITS, 0, solver=Solver.IPOPT)
    forced = AgentProblem(p, LIMITS, 0, solver=Solver.IPOPT)
    forced._guard_from = -np.inf  # the guarded problem at any pitch
    a, b = problem.solve(far, GOAL, U_PREV), forced.solve(far, GOAL, U_PREV)
    assert problem._guarded is None and forced._guarded is not None
    np.testing.assert_allclose(a.moves, b.moves, atol=1e-9)
    problem.solve(X0, GOAL, U_PREV)
    assert problem._guarded is not None


@pytest.mark.parametrize("theta_max", [0.0, 1.5, float("nan")])
def test_a_pitch_guard_outside_its_range_is_refused(theta_max):
    with pytest.raises(ValueError, match="theta_max"):
        agent_params(theta_max)
