"""The centralized problem's structured Hessian (for IPOPT) against CasADi's automatic one."""

import casadi as ca
import numpy as np
import pytest

from controllers.mpc import centralized
from controllers.mpc.centralized import CentralizedMPC
from controllers.parameters import MPCParameters
from controllers.solvers import native
from controllers.solvers.nlp import Solver
from mjdmpc import metrics, presets
from mjdmpc.loop import run_closed_loop
from mjdmpc.scenario import paper_scenario
from mjdmpc.sim.plant import KinematicPlant

CASES = {
    "paper": presets.get("paper").params_for("centralized"),
    "safe": presets.get("safe").params_for("centralized"),
    "N_D>N_p": MPCParameters(N_p=3, N_c=2, N_D=5, D_margin=0.2, right_hand=0.1),
}


def _automatic(w, par, f, g):
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
    hess = ca.hessian(lam_f * f + ca.dot(lam_g, g), w)[0]
    return ca.Function("automatic", [w, par, lam_f, lam_g], [hess])


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("n", [1, 2, 4])
def test_structured_hessian_equals_casadis_automatic_one(case, n):
    rng = np.random.default_rng(n)
    limits = presets.get("safe").limits
    goals = rng.uniform(-10, 10, (n, 3))
    mpc = CentralizedMPC(goals, CASES[case], limits, structured_hessian=True)
    w, par, f, g = mpc.problem
    automatic = _automatic(w, par, f, g)
    for objective in (1.0, 0.3, 0.0):  # IPOPT's restoration phase asks for lam_f = 0
        x = rng.uniform(-1.0, 1.0, w.numel())
        pv = rng.uniform(-8.0, 8.0, par.numel())
        lam = rng.normal(size=g.numel())
        expected = automatic(x, pv, objective, lam).full()
        got = mpc.hessian(x, pv, objective, lam).full()  # what IPOPT gets: the upper triangle
        np.testing.assert_allclose(
            got, np.triu(expected), rtol=0, atol=1e-10 * max(1.0, np.abs(expected).max())
        )


def test_the_elastic_problems_hessian_has_the_same_block_and_none_for_the_slacks():
    p = presets.get("safe")
    goals = np.array([[0.0, 0.0, 10.0], [5.0, 0.0, 10.0], [0.0, 5.0, 10.0]])
    mpc = CentralizedMPC(goals, p.params_for("centralized"), p.limits, structured_hessian=True)
    nx, n_slack = mpc.problem[0].numel(), len(mpc.pairs) * mpc.params.N_D
    rng = np.random.default_rng(7)
    x = rng.uniform(-1.0, 1.0, nx + n_slack)
    pv = rng.uniform(-5.0, 5.0, mpc.problem[1].numel())
    lam = rng.normal(size=mpc.problem[3].numel())
    got = mpc._elastic_hessian(x, pv, 0.5, lam)
    assert got.sparsity().size() == (nx + n_slack, nx + n_slack)
    np.testing.assert_array_equal(got.full()[:nx, :nx], mpc.hessian(x[:nx], pv, 0.5, lam).full())
    assert got.nnz() == nx * (nx + 1) // 2  # no entry in a slack's row or column


def test_ipopt_evaluates_the_structured_hessian():
    p = presets.get("safe")
    scn = paper_scenario(2)
    mpc = CentralizedMPC(scn.goals, p.params_for("centralized"), p.limits, solver=Solver.IPOPT)
    assert mpc.step(scn.initial_state()).failures == 0
    solver = mpc._solvers["exact"][0]._solver
    assert solver.get_function("nlp_hess_l").class_name() == "CallbackInternal"
    assert solver.stats()["n_call_nlp_hess_l"] > 0


def test_the_default_takes_the_structured_hessian_only_for_large_automatic_ones():
    goals = np.array([[0.0, 0.0, 10.0], [5.0, 0.0, 10.0]])
    paper, safe = presets.get("paper"), presets.get("safe")
    assert CentralizedMPC(goals, paper.params_for("centralized"), paper.limits).hessian is None
    assert CentralizedMPC(goals, safe.params_for("centralized"), safe.limits).hessian is not None
    one = CentralizedMPC(goals[:1], safe.params_for("centralized"), safe.limits)
    assert one.hessian is None  # one UAV, no pairs: CasADi's is faster
    long = MPCParameters(N_p=15, N_D=15, D_margin=0.2)  # H N_c = 15: too long to compile
    assert CentralizedMPC(goals, long, safe.limits).hessian is None
    assert centralized.STRUCTURED_MIN_SIZE > 0


def test_both_hessians_fly_the_same_closed_loop():
    p = presets.get("safe")
    params = p.params_for("centralized")
    scn = paper_scenario(3)
    runs = []
    for structured in (False, True):
        mpc = CentralizedMPC(
            scn.goals, params, p.limits, structured_hessian=structured, solver=Solver.IPOPT
        )
        plant = KinematicPlant(scn.initial_state(), params.T_c)
        rec, _, error = run_closed_loop(mpc, plant, scn.goals, t_max=20.0)
        assert error is None
        runs.append(rec.arrays())
    a, b = runs
    assert len(a["inputs"]) == len(b["inputs"])
    np.testing.assert_allclose(a["inputs"], b["inputs"], atol=1e-6)
    sep = [metrics.min_separation(r["fine_t"], r["fine_positions"]).distance_m for r in runs]
    assert sep[0] == pytest.approx(sep[1], abs=1e-6)


def test_without_a_compiler_it_warns_and_uses_casadis_hessian(monkeypatch):
    def no_compiler(*args):
        raise native.CompilerError("no C compiler found")

    monkeypatch.setattr(centralized, "CentralizedHessian", no_compiler)
    p = presets.get("safe")
    scn = paper_scenario(2)
    with pytest.warns(UserWarning, match="no C compiler found"):
        mpc = CentralizedMPC(scn.goals, p.params_for("centralized"), p.limits, solver=Solver.IPOPT)
    assert mpc.hessian is None
    step = mpc.step(scn.initial_state())
    assert step.failures == 0 and np.all(np.isfinite(step.u))


def test_a_failing_hessian_evaluation_falls_back_instead_of_crashing_the_step():
    p = presets.get("safe")
    scn = paper_scenario(2)
    mpc = CentralizedMPC(scn.goals, p.params_for("centralized"), p.limits, solver=Solver.IPOPT)

    def out_of_memory(*args):
        raise MemoryError("the team derivatives ran out of memory")

    mpc.hessian.hessian = out_of_memory
    mpc._elastic_hessian.hessian = out_of_memory
    step = mpc.step(scn.initial_state())  # IPOPT sees evaluation errors; the L-BFGS retry solves
    assert not mpc._solvers["exact"][0]._solver.stats()["success"]
    assert np.all(np.isfinite(step.u))


def test_bad_settings_are_named():
    goals = np.zeros((2, 3))
    with pytest.raises(
        ValueError, match="structured_hessian must be True, False or None, got 'yes'"
    ):
        CentralizedMPC(goals, structured_hessian="yes")
