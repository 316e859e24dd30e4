"""The plant interface the closed loop drives, and the kinematic plant.

A plant advances the UAVs over one control interval ``T_c`` under a held body-velocity
command and reports the MPC state at the end, plus the positions it passed through at its own
(finer) resolution, so that separations are checked between control samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from controllers import kinematics


@dataclass(frozen=True)
class PlantStep:
    """What a plant reports after one control interval.

    Attributes:
        state: (n, 6) MPC state [x, y, z, phi, theta, psi] at the end of the interval
            (ENU world, metres, Z-Y-X Euler angles in radians).
        fine_positions: (m, n, 3) positions at the plant's own resolution over (t, t + T_c];
            the last row equals ``state[:, :3]``.
        info: plant-specific per-interval diagnostics (arrays), recorded as time series.
    """

    state: np.ndarray
    fine_positions: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


class Plant(Protocol):
    """What the closed loop needs of a plant."""

    n: int
    T_c: float

    def reset(self) -> np.ndarray:
        """Returns the (n, 6) initial MPC state."""

    def step(self, u: np.ndarray) -> PlantStep:
        """Holds the (n, 6) body-velocity command u for T_c seconds."""

    def summary(self) -> dict:
        """Plant-specific run metrics, JSON-serialisable."""


class KinematicPlant:
    """The paper's kinematic model (eqs. 5-6) integrated with RK4 at ``T_c / substeps``.

    Args:
        initial_state: (n, 6) initial state.
        T_c: control interval [s].
        substeps: RK4 steps per control interval (the plant integrates finer than T_c).
    """

    def __init__(self, initial_state: np.ndarray, T_c: float, substeps: int = 10):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps!r}")
        self._initial = np.array(initial_state, dtype=float)
        if self._initial.ndim != 2 or self._initial.shape[1] != kinematics.NX:
            raise ValueError(f"initial_state must have shape (n, 6), got {self._initial.shape}")
        self.n = self._initial.shape[0]
        self.T_c = float(T_c)
        self.substeps = int(substeps)
        self._state = self._initial.copy()

    def reset(self) -> np.ndarray:
        self._state = self._initial.copy()
        return self._state.copy()

    def step(self, u: np.ndarray) -> PlantStep:
        h = self.T_c / self.substeps
        fine = np.empty((self.substeps, self.n, 3))
        x = self._state
        for s in range(self.substeps):
            x = kinematics.rk4_step(x, u, h)
            fine[s] = x[:, :3]
        self._state = x
        return PlantStep(state=x.copy(), fine_positions=fine)

    def summary(self) -> dict:
        return {"substeps_per_T_c": self.substeps}
