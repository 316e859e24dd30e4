"""The paper's cases flown on MuJoCo rigid-body quadrotors through the velocity loops.

The MPC is validated on richer dynamics: every UAV must still arrive and no two UAVs may touch.
Separation and flight time are reported beside the kinematic run's (README, "On MuJoCo"),
not held to D: the loops lag the commanded velocity, which the MPC does not model.
"""

import functools

import pytest

from mjdmpc import runner, scenario
from mjdmpc.runner import ControllerKind, RunRequest

CASES = [(n, c) for n in (2, 3, 4, 5) for c in ("centralized", "distributed")]


@functools.cache
def summary(n: int, controller: str, plant: str) -> dict:
    req = RunRequest(
        scenario.paper_scenario(n), ControllerKind(controller), "safe", plant, t_max=40.0
    )
    return runner.execute(req, progress=False).summary()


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
    assert s["bound_violations"] == 0
    assert s["plant_summary"]["tilt_max_deg"] < 35.0
