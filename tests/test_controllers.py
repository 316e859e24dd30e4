"""The MPCs step by step: bounds, iteration limits, the far-apart invariant, the fallback."""

import numpy as np
import pytest

from controllers.mpc import centralized, formulation
from controllers.mpc.centralized import CentralizedMPC
from controllers.mpc.decentralized import DecentralizedMPC
from controllers.mpc.distributed import DistributedMPC, PredictionMessage
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers import gauss_newton, gauss_newton_native
from controllers.solvers.interior_point import InteriorPointSettings
from controllers.solvers.nlp import Solver
from mjdmpc import metrics, presets
from mjdmpc.loop import run_closed_loop
from mjdmpc.scenario import paper_scenario
from mjdmpc.sim.plant import KinematicPlant

ALL = (CentralizedMPC, DistributedMPC, DecentralizedMPC)


def far_apart(n=3, spacing=100.0):
    starts = np.zeros((n, 6))
    starts[:, 0] = spacing * np.arange(n)
    goals = starts[:, :3] + [[8.0, -6.0, 12.0]]
    return starts, goals


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("preset", sorted(presets.PRESETS))
def test_applied_inputs_respect_the_velocity_and_rate_bounds(cls, preset):
    p = presets.get(preset)
    mpc = p.params_for("centralized" if cls is CentralizedMPC else "distributed")
    s = paper_scenario(3)
    ctrl = cls(s.goals, mpc, p.limits)
    rec, _, err = run_closed_loop(
        ctrl, KinematicPlant(s.initial_state(), mpc.T_c), s.goals, t_max=6.0
    )
    assert err is None
    u = rec.arrays()["inputs"]
    assert np.all(np.abs(u) <= p.limits.u_max + 1e-6)
    du = np.diff(np.concatenate([np.zeros((1, 3, 6)), u]), axis=0)
    assert np.all(np.abs(du) <= p.limits.du_max(mpc.T_c) + 1e-6)
    assert metrics.bound_violations(u, mpc, p.limits) == 0
    # the bounds are active, else this test proves nothing
    assert np.isclose(np.abs(u[:, :, :3]).max(), p.limits.v_max, atol=1e-4)


def test_per_second_rate_reading_is_enforced():
    from controllers.parameters import RateReading

    lim = VehicleLimits(rate_reading=RateReading.PER_SECOND)
    s = paper_scenario(2)
    ctrl = DistributedMPC(s.goals, MPCParameters(), lim)
    state = s.initial_state()
    prev = np.zeros((2, 6))
    for _ in range(5):
        u = ctrl.step(state).u
        assert np.all(np.abs(u - prev) <= 0.05 + 1e-6)
        prev = u


def test_distributed_equals_decentralized_when_agents_are_far_apart():
    starts, goals = far_apart()
    dist = DistributedMPC(goals)
    dec = DecentralizedMPC(goals)
    plant = KinematicPlant(starts, 0.2)
    state = plant.reset()
    for _ in range(30):
        a, b = dist.step(state), dec.step(state)
        np.testing.assert_allclose(a.u, b.u, atol=1e-7)
        assert a.iterations <= 2
        state = plant.step(a.u).state


def test_distributed_never_exceeds_P_max_iterations():
    s = paper_scenario(5)
    p = MPCParameters(P_max=2, eps=1e-9)
    ctrl = DistributedMPC(s.goals, p)
    plant = KinematicPlant(s.initial_state(), p.T_c)
    state = plant.reset()
    for _ in range(10):
        step = ctrl.step(state)
        assert step.iterations == 2  # eps this small never stops it early
        state = plant.step(step.u).state


def test_jacobi_update_weight_mixes_the_previous_iterate():
    """With w_i = 0.5 the first iterate is halfway between u^0 = 0 and u*."""
    starts, goals = far_apart(n=2)
    full = DistributedMPC(goals, MPCParameters(P_max=1)).step(starts).u
    half = DistributedMPC(goals, MPCParameters(P_max=1, w_i=0.5)).step(starts).u
    np.testing.assert_allclose(half, 0.5 * full, atol=1e-7)


def test_messages_carry_only_predicted_positions():
    fields = set(PredictionMessage.__dataclass_fields__)
    assert fields == {"sender", "positions"}
    s = paper_scenario(2)
    agent = DistributedMPC(s.goals).agents[0]
    msg = agent.begin_step(s.initial_state()[0])
    assert msg.positions.shape == (MPCParameters().horizon, 3)


@pytest.mark.parametrize("solver", [Solver.IPOPT, Solver.GAUSS_NEWTON])
def test_distributed_agent_is_pushed_away_by_a_neighbour_message(solver):
    """A neighbour predicted on the agent's straight path makes it keep its distance."""
    p = MPCParameters(N_D=3)
    goals = np.array([[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    blocker = np.array([[0.5 * (k + 1), 0.05, 0.0] for k in range(p.horizon)])

    def plan(neighbour):
        agent = DistributedMPC(goals, p, solver=solver).agents[0]
        agent.u_prev = np.array([2.5, 0, 0, 0, 0, 0])
        agent.begin_step(np.zeros(6))
        agent.iterate([PredictionMessage(1, neighbour)])
        return agent.message().positions[: p.N_D]

    def gap(positions):
        return np.linalg.norm(positions - blocker[: p.N_D], axis=1).min()

    assert gap(plan(blocker)) > gap(plan(blocker + [0, 50, 0])) + 0.05


@pytest.mark.parametrize("cls", ALL)
def test_solver_failure_applies_the_safe_fallback(cls, monkeypatch):
    """Gauss-Newton (the centralized MPC: its interior-point method) stopped after one
    iteration (and neither the finishing nor the second-order stage) hands over to IPOPT,
    stopped after one too."""
    monkeypatch.setattr(gauss_newton, "MAX_ITER", 1)
    monkeypatch.setattr(centralized, "INTERIOR_POINT", InteriorPointSettings(max_iter=1))
    monkeypatch.setattr(gauss_newton_native, "FINISH_MAX_ITER", 0)
    monkeypatch.setattr(gauss_newton_native, "SECOND_MAX_ITER", 0)
    starts, goals = far_apart(n=2, spacing=30)
    ctrl = cls(goals, solver_options={"ipopt.max_iter": 1})
    lim, p = VehicleLimits(), MPCParameters()
    u_prev = np.zeros((2, 6))
    step = ctrl.step(starts)
    assert step.failures >= 1 and step.fallback.all()
    expected = formulation.safe_fallback(u_prev, p, lim)
    np.testing.assert_allclose(step.u, expected)


def test_safe_fallback_moves_toward_zero_within_the_rate_bound():
    u = np.array([[2.5, -0.1, 0.0, 0.075, -0.002, 0.0]])
    fb = formulation.safe_fallback(u, MPCParameters(), VehicleLimits())
    np.testing.assert_allclose(fb, [[2.25, 0.0, 0.0, 0.07, 0.0, 0.0]])


def test_centralized_relaxes_infeasible_collision_constraints():
    """Two UAVs already 1 m apart: no input restores D in one step; the elastic problem
    moves them apart as fast as the rate bound allows instead of failing."""
    goals = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    ctrl = CentralizedMPC(goals)
    state = np.zeros((2, 6))
    state[1, 0] = 1.0
    step = ctrl.step(state)
    assert step.relaxed == 1 and step.failures == 0
    np.testing.assert_allclose(step.u[0, 0], -0.25, atol=1e-4)
    np.testing.assert_allclose(step.u[1, 0], 0.25, atol=1e-4)


def test_at_the_goal_the_papers_cost_keeps_a_body_rate_turning():
    """The property behind the attitude drift at scale (README, swap-500): the cost (eq. 18)
    penalises the change of the input, not the input, and with zero velocity at the goal
    the body rates do not move the position, so the optimal move keeps the previous rates."""
    from controllers.mpc.agent_problem import AgentProblem

    p, lim = MPCParameters(), VehicleLimits()
    goal = np.array([3.0, -2.0, 5.0])
    u_prev = np.array([0.0, 0.0, 0.0, 0.02, -0.05, 0.03])
    for solver in (Solver.IPOPT, Solver.GAUSS_NEWTON):
        sol = AgentProblem(p, lim, 0, solver=solver).solve(
            np.r_[goal, 0.1, -0.2, 0.3], goal, u_prev
        )
        np.testing.assert_allclose(sol.moves[0], u_prev, atol=1e-6)


@pytest.mark.parametrize(
    "name, preset, flight_s, separation_m, relaxed",
    [
        ("paper-5", "safe", 10.54, 2.1682178698493826, 0),
        ("swap-20", "safe", 10.00, 2.0574280012100363, 5),
    ],
)
def test_the_distributed_mpc_flies_as_before_its_speed_ups(
    name, preset, flight_s, separation_m, relaxed
):
    """The figures these closed loops had before the compiled pair screen, the compiled
    neighbour grid, the team's conclusion in numpy, the solver's leaner C and its screened
    neighbour terms (each keeps the arithmetic: the same applied inputs bit for bit), and
    before its second-order stage (which finishes swap-20's two solves that went to IPOPT,
    moving their inputs by IPOPT's tolerance), on the kinematic plant."""
    from mjdmpc import runner, scenario

    req = runner.RunRequest(scenario.load(name), runner.ControllerKind.DISTRIBUTED, preset)
    summary = runner.execute(req, progress=False).summary()
    assert summary["outcome"] == "settled"
    assert summary["flight_time_s"] == pytest.approx(flight_s, abs=1e-9)
    assert summary["min_separation_m"] == pytest.approx(separation_m, abs=1e-9)
    assert summary["relaxed_steps"] == relaxed


def test_an_ipopt_solver_is_built_at_its_first_solve_and_solves_as_one_built_at_once():
    import casadi as ca

    from controllers.solvers.nlp import NlpSolver

    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    f, g = (x[0] - p) ** 2 + (x[1] + 1.0) ** 2, x[0] + x[1]
    lazy, eager = NlpSolver("lazy", x, p, f, g), NlpSolver("eager", x, p, f, g)
    eager.build()
    assert lazy._solver is None and eager._solver is not None
    args = (np.zeros(2), np.array([3.0]), -np.full(2, 10.0), np.full(2, 10.0), [0.0], [1.0])
    a, b = lazy.solve(*args), eager.solve(*args)
    assert lazy._solver is not None and a.success and b.success
    np.testing.assert_array_equal(a.x, b.x)


def test_the_team_path_leaves_each_agent_as_its_own_bookkeeping_would():
    """After a compiled team step every agent holds the step's outcome: its applied input, its
    last message (the step's predictions), its moves, a warm start where it converged, and the
    step's counts (the team keeps them in arrays through the step)."""
    s = paper_scenario(5)
    mpc = DistributedMPC(s.goals, presets.get("safe").mpc)
    if mpc.native is None:
        pytest.skip("no C compiler: the per-agent path runs")
    state = s.initial_state()
    for _ in range(3):
        out = mpc.step(state)
        state = state + 0.2 * np.concatenate([out.u[:, :3], np.zeros((5, 3))], axis=1)
    for i, a in enumerate(mpc.agents):
        np.testing.assert_array_equal(a.u_prev, out.u[i])
        np.testing.assert_array_equal(a.moves[0], out.u[i])
        np.testing.assert_array_equal(a.shared, out.predictions[i])
        assert a.warm is not None and a.warm.shape == (1, 6)
        assert not a.fell_back and a.failures == 0
    assert max(a.compute_time_s for a in mpc.agents) == out.agent_time_max_s > 0.0
    assert out.fallback.tolist() == [a.fell_back for a in mpc.agents]
