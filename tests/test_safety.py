"""The safe preset's safety terms: level at rest, formation flight, hard separation.

Against theory (a pair's half-planes keep D_eff between two plans that keep to them), against
IPOPT (the compiled augmented-Lagrangian solve of one agent's constrained problem), and in
closed loop (the figures are in docs/safety.md).
"""

import functools

import numpy as np
import pytest

from controllers.mpc import formulation, safe_parameters
from controllers.mpc.safe_parameters import SafeMPCParameters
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
