"""The safe preset's safety terms: level at rest, formation flight, hard separation.

Against theory (a pair's half-planes keep D_eff between two plans that keep to them), against
IPOPT (the compiled augmented-Lagrangian solve of one agent's constrained problem), and in
closed loop (the figures are in docs/safety.md).
"""

import functools

import numpy as np
import pytest

from controllers.mpc import formulation, safe_parameters
from controllers.mpc.agent_problem import AgentProblem
from controllers.mpc.safe_parameters import SafeMPCParameters, Separation
from controllers.solvers.gauss_newton_native import NativeGaussNewton
from controllers.solvers.nlp import Solver
from mjdmpc import families, metrics, presets, runner, scenario
from mjdmpc.runner import ControllerKind, RunRequest

SAFE = presets.get("safe")


@functools.cache
def flown(name: str, controller: str = "distributed", hold_s: float = 2.0) -> tuple:
    scn = families.generate(name) or scenario.paper_scenario(int(name.split("-")[1]))
    req = RunRequest(
        scn, ControllerKind(controller), "safe", "kinematic", t_max=hold_s + 40.0, hold_s=hold_s
    )
    run = runner.execute(req, progress=False)
    return run.summary(), run.recorder.arrays()


def test_safe_parameters_extend_table_I_and_check_their_fields():
    p = SafeMPCParameters()
    assert isinstance(p, type(presets.get("paper").mpc))
    assert safe_parameters.attitude_weight(presets.get("paper").mpc) == 0.0
    assert safe_parameters.yaw_weight(presets.get("paper").mpc, formation=True) == 0.0
    assert safe_parameters.yaw_weight(p, formation=True) == p.w_omega + p.w_R_formation
    with pytest.raises(ValueError, match="w_att"):
        SafeMPCParameters(w_att=-1.0)
    with pytest.raises(ValueError, match="separation"):
        SafeMPCParameters(separation="half-plane")


def test_paper_5_arrives_level_and_stays_level_for_60_s():
    """The levelling terms: tilt <= 0.05 rad within 10 s of arrival and after, body rates at
    rest, no drift off the goal."""
    s, a = flown("paper-5", hold_s=60.0)
    assert s["outcome"] == "settled"
    arrival = s["flight_time_s"]
    after = a["t"] >= arrival + 10.0
    assert np.max(metrics.tilt(a["states"][after])) <= 0.05
    assert s["final_tilt_max_rad"] <= 0.05
    assert s["final_rate_max_rad_s"] <= 1e-3
    fine_after = a["fine_t"] >= arrival + 10.0
    drift = np.linalg.norm(a["fine_positions"][fine_after] - a["goals"][None], axis=-1)
    assert np.max(drift) <= metrics.R_GOAL


def test_the_paper_preset_keeps_turning_at_rest_so_the_level_check_is_not_vacuous():
    req = RunRequest(scenario.paper_scenario(5), ControllerKind.DISTRIBUTED, "paper", t_max=40)
    s = runner.execute(req, progress=False).summary()
    assert s["final_tilt_max_rad"] > 0.05 or s["final_rate_max_rad_s"] > 0.01


@pytest.mark.parametrize("controller", ["distributed", "centralized"])
def test_a_wall_flying_side_by_side_keeps_its_spacing(controller):
    s, _ = flown("wall-5", controller)
    assert s["reached"]
    assert s["min_separation_m"] >= families.SPACING - 0.5
    # 4 m apart against D_eff = 2.3 m: the hard problem is feasible at every step, so nothing
    # is relaxed (the exact-Hessian solves that crept out of iterations were handed to the
    # elastic problem on 14 steps before a quasi-Newton solve of the hard problem came first)
    assert s["relaxed_steps"] == 0


def test_formation_is_where_a_neighbour_holds_its_distance_and_none_closes_in():
    p = SAFE.mpc
    t = p.T_c * np.arange(1, p.N_D + 1)[:, None]
    own = np.array([0.0, 0.0, 10.0]) + t * [2.5, 0.0, 0.0]
    abreast = own + [0.0, 4.0, 0.0]
    head_on = np.array([20.0, 0.3, 10.0]) - t * [2.5, 0.0, 0.0]
    leaving = np.array([-3.0, 0.0, 10.0]) - t * [2.5, 0.0, 0.0]
    change = formulation.distance_change(own, np.stack([abreast, head_on, leaving]), p)
    np.testing.assert_array_equal(change, [0, -1, 1])
    np.testing.assert_array_equal(formulation.closing(own, head_on[None], p), [True])


def test_two_plans_that_keep_to_their_half_planes_are_D_s_apart():
    """The guarantee's geometry: agent i's plane from (X_i, X_j) and agent j's from (X_j, X_i)
    are the same plane pushed apart, so any X_i' and X_j' that keep to them are D_s apart."""
    p = SAFE.mpc
    d_s = safe_parameters.separation_distance(p)
    assert d_s == p.D + p.D_sep_margin
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = rng.uniform(-5, 5, (2, p.N_D, 3))
        pa = formulation.separation_planes(a, b[None], p)[0]
        pb = formulation.separation_planes(b, a[None], p)[0]
        np.testing.assert_allclose(pa[:, :3], -pb[:, :3], atol=1e-12)
        # points on either side, pushed onto the planes or past them
        xa = rng.uniform(-8, 8, (p.N_D, 3))
        xb = rng.uniform(-8, 8, (p.N_D, 3))
        ca = np.sum(pa[:, :3] * xa, axis=1) - pa[:, 3]
        cb = np.sum(pb[:, :3] * xb, axis=1) - pb[:, 3]
        xa -= np.minimum(ca, 0.0)[:, None] * pa[:, :3]
        xb -= np.minimum(cb, 0.0)[:, None] * pb[:, :3]
        assert np.min(np.linalg.norm(xa - xb, axis=1)) >= d_s - 1e-9


def _constrained_steps(p, k: int, count: int, seed: int):
    """Seeded single steps of one agent heading for its goal with k neighbours 2.45-3.5 m
    ahead, where holding the previous input keeps to every plane (the case the guarantee
    needs); yields (x0, goal, u_prev, rows)."""
    rng = np.random.default_rng(seed)
    t = p.T_c * np.arange(p.N_D)[:, None]
    made = 0
    while made < count:
        x0 = np.concatenate(
            [rng.uniform(0, 20, 3), rng.uniform(-0.3, 0.3, 2), rng.uniform(-np.pi, np.pi, 1)]
        )
        heading = rng.normal(size=3)
        heading /= np.linalg.norm(heading)
        goal = x0[:3] + 15.0 * heading
        u_prev = np.concatenate([rng.uniform(-2.5, 2.5, 3), rng.uniform(-0.07, 0.07, 3)])
        own = formulation.predict_positions(x0[None], u_prev[None, None], p)[0][: p.N_D]
        others = []
        for _ in range(k):
            d = heading + rng.normal(0, 0.5, 3)
            d /= np.linalg.norm(d)
            others.append(own + d * rng.uniform(2.45, 3.5) + rng.uniform(-1, 1, 3) * t)
        others = np.array(others)
        planes = formulation.separation_planes(own, others, p)
        if np.min(np.einsum("jkc,kc->jk", planes[..., :3], own) - planes[..., 3]) < 0:
            continue
        made += 1
        yield x0, goal, u_prev, np.concatenate([others, planes], axis=-1)


def test_the_compiled_solver_agrees_with_ipopt_on_single_constrained_steps():
    """The augmented-Lagrangian Gauss-Newton in C against IPOPT on the same problem (the hard
    half-planes with their slacks, the collision term, the levelling terms): the same moves,
    the same cost, the constraints held; on enough steps that some plane is active."""
    p, limits, k = SAFE.mpc, SAFE.limits, 3
    assert p.separation is Separation.HALF_PLANE
    reference = AgentProblem(p, limits, k, solver=Solver.IPOPT)
    fast = NativeGaussNewton(p, threads=1)
    active = 0
    for x0, goal, u_prev, rows in _constrained_steps(p, k, count=40, seed=1):
        lb, ub = formulation.move_bounds(u_prev, p, limits)
        ref = reference.solve(x0, goal, u_prev, rows)
        out = fast.solve(
            x0[None], goal[None], u_prev[None], lb[None], ub[None], u_prev[None], [rows]
        )
        assert ref.outcome.success and out.success[0]
        assert ref.outcome.violation <= 1e-6 and out.violation[0] <= 1e-5
        np.testing.assert_allclose(out.x[0], ref.moves[0], atol=1e-3)
        c_ref = reference.cost(x0, goal, u_prev, rows, ref.moves)
        c_fast = reference.cost(x0, goal, u_prev, rows, out.x[0])
        assert c_fast == pytest.approx(c_ref, rel=1e-5)
        active += bool(np.min(reference.separation(rows, out.x[0], x0, goal, u_prev)) < 1e-5)
    assert active >= 10


@pytest.mark.parametrize("name", ["swap-50", "random-30"])
def test_crowds_arrive_and_keep_D(name):
    s, _ = flown(name)
    assert s["reached"]
    assert s["min_separation_m"] >= SAFE.mpc.D


@pytest.mark.parametrize("n", [2, 4])
def test_ipopt_and_the_compiled_path_both_keep_D_in_closed_loop(n):
    """The reference (IPOPT on each agent's constrained problem) flies the same preset and
    keeps D too; flight times differ by up to 2.4 s on the symmetric cases (docs/safety.md)."""
    from controllers.mpc.distributed import DistributedMPC
    from controllers.solvers.nlp import Solver as S
    from mjdmpc.loop import Run, run_closed_loop
    from mjdmpc.sim.plant import KinematicPlant

    scn, params = scenario.paper_scenario(n), SAFE.mpc
    for solver in (S.IPOPT, S.NATIVE):
        ctrl = DistributedMPC(scn.goals, params, SAFE.limits, solver=solver)
        rec, outcome, err = run_closed_loop(
            ctrl, KinematicPlant(scn.initial_state(), params.T_c), scn.goals, t_max=30.0
        )
        run = Run(
            scn.name, "distributed", "safe", "kinematic", params, SAFE.limits, rec, outcome, {}, err
        )
        s = run.summary()
        assert s["reached"] and s["min_separation_m"] >= params.D
