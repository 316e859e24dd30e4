"""The physics time step, chosen from the fastest dynamics the simulation has to resolve.

Between two updates of the velocity loops (period ``T = 1 / f_inner``) their controls are held
and MuJoCo's semi-implicit Euler step ``h`` integrates the vehicles under them. Each step moves
the pose with the velocity at the step's end, so under an acceleration held over the step the
simulated pose leads the exact one by ``h / 2`` (and a lagged actuator's force, sampled once per
step, trails its exact value by ``h / 2``). At a loop of bandwidth ``omega`` that is a phase
error of ``omega h / 2``. The step is the longest whole fraction of ``T`` that keeps this error
within :data:`PHASE_ERROR_MAX` at the fastest dynamics of the fleet:

    h = T / ceil(T / h_max),   h_max = min(2 PHASE_ERROR_MAX / omega_fast, tau_contact / 2)

``omega_fast`` is the largest of the loops' gains (rate ``K_omega``, attitude ``K_R``,
``K_yaw``, velocity ``K_v``, all 1/s) and of ``1 / tau`` for every actuator lag (the model's own
filters or ``--motor-lag``). ``tau_contact`` is the contacts' time constant (MuJoCo's
``solref``, 0.02 s by default), which MuJoCo raises to ``2 h`` where it is shorter. The loops'
own sample-and-hold costs ``omega T / 2`` = 0.1 rad at the quadrotor's 20 1/s rate loop;
``PHASE_ERROR_MAX`` = 0.025 rad keeps the physics' share at a quarter of that. The quadrotor's
cascade gets ``h`` = 2.5 ms (four steps per 10 ms loop period), a cascade slowed to a quarter
(``s = 0.25``) 10 ms, a 30 ms motor lag (33 1/s) 10/7 = 1.43 ms. At twice the bound (0.05 rad, a
5 ms step for the quadrotor) the flights kept their outcome in most runs, but the smallest
separation of swap-50 (distributed) and of paper-5 (centralized) fell below the lowest of the
2.5 ms runs in one of three runs each (the starts as given and moved by 1 mm; 1.900 and 1.995 m
against 2.008 and 2.033 m, docs/mujoco.md).

A vehicle model that states its own ``timestep`` keeps it where it divides ``T``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from controllers.vehicle.velocity_loops import VelocityLoopGains
from mjdmpc.sim.scene import compile_vehicle, stated_timestep

PHASE_ERROR_MAX = 0.025
"""Phase error the physics step may add at the fastest dynamics, ``omega h / 2`` (rad)."""

CONTACT_TIMECONST = 0.02
"""MuJoCo's default contact time constant (``solref[0]``), the ground's (s)."""

logger = logging.getLogger(__name__)


def fastest_rate(gains: Iterable[VelocityLoopGains], lags: Iterable[float] = ()) -> float:
    """The fastest dynamics the physics must resolve: the largest loop gain of any of
    ``gains`` and ``1 / tau`` of any actuator lag ``tau`` in ``lags`` (1/s)."""
    rates = [max(g.K_omega_xy, g.K_omega_z, g.K_R, g.K_yaw, g.K_v_xy, g.K_v_z) for g in gains] + [
        1.0 / tau for tau in lags if tau > 0.0
    ]
    if not rates:
        raise ValueError("need the gains of at least one vehicle")
    return max(rates)


def contact_timeconst(paths: Iterable[Path]) -> float:
    """Shortest contact time constant of the vehicles' colliding geoms and the ground (s)."""
    shortest = CONTACT_TIMECONST
    for path in dict.fromkeys(paths):
        model, _ = compile_vehicle(path)
        colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
        tau = model.geom_solref[colliding, 0]
        tau = tau[tau > 0.0]  # negative solref: stiffness and damping given directly
        if tau.size:
            shortest = min(shortest, float(tau.min()))
    return shortest


def from_dynamics(
    omega_fast: float, T_inner: float, tau_contact: float = CONTACT_TIMECONST
) -> float:
    """The longest whole fraction of ``T_inner`` within the phase and contact bounds (s)."""
    if not (math.isfinite(omega_fast) and omega_fast > 0.0):
        raise ValueError(f"omega_fast must be positive and finite, got {omega_fast}")
    if not (math.isfinite(T_inner) and T_inner > 0.0):
        raise ValueError(f"T_inner must be positive and finite, got {T_inner}")
    h_max = min(2.0 * PHASE_ERROR_MAX / omega_fast, 0.5 * tau_contact)
    # the tolerance keeps h_max = T / k from rounding up to k + 1
    return T_inner / math.ceil(T_inner / h_max - 1e-9)


def resolve(paths: Sequence[Path], f_inner: float, dt: float | None, omega_fast: float) -> float:
    """The physics step of a fleet: ``dt`` if given, else the first model's stated step where
    it divides the loop period, else :func:`from_dynamics`; a model's own step that is not used
    is logged once, with the reason."""
    stated = stated_timestep(paths[0])
    T_inner = 1.0 / f_inner
    if dt is not None:
        if stated is not None and stated != dt:
            logger.warning(
                "%s: timestep %g s overridden by the requested physics step %g s",
                paths[0].name,
                stated,
                dt,
            )
        return dt
    if stated is not None:
        ratio = T_inner / stated
        if ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) <= 1e-9 * ratio:
            return stated
    chosen = from_dynamics(omega_fast, T_inner, contact_timeconst(paths))
    if stated is not None:
        logger.warning(
            "%s: timestep %g s overridden by %g s: the %g Hz velocity loops need a whole "
            "number of physics steps per period",
            paths[0].name,
            stated,
            chosen,
            f_inner,
        )
    return chosen
