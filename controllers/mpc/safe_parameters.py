"""The safe preset's additions to Table I: levelling terms and hard separation constraints.

:class:`SafeMPCParameters` extends :class:`controllers.parameters.MPCParameters` (so every
controller, scenario override and run record takes it where it takes Table I's), with:

* ``w_att`` and ``w_omega``: costs on the predicted roll and pitch and on the body rates. The
  paper's cost penalises input changes only; at the goal, at zero speed, the position no longer
  depends on the body rates, so a UAV that arrives turning keeps turning. These terms level it.
* ``theta_max`` and ``w_theta``: the pitch guard, a steep price on a predicted pitch beyond
  theta_max, which keeps the model's Euler angles away from their singularity at +-90 deg.
* ``separation = Separation.HALF_PLANE``: beside the paper's soft collision term G_D, every
  agent keeps, at each look-ahead step, to its side of the plane that halves the segment
  between its own and each neighbour's shared predictions (buffered Voronoi cells, Zhou et al.
  2017; the linearised constraints of Luis and Schoellig's DMPC), as a hard constraint with an
  exact-penalty slack priced ``w_slack`` where it cannot be met. Both agents of a pair build
  the same plane from the same messages, so their new plans are D + D_sep_margin apart at every
  look-ahead step whenever both constraints hold (docs/safety.md).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from controllers.parameters import MPCParameters


class Separation(enum.Enum):
    """How an agent keeps its neighbours at D_eff.

    PENALTY: the paper's G_D, a soft term on the distance to the shifted shared predictions.
    HALF_PLANE: hard half-plane (buffered Voronoi) constraints with an exact-penalty slack.
    """

    PENALTY = "penalty"
    HALF_PLANE = "half-plane"


@dataclass(frozen=True)
class SafeMPCParameters(MPCParameters):
    """Table I's parameters plus the safe preset's levelling terms and separation mode."""

    w_att: float = 50.0
    """Weight on phi_k^2 + theta_k^2 at prediction steps 1..N_p [1/rad^2]."""
    w_omega: float = 100.0
    """Weight on P^2 + Q^2 + R^2 of every move [s^2/rad^2]."""
    w_R_formation: float = 5000.0
    """Added to w_omega on R^2 (the yaw rate) for an agent in formation: a neighbour holds
    its distance over the look-ahead and none closes in [s^2/rad^2]. In formation the agent
    holds its heading: the body-velocity box makes a level UAV faster when it yaws 45 deg off
    its path, a saddle that a real plant's noise tips either way, and a yawing multirotor's
    world velocity turns with its heading error, bending parallel paths together. In a
    conflict, turning is how it swerves at full speed, and the term is off."""
    separation: Separation = Separation.HALF_PLANE
    """How neighbours are kept apart: the paper's soft G_D alone (PENALTY), or G_D and the
    hard half-plane constraints (HALF_PLANE)."""
    D_sep_margin: float = 0.1
    """Margin on D of the hard half-plane constraints [m]: they keep D + D_sep_margin between
    two plans at every look-ahead step, under the collision term's D_eff; it covers the path
    between samples (0.2 s apart) and the first step's rounding."""
    rho: float = 1e6
    """Penalty parameter of the compiled solver's augmented Lagrangian on the half-planes
    [1/m^2]: where the planes cannot be met within AL_MAX_ITER multiplier updates, it sets how
    far the solve leaves them (about lambda / (2 rho))."""
    w_slack: float = 1e6
    """Price of one metre of half-plane violation (exact l1 penalty) [cost units/m]: the slack
    is used only where no input meets the constraints."""
    theta_max: float = 1.4
    """Pitch guard [rad]: the predicted |theta_k| above it is priced ``w_theta`` at every
    look-ahead step. The model's Euler rates are singular at +-90 deg, and in a dense crowd the
    tracking term can tilt a UAV there (the body-velocity box lets a tilted UAV climb faster):
    swap-500 peaks at 1.27 rad, swap-1000 reached 1.5704 rad without the guard. Over the
    look-ahead H = 8 steps the guard is seen 1.6 s ahead: braking a pitch rate of sqrt(2)
    omega_max at sqrt(2) domega_max a step takes 0.16 rad, and the look-ahead sees 0.17 rad
    (docs/safety.md, "The pitch guard")."""
    w_theta: float = 1e6
    """Weight on max(0, |theta_k| - theta_max)^2 [1/rad^2]: a wall, not a preference (0.01 rad
    over costs 100 a step, what 3.2 m of tracking error costs at w_x = 10)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.theta_max < 1.5:
            raise ValueError(
                f"SafeMPCParameters.theta_max must be in (0, 1.5) rad, below the pitch "
                f"singularity at pi/2 with room to brake, got {self.theta_max!r}"
            )
        if not isinstance(self.separation, Separation):
            raise ValueError(
                f"SafeMPCParameters.separation must be one of "
                f"{[s.value for s in Separation]}, got {self.separation!r}"
            )


def attitude_weight(params: MPCParameters) -> float:
    """w_att of ``params`` (0 for Table I's parameters)."""
    return getattr(params, "w_att", 0.0)


def pitch_guard(params: MPCParameters) -> tuple[float, float]:
    """(theta_max [rad], w_theta [1/rad^2]) of ``params``; w_theta 0 (no guard) for Table I's
    parameters."""
    return getattr(params, "theta_max", np.pi / 2), getattr(params, "w_theta", 0.0)


def rate_weight(params: MPCParameters) -> float:
    """w_omega of ``params`` (0 for Table I's parameters)."""
    return getattr(params, "w_omega", 0.0)


def yaw_weight(params: MPCParameters, formation: bool) -> float:
    """The weight on an agent's yaw rate R^2: w_omega, plus w_R_formation in formation; 0 for
    Table I's parameters."""
    return rate_weight(params) + (getattr(params, "w_R_formation", 0.0) if formation else 0.0)


def separation_distance(params: MPCParameters) -> float:
    """The distance [m] the half-plane constraints keep: D + D_sep_margin (D_eff for Table
    I's parameters)."""
    margin = getattr(params, "D_sep_margin", None)
    return params.D_eff if margin is None else params.D + margin


def half_planes(params: MPCParameters) -> bool:
    """Whether ``params`` ask for hard half-plane separation constraints."""
    return getattr(params, "separation", Separation.PENALTY) is Separation.HALF_PLANE
