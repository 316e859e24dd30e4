"""Checks of a run request before any work: what cannot fly is refused, what will fly badly is
said, each naming the UAV, the values and the limit.

Errors (:class:`mjdmpc.scenario.ScenarioError`): two UAVs with the same goal, or goals closer
than D (the MPC cannot settle both: one would hold the other off its goal). Warnings (returned,
logged by the caller): a goal out of reach within the time limit at the speed bound, and rate
bounds under which a UAV cannot stop within what the MPC predicts (it overshoots its goal).
"""

from __future__ import annotations

import itertools

import numpy as np

from controllers.parameters import MPCParameters, VehicleLimits
from mjdmpc.metrics import R_GOAL
from mjdmpc.scenario import Scenario, ScenarioError


def check(
    scenario: Scenario, params: MPCParameters, limits: VehicleLimits, t_max: float
) -> list[str]:
    """Raises ScenarioError for a request that cannot settle; returns warnings for the rest."""
    _check_goals(scenario, params.D)
    return _reach_warnings(scenario, limits, params, t_max) + _braking_warnings(limits, params)


def _check_goals(scenario: Scenario, D: float) -> None:
    goals = scenario.goals
    for i, j in itertools.combinations(range(scenario.n), 2):
        d = float(np.linalg.norm(goals[i] - goals[j]))
        if d < D:
            what = "the same goal as" if d == 0.0 else f"a goal {d:.3g} m from that of"
            raise ScenarioError(
                f"{scenario.source}: agents[{j}].goal: UAV {j + 1} has {what} UAV {i + 1} "
                f"({goals[j].tolist()} and {goals[i].tolist()}), closer than D = {D} m: "
                "both cannot settle"
            )


def min_flight_time(
    distance: np.ndarray, v_max: float, accel: float, T_c: float, r_goal: float = R_GOAL
) -> np.ndarray:
    """A lower bound of the time to come within ``r_goal`` of a goal ``distance`` away, from
    rest, at |v| <= v_max and |a| <= accel per axis (body axes at level attitude, as the
    bounds are), with inputs held over each control step T_c (so a speed step counts from the
    start of its step), (n, 3) -> (n,) [s]: the slowest axis decides; arriving needs no
    braking."""
    norm = np.linalg.norm(distance, axis=1, keepdims=True)
    d = np.abs(distance) * np.clip(1.0 - r_goal / np.maximum(norm, 1e-12), 0.0, None)
    reach_v = d >= v_max**2 / (2.0 * accel)
    t = np.where(reach_v, d / v_max + v_max / (2.0 * accel), np.sqrt(2.0 * d / accel))
    return np.maximum(t.max(axis=1) - T_c / 2.0, 0.0)


def _reach_warnings(
    scenario: Scenario, limits: VehicleLimits, params: MPCParameters, t_max: float
) -> list[str]:
    accel = float(limits.du_max(params.T_c)[0]) / params.T_c
    need = min_flight_time(scenario.goals - scenario.starts, limits.v_max, accel, params.T_c)
    return [
        f"UAV {i + 1}'s goal is {np.linalg.norm(scenario.goals[i] - scenario.starts[i]):.1f} m "
        f"away: at v_max = {limits.v_max} m/s and {accel:.3g} m/s^2 it needs at least "
        f"{need[i]:.1f} s, more than the time limit of {t_max:g} s (--t-max)"
        for i in np.flatnonzero(need > t_max)
    ]


def _braking_warnings(limits: VehicleLimits, params: MPCParameters) -> list[str]:
    accel = float(limits.du_max(params.T_c)[0]) / params.T_c
    stop = limits.v_max**2 / (2.0 * accel)
    ahead = params.N_p * params.T_c * limits.v_max
    if stop <= ahead:
        return []
    return [
        f"at the rate bound ({accel:.3g} m/s^2, rate_reading {limits.rate_reading.value}) a UAV "
        f"needs {stop:.1f} m to stop from v_max = {limits.v_max} m/s, but the MPC looks only "
        f"{ahead:.1f} m ahead (N_p T_c v_max): expect it to overshoot its goal by up to "
        f"~{stop:.1f} m"
    ]
