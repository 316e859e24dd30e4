"""The paper's cases flown on MuJoCo rigid-body quadrotors through the velocity loops.

The MPC is validated on richer dynamics: every UAV must still arrive, no two UAVs may touch,
and every pair keeps D: the loops lag the plan by up to 0.13 m per UAV and control step, which
the safe preset's margins cover (docs/safety.md). Flight times are reported beside the
kinematic run's (README, "On MuJoCo").
"""

import functools

import numpy as np
import pytest

from mjdmpc import families, metrics, runner, scenario
from mjdmpc.runner import ControllerKind, RunRequest

CASES = [(n, c) for n in (2, 3, 4, 5) for c in ("centralized", "distributed")]


@functools.cache
def summary(n: int, controller: str, plant: str) -> dict:
    req = RunRequest(
        scenario.paper_scenario(n), ControllerKind(controller), "safe", plant, t_max=40.0
    )
    return runner.execute(req, progress=False).summary()


def test_a_wall_flying_side_by_side_keeps_its_spacing_on_mujoco():
    """Parallel paths that never close in: the formation keeps its 4 m within 0.5 m (it came
    to 2.79 m while the UAVs were free to yaw off their paths, docs/safety.md)."""
    req = RunRequest(families.generate("wall-5"), ControllerKind.DISTRIBUTED, "safe", "mujoco")
    s = runner.execute(req, progress=False).summary()
    assert s["reached"] and s["plant_summary"]["uav_collision"] is False
    assert s["min_separation_m"] >= families.SPACING - 0.5


def test_paper_5_on_mujoco_arrives_level_and_stays_level():
    req = RunRequest(
        scenario.paper_scenario(5), ControllerKind.DISTRIBUTED, "safe", "mujoco", t_max=90.0,
        hold_s=60.0,
    )  # fmt: skip
    run = runner.execute(req, progress=False)
    s, a = run.summary(), run.recorder.arrays()
    assert s["outcome"] == "settled"
    after = a["t"] >= s["flight_time_s"] + 10.0
    assert np.max(metrics.tilt(a["states"][after])) <= 0.05
    assert s["final_tilt_max_rad"] <= 0.05


@pytest.mark.parametrize("n,controller", CASES)
def test_every_uav_arrives_on_mujoco_without_contact(n, controller):
    s = summary(n, controller, "mujoco")
    kin = summary(n, controller, "kinematic")
    print(
        f"paper-{n} {controller}: flight {s['flight_time_s']:.2f} s (kinematic "
        f"{kin['flight_time_s']:.2f} s), min separation {s['min_separation_m']:.3f} m "
        f"(kinematic {kin['min_separation_m']:.3f} m)"
    )
    assert s["error"] is None
    assert s["reached"]
    assert s["plant_summary"]["uav_collision"] is False
    assert s["min_separation_m"] >= 2.0
    assert s["bound_violations"] == 0
    assert s["plant_summary"]["tilt_max_deg"] < 35.0
