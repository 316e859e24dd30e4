"""Parameter sets: the MPC's (Table I) and the vehicle's limits (Section IV).

Field names follow the paper's symbols. Defaults are Table I and Section IV exactly; the
project's own preset is built in ``mjdmpc.presets`` from these same types.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields

import numpy as np


class RateReading(enum.Enum):
    """How the paper's rate-of-change bound (0.25 and 0.005) is read.

    PER_STEP: |u_k - u_{k-1}| <= a each control step T_c (the reading that reproduces Table III).
    PER_SECOND: |u_k - u_{k-1}| / T_c <= a, i.e. a in m/s^2 and rad/s^2 (eq. 17 literally).
    """

    PER_STEP = "per-step"
    PER_SECOND = "per-second"


def _check_finite_positive(obj: object, allow_zero: tuple[str, ...] = ()) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not math.isfinite(value):
            raise ValueError(f"{type(obj).__name__}.{f.name} must be finite, got {value!r}")
        if value < 0 or (value == 0 and f.name not in allow_zero):
            bound = ">= 0" if f.name in allow_zero else "> 0"
            raise ValueError(f"{type(obj).__name__}.{f.name} must be {bound}, got {value!r}")


@dataclass(frozen=True)
class MPCParameters:
    """Controller parameters (Table I), plus what the paper leaves open.

    The last four fields are this project's extensions; their defaults reproduce the paper's
    algorithm exactly (collision term at the first prediction step, exact D, no tie-break).
    """

    w_x: float = 10.0
    """Tracking weight on x [1/m^2]."""
    w_y: float = 10.0
    """Tracking weight on y [1/m^2]."""
    w_z: float = 10.0
    """Tracking weight on z [1/m^2]."""
    w_u: float = 1.0
    """Input-smoothness weight on ||Delta u||^2 [s^2/m^2 and s^2/rad^2]."""
    w_ij: float = 1000.0
    """Collision-penalty weight of G_D (distributed MPC) [1/m^2]."""
    N_p: int = 3
    """Prediction horizon [control steps]."""
    N_c: int = 1
    """Control horizon [moves]; the last move is held to the end of the prediction horizon."""
    T_c: float = 0.2
    """Control interval [s]."""
    K_i: float = 1.0
    """Initial value of the input-change measure K_i of the distributed iteration [m/s]."""
    P_max: int = 5
    """Maximum number of distributed (Jacobi) iterations per control step."""
    eps: float = 0.1
    """Convergence threshold on max_i ||u_i^P - u_i^(P-1)||_inf [m/s, rad/s]."""
    D: float = 2.0
    """Minimum accepted distance between two UAVs [m]."""
    w_i: float = 1.0
    """Jacobi update weight, u^P = w_i u* + (1 - w_i) u^(P-1), 0 < w_i <= 1 (not in the paper)."""
    N_D: int = 1
    """Collision look-ahead: prediction steps 1..N_D carry the collision term/constraint
    (paper: 1). The prediction runs to max(N_p, N_D); the tracking cost covers steps 1..N_p."""
    D_margin: float = 0.0
    """Safety margin added to D inside the controllers' collision term/constraint [m]."""
    right_hand: float = 0.0
    """Right-hand-rule offset [m]: an agent sees its neighbours shifted this far to its left,
    so a head-on conflict is resolved by both passing on the right (0 = off, the paper)."""

    def __post_init__(self) -> None:
        for name in ("N_p", "N_c", "P_max", "N_D"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"MPCParameters.{name} must be an integer >= 1, got {value!r}")
        _check_finite_positive(
            self, allow_zero=("w_x", "w_y", "w_z", "w_u", "w_ij", "D_margin", "right_hand")
        )
        if self.N_c > self.N_p:
            raise ValueError(f"MPCParameters.N_c must be <= N_p = {self.N_p}, got {self.N_c!r}")
        if self.K_i <= self.eps:
            raise ValueError(
                f"MPCParameters.K_i must be > eps = {self.eps!r} (else no iteration runs), "
                f"got {self.K_i!r}"
            )
        if not 0.0 < self.w_i <= 1.0:
            raise ValueError(f"MPCParameters.w_i must be in (0, 1], got {self.w_i!r}")
        if self.right_hand > self.D_margin:
            raise ValueError(
                f"MPCParameters.right_hand must be <= D_margin = {self.D_margin!r} (the shifted "
                f"neighbour must still keep D), got {self.right_hand!r}"
            )

    @property
    def horizon(self) -> int:
        """Steps predicted: max(N_p, N_D)."""
        return max(self.N_p, self.N_D)

    @property
    def D_eff(self) -> float:
        """Distance the controllers keep in their predictions [m]: D + D_margin."""
        return self.D + self.D_margin

    @property
    def tracking_weights(self) -> np.ndarray:
        """(3,) [w_x, w_y, w_z]."""
        return np.array([self.w_x, self.w_y, self.w_z])


@dataclass(frozen=True)
class VehicleLimits:
    """Input bounds of Section IV (from the paper's ref. [45]), per UAV, body frame FLU."""

    v_max: float = 2.5
    """Bound on |U|, |V|, |W| [m/s]."""
    omega_max: float = 0.075
    """Bound on |P|, |Q|, |R| [rad/s]."""
    dv_max: float = 0.25
    """Rate bound on U, V, W [m/s per step, or m/s^2 when rate_reading is PER_SECOND]."""
    domega_max: float = 0.005
    """Rate bound on P, Q, R [rad/s per step, or rad/s^2 when rate_reading is PER_SECOND]."""
    rate_reading: RateReading = RateReading.PER_STEP
    """How dv_max and domega_max are read."""

    def __post_init__(self) -> None:
        _check_finite_positive(self)
        if not isinstance(self.rate_reading, RateReading):
            raise ValueError(
                f"VehicleLimits.rate_reading must be one of "
                f"{[r.value for r in RateReading]}, got {self.rate_reading!r}"
            )

    @property
    def u_max(self) -> np.ndarray:
        """(6,) bound on |u| [m/s x3, rad/s x3]."""
        return np.array([self.v_max] * 3 + [self.omega_max] * 3)

    def du_max(self, T_c: float) -> np.ndarray:
        """(6,) bound on |u_k - u_{k-1}| over one control step of T_c seconds."""
        per = np.array([self.dv_max] * 3 + [self.domega_max] * 3)
        return per * T_c if self.rate_reading is RateReading.PER_SECOND else per
