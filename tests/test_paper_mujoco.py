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

REFERENCE = {
    (2, "centralized"): (12.51, 2.134),
    (2, "distributed"): (13.30, 2.168),
    (3, "centralized"): (13.50, 2.104),
    (3, "distributed"): (14.38, 2.152),
    (4, "centralized"): (13.33, 2.095),
    (4, "distributed"): (14.13, 2.357),
    (5, "centralized"): (13.63, 2.168),
    (5, "distributed"): (16.63, 2.351),
}
"""Flight time (s) and smallest separation (m) of each case on the plant as it was before one
collision cylinder per vehicle, the actuators' wrench applied by the plant and the physics step
chosen from the loops (four feet, MuJoCo's site actuators, a fixed 2.5 ms)."""
FLIGHT_SPREAD_S = 2.2
"""The largest spread of one case's flight time on that plant when only the physics step
(2.5 or 1.25 ms) or the starts (moved by 1 mm, three seeds) changed: paper-5 centralized,
13.30 to 15.50 s (docs/mujoco.md)."""
SEPARATION_SPREAD_M = 0.135
"""The same for the smallest separation: paper-5 centralized, 2.033 to 2.168 m."""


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


def test_swap_10_on_mujoco_keeps_its_outcome():
    """A generated fleet that starts in the air: the same flight as on the plant before one hull
    per vehicle, the plant's actuation and the chosen step (10.34 s, 2.193 m), within the
    spreads measured there."""
    req = RunRequest(families.generate("swap-10"), ControllerKind.DISTRIBUTED, "safe", "mujoco")
    s = runner.execute(req, progress=False).summary()
    assert s["reached"] and s["plant_summary"]["uav_collision"] is False
    assert s["min_separation_m"] >= 2.0
    assert abs(s["flight_time_s"] - 10.34) <= FLIGHT_SPREAD_S
    assert abs(s["min_separation_m"] - 2.193) <= SEPARATION_SPREAD_M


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
    flight, separation = REFERENCE[(n, controller)]
    assert abs(s["flight_time_s"] - flight) <= FLIGHT_SPREAD_S
    assert abs(s["min_separation_m"] - separation) <= SEPARATION_SPREAD_M
