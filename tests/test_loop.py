"""The closed loop and its recording: saved, reloaded, kept when a run fails part-way."""

import json

import numpy as np

from controllers.mpc.distributed import DistributedMPC
from mjdmpc import loop, recorder
from mjdmpc.scenario import paper_scenario
from mjdmpc.sim.plant import KinematicPlant

REQUIRED = {
    "scenario",
    "n",
    "controller",
    "preset",
    "plant",
    "reached",
    "flight_time_s",
    "settle_time_s",
    "overshoot_m",
    "min_separation_m",
    "bound_violations",
    "solver_failures",
    "step_time_s",
    "iterations_mean",
}


class FailingPlant(KinematicPlant):
    """A kinematic plant that breaks at its sixth interval."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls = 0

    def step(self, u):
        self.calls += 1
        if self.calls == 6:
            raise FloatingPointError("the plant diverged")
        return super().step(u)


def make_run(plant_cls=KinematicPlant, t_max=3.0):
    s = paper_scenario(2)
    ctrl = DistributedMPC(s.goals)
    plant = plant_cls(s.initial_state(), 0.2)
    rec, outcome, err = loop.run_closed_loop(ctrl, plant, s.goals, t_max=t_max)
    return loop.Run(
        s.name,
        "distributed",
        "paper",
        "kinematic",
        ctrl.params,
        ctrl.limits,
        rec,
        outcome,
        plant.summary(),
        err,
    )


def test_the_record_has_its_documented_shapes():
    a = make_run().recorder.arrays()
    k = 15
    assert a["t"].shape == (k + 1,)
    assert a["states"].shape == (k + 1, 2, 6)
    assert a["inputs"].shape == (k, 2, 6)
    assert a["predictions"].shape == (k, 2, 3, 3)
    assert a["fine_positions"].shape == (1 + 10 * k, 2, 3)
    assert a["fine_t"][-1] == a["t"][-1]
    np.testing.assert_allclose(a["fine_positions"][-1], a["states"][-1, :, :3])
    assert np.all(a["iterations"] >= 1)


def test_summary_has_the_required_fields_and_round_trips(tmp_path):
    run = make_run()
    s = run.summary()
    assert REQUIRED <= set(s)
    assert set(s["step_time_s"]) == {"min", "mean", "median", "max", "std"}
    npz, js = recorder.save(tmp_path / "run", run.recorder.arrays(), s)
    arrays, summary = recorder.load_run(npz)
    assert summary == json.loads(js.read_text())
    np.testing.assert_array_equal(arrays["inputs"], run.recorder.arrays()["inputs"])


def test_a_run_that_fails_part_way_keeps_what_it_recorded():
    run = make_run(FailingPlant)
    assert run.outcome is loop.Outcome.FAILED
    assert "FloatingPointError: the plant diverged" in run.error
    assert run.recorder.n_steps == 5
    s = run.summary()
    assert s["outcome"] == "failed" and s["steps"] == 5 and not s["reached"]


def test_the_loop_stops_once_every_uav_has_settled():
    s = paper_scenario(2)
    starts = np.hstack([s.goals, np.zeros((2, 3))])  # already there
    rec, outcome, _ = loop.run_closed_loop(
        DistributedMPC(s.goals), KinematicPlant(starts, 0.2), s.goals, t_max=30.0, hold_s=1.0
    )
    assert outcome is loop.Outcome.SETTLED and rec.n_steps == 5


def test_the_median_agent_solve_is_recorded_per_step_and_summarised():
    """Distributed: every step's median single-agent solve, positive and below the step's
    wall time; the summary is their median. Centralized (no agent solves): NaN and None."""
    from controllers.mpc.centralized import CentralizedMPC

    run = make_run()
    a, s = run.recorder.arrays(), run.summary()
    per_step = a["agent_solve_median_s"]
    assert per_step.shape == a["step_time_s"].shape
    assert np.all(per_step > 0) and np.all(per_step < a["step_time_s"])
    assert s["agent_solve_median_s"] == np.median(per_step)

    sc = paper_scenario(2)
    ctrl = CentralizedMPC(sc.goals)
    rec, outcome, err = loop.run_closed_loop(
        ctrl, KinematicPlant(sc.initial_state(), 0.2), sc.goals, t_max=1.0
    )
    summary = loop.Run(
        sc.name, "centralized", "paper", "kinematic", ctrl.params, ctrl.limits, rec, outcome,
        {}, err,
    ).summary()  # fmt: skip
    assert np.all(np.isnan(rec.arrays()["agent_solve_median_s"]))
    assert summary["agent_solve_median_s"] is None


def test_the_real_time_factor_is_simulated_time_over_the_loops_wall_time():
    """The loop's wall clock is recorded at every step, rising from 0; it holds at least the
    controller's compute time; the factor is duration over the last wall reading."""
    run = make_run()
    a, s = run.recorder.arrays(), run.summary()
    wall = a["wall_s"]
    assert wall.shape == a["t"].shape and wall[0] == 0.0 and np.all(np.diff(wall) > 0)
    assert np.all(np.diff(wall) >= a["step_time_s"])
    assert s["wall_time_s"] == wall[-1]
    assert s["realtime_factor"] == s["duration_s"] / s["wall_time_s"]
