"""The paper's 2- to 5-UAV cases in closed loop, both presets, both controllers.

Each case is flown once per session (about 30 s in all) and every test reads the result.
"""

import functools

import pytest

from mjdmpc import runner, scenario
from mjdmpc.experiments import paper
from mjdmpc.runner import ControllerKind, RunRequest

CASES = [(n, c) for n in (2, 3, 4, 5) for c in ("centralized", "distributed")]

PAPER_PRESET_SEPARATION = {
    (2, "centralized"): 0.246, (3, "centralized"): 0.052,
    (4, "centralized"): 0.026, (5, "centralized"): 0.068,
    (2, "distributed"): 0.009, (3, "distributed"): 0.004,
    (4, "distributed"): 0.004, (5, "distributed"): 0.013,
}  # fmt: skip
"""Minimum separations [m] the faithful reading gives (measured 2026-12-14, README Table III):
a regression check, not the paper's claim (it reports > 2 m)."""


@functools.cache
def summary(n: int, controller: str, preset: str) -> dict:
    req = RunRequest(scenario.paper_scenario(n), ControllerKind(controller), preset, t_max=30.0)
    return runner.execute(req, progress=False).summary()


@pytest.mark.parametrize("n,controller", CASES)
def test_paper_preset_reaches_the_goals_in_table_III_time(n, controller):
    s = summary(n, controller, "paper")
    assert s["reached"]
    if (n, controller) == (5, "centralized"):
        pytest.xfail(
            "faithful centralized MPC with 5 UAVs: 13.4 s against Table III's 9.2 s -- the hard "
            "constraint at the first prediction step is infeasible when UAV 5 meets the others "
            "in the centre and the elastic fallback slows them (docs/paper.md, 'The paper preset')"
        )
    assert s["flight_time_s"] == pytest.approx(paper.paper_flight_time(n, controller), rel=0.10)


@pytest.mark.parametrize("n,controller", CASES)
def test_paper_preset_separation_is_what_it_was_measured(n, controller):
    s = summary(n, controller, "paper")
    assert s["min_separation_m"] == pytest.approx(PAPER_PRESET_SEPARATION[n, controller], abs=0.05)
    assert s["min_separation_m"] < s["D_m"]  # the faithful reading does not keep D


@pytest.mark.parametrize("n,controller", CASES)
def test_safe_preset_keeps_D_and_flies_within_1_2_times_table_III(n, controller):
    s = summary(n, controller, "safe")
    assert s["reached"]
    assert s["min_separation_m"] >= 2.0
    assert s["flight_time_s"] <= 1.2 * paper.paper_flight_time(n, controller)


@pytest.mark.parametrize("preset", ["paper", "safe"])
@pytest.mark.parametrize("n,controller", CASES)
def test_no_bound_violations_and_no_solver_failures(n, controller, preset):
    s = summary(n, controller, preset)
    assert s["bound_violations"] == 0
    assert s["solver_failures"] == 0
    if controller == "distributed":
        assert 1 <= s["iterations_mean"] and s["iterations_max"] <= 5


def test_decentralized_baseline_collides_so_the_checks_are_not_vacuous():
    seps = [summary(n, "decentralized", "safe")["min_separation_m"] for n in (4, 5)]
    assert min(seps) < 2.0


def test_head_on_swap_along_one_axis():
    """grid-2: two UAVs swapping places along x, exactly face to face. Without the
    right-hand rule the distributed MPC deadlocks; with it both controllers pass."""
    import dataclasses

    from controllers.mpc.distributed import DistributedMPC
    from mjdmpc.loop import Outcome, run_closed_loop
    from mjdmpc.sim.plant import KinematicPlant

    for controller in ("centralized", "distributed"):
        s = summary_of(
            RunRequest(scenario.load("grid-2"), ControllerKind(controller), "safe", t_max=20.0)
        )
        assert s["reached"] and s["min_separation_m"] >= 2.0, controller
    s = scenario.load("grid-2")
    params = dataclasses.replace(runner.presets.get("safe").mpc, right_hand=0.0)
    _, outcome, _ = run_closed_loop(
        DistributedMPC(s.goals, params),
        KinematicPlant(s.initial_state(), params.T_c),
        s.goals,
        t_max=20.0,
    )
    assert outcome is Outcome.TIME_LIMIT  # face to face for good


def summary_of(request: RunRequest) -> dict:
    return runner.execute(request, progress=False).summary()
