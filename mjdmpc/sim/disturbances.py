"""What the simulated world does that the velocity loops do not model: wind, gusts, drag, a mass
mismatch, a motor lag.

Frames: world ENU. Units SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Disturbances:
    """What the simulated world does that the velocity loops do not model."""

    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant wind velocity, world ENU (m/s)."""
    gust_std: float = 0.0
    """Stationary standard deviation of each gust component, per vehicle and axis (m/s)."""
    gust_tau: float = 2.0
    """Correlation time of the gusts (first-order Gauss-Markov process) (s)."""
    c_d: float = 0.25
    """Linear drag coefficient on the air-relative velocity, F = c_d (m / M_REF) (w - v), of the
    1.2 kg reference quadrotor (other vehicles' scale with their mass, so the drag's time constant
    stays the same), applied at the centre of mass in still air too; 0 gives a vacuum
    (N s/m)."""
    mass_scale: float = 1.0
    """Simulated mass and inertia over the MJCF's (the loops keep the MJCF's values)."""
    motor_tau: float = 0.0
    """Time constant of a first-order lag on every actuator control; 0 for none (s)."""

    def __post_init__(self) -> None:
        if len(self.wind) != 3 or not all(math.isfinite(w) for w in self.wind):
            raise ValueError(f"wind must be three finite components, got {self.wind}")
        for name in ("gust_std", "c_d", "motor_tau"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and non-negative, got {value}")
        for name in ("gust_tau", "mass_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive, got {value}")
        if self.c_d == 0.0 and (any(self.wind) or self.gust_std > 0.0):
            raise ValueError(f"wind {self.wind} and gusts {self.gust_std} need c_d > 0, got 0")
