"""Step responses of one MuJoCo vehicle behind its velocity loops: rise time and overshoot.

A vehicle hovers at 5 m, level, in still air (the plant's drag), and at t = 0 its command steps
by ``amplitude`` along one axis: U (world x, the body's forward at yaw 0), W (up) or the yaw
rate. The response is the measured velocity (or yaw rate) over the amplitude.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.vehicle.velocity_loops import LoopRates, VelocityLoopGains
from mjdmpc.sim.mujoco_plant import Disturbances, MujocoVehicles


class StepAxis(enum.Enum):
    """What the command steps."""

    U = "U"
    W = "W"
    YAW_RATE = "yaw rate"


DEFAULT_AMPLITUDE = {StepAxis.U: 2.5, StepAxis.W: 2.5, StepAxis.YAW_RATE: 0.075}
"""The paper's limits: 2.5 m/s, 0.075 rad/s."""


@dataclass(frozen=True)
class StepResponse:
    """One step response."""

    axis: StepAxis
    amplitude: float
    """Size of the step (m/s or rad/s)."""
    t: np.ndarray
    """Times after the step, (k,) (s)."""
    response: np.ndarray
    """Measured response over the amplitude, (k,)."""
    tilt_max_deg: float
    """Largest tilt during the response (deg)."""
    saturated_fraction: float
    """Share of the loop periods in which the allocation cut the demand."""

    @property
    def rise_time(self) -> float:
        """Time from 10 % to 90 % of the step (s); inf when it never gets there."""
        above10 = np.flatnonzero(self.response >= 0.1)
        above90 = np.flatnonzero(self.response >= 0.9)
        if not above90.size:
            return math.inf
        return float(self.t[above90[0]] - self.t[above10[0]])

    @property
    def overshoot(self) -> float:
        """Peak above the step, a fraction of it (0 when none)."""
        return max(float(self.response.max()) - 1.0, 0.0)

    @property
    def settling_time(self) -> float:
        """Time after which the response stays within 10 % of the step (s)."""
        outside = np.flatnonzero(np.abs(self.response - 1.0) > 0.1)
        if not outside.size:
            return 0.0
        if outside[-1] == len(self.t) - 1:
            return math.inf
        return float(self.t[outside[-1] + 1])


def step_response(
    vehicle: str | Path,
    axis: StepAxis,
    amplitude: float | None = None,
    seconds: float = 6.0,
    *,
    gains: VelocityLoopGains | None = None,
) -> StepResponse:
    """Fly the step; ``vehicle`` is a built-in name or an MJCF path."""
    amplitude = DEFAULT_AMPLITUDE[axis] if amplitude is None else amplitude
    rates = LoopRates(T_c=0.01)
    fleet = MujocoVehicles(
        np.array([[0.0, 0.0, 5.0]]),
        np.zeros(1),
        rates,
        model_path=vehicle,
        gains=gains,
        disturbances=Disturbances(),
    )
    v_cmd = np.zeros((1, 3))
    psi_dot = np.zeros(1)
    for _ in range(round(1.0 / rates.T_inner)):  # settle the hover
        fleet.step(v_cmd, psi_dot)
    if axis is StepAxis.U:
        v_cmd[0, 0] = amplitude
    elif axis is StepAxis.W:
        v_cmd[0, 2] = amplitude
    else:
        psi_dot[0] = amplitude
    k = round(seconds / rates.T_inner)
    response, tilt, saturated = np.empty(k), 0.0, 0
    for j in range(k):
        out = fleet.step(v_cmd, psi_dot)
        twist = fleet.twist[0]
        R = fleet.rotations[0]
        if axis is StepAxis.U:
            response[j] = twist[0]
        elif axis is StepAxis.W:
            response[j] = twist[2]
        else:
            response[j] = (R @ twist[3:])[2]  # world z rate, the yaw rate at level attitude
        tilt = max(tilt, math.acos(max(-1.0, min(1.0, float(R[2, 2])))))
        saturated += int(out.saturated[0])
    return StepResponse(
        axis=axis,
        amplitude=amplitude,
        t=np.arange(1, k + 1) * rates.T_inner,
        response=response / amplitude,
        tilt_max_deg=math.degrees(tilt),
        saturated_fraction=saturated / k,
    )
