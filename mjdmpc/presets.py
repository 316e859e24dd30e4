"""Named parameter presets: the paper's Table I, and this project's safe preset.

``paper``: Table I and Section IV exactly, the paper's algorithm exactly (collision term or
constraint at the first prediction step only, D = 2 m, no tie-break, w_i = 1).

``safe`` (the default of ``mjdmpc run``): the paper's vehicle limits, costs and algorithm
structure, with what it takes to keep D: the collision term over a longer look-ahead (N_D, a
longer N_p to hold it), a heavier collision weight, a margin on D and the right-hand rule that
resolves symmetric (face-to-face) conflicts; for the distributed MPC also hard half-plane
separation constraints, costs that level the UAVs at rest, and a held heading in formation
(``controllers.mpc.safe_parameters.SafeMPCParameters``). Each difference and the measurement
behind it is in docs/paper.md and docs/safety.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers.mpc.safe_parameters import SafeMPCParameters
from controllers.parameters import MPCParameters, VehicleLimits


@dataclass(frozen=True)
class Preset:
    """A named set of parameters.

    Attributes:
        name: the preset's name.
        mpc: parameters of the distributed and decentralized MPC.
        limits: the vehicle limits (all controllers).
        summary: one line for ``mjdmpc scenarios``.
        centralized: parameters of the centralized MPC, where they differ from ``mpc``.
    """

    name: str
    mpc: MPCParameters
    limits: VehicleLimits
    summary: str
    centralized: MPCParameters | None = None

    def params_for(self, controller: str) -> MPCParameters:
        """The MPC parameters of the named controller."""
        if controller == "centralized" and self.centralized is not None:
            return self.centralized
        return self.mpc


PRESETS = {
    "paper": Preset(
        "paper",
        MPCParameters(),
        VehicleLimits(),
        "Table I exactly; collision term at the first prediction step",
    ),
    "safe": Preset(
        "safe",
        SafeMPCParameters(N_p=5, N_D=8, w_ij=1e5, D_margin=0.3, right_hand=0.2),
        VehicleLimits(),
        "paper limits and algorithm; collision look-ahead, margin on D, right-hand rule, "
        "hard half-planes, level at rest",
        centralized=MPCParameters(N_p=7, N_c=2, N_D=7, D_margin=0.3, right_hand=0.05),
    ),
}

DEFAULT_PRESET = "safe"


def get(name: str) -> Preset:
    """The preset called ``name``."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}: expected one of {sorted(PRESETS)}") from None
