"""``mjdmpc vehicles [PATH_OR_NAME]``: the built-in vehicles, or the report of one vehicle.

Without an argument: each built-in vehicle with its mass, thrust-to-weight ratio, arm length
and the MPC limits derived for it. With one: the vehicle's derived mass, inertia, allocation,
authority per axis, loop gains and bandwidths, the limits it can follow, and its step responses
(rise time, overshoot, tilt, saturation; ``--plot`` writes them as a figure), so that a user sees
why a model flies or does not. Also the ``--vehicle`` and ``--limits`` options of ``run`` and
``validate``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from controllers.parameters import VehicleLimits
from controllers.vehicle.model import ALLOCATED_ROWS
from mjdmpc.sim import vehicle_limits, vehicles
from mjdmpc.sim.step_response import StepAxis, StepResponse, step_response

T_C = 0.2
"""The MPC's step for the limits shown (s), the paper's."""
STEP_SECONDS = 6.0
"""Length of a step response of the reference cascade (s); a cascade slowed by s gets 1/s
times as long, up to STEP_SECONDS_MAX."""
STEP_SECONDS_MAX = 150.0


def add_vehicle_arguments(parser: argparse.ArgumentParser) -> None:
    """``--vehicle PATH_OR_NAME`` and ``--limits {preset,from-vehicle}``."""
    parser.add_argument(
        "--vehicle",
        metavar="PATH_OR_NAME",
        help="MuJoCo vehicle of every UAV: a built-in name (see `mjdmpc vehicles`) or a "
        "multirotor MJCF; overrides the scenario's (default: the scenario's, else quadrotor)",
    )
    parser.add_argument(
        "--limits",
        choices=("preset", "from-vehicle"),
        default="preset",
        help="preset: the preset's vehicle limits, refused on MuJoCo when a vehicle cannot "
        "follow them; from-vehicle: lowered to what every vehicle can follow (default: preset)",
    )


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``vehicles`` command (``func=cmd_vehicles``)."""
    parser = subparsers.add_parser(
        "vehicles",
        help="list the built-in vehicles, or report on one (gains, authority, step responses)",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument("vehicle", nargs="?", metavar="PATH_OR_NAME", help="report on this vehicle")
    parser.add_argument(
        "--plot", type=Path, metavar="OUT", help="write the step responses here (.png)"
    )
    parser.set_defaults(func=cmd_vehicles)
    return parser


def cmd_vehicles(args: argparse.Namespace) -> int:
    """Print the list or the report; exit status 0 (2 for a bad model, via the CLI)."""
    if args.vehicle is None:
        print(listing())
        return 0
    entry = vehicles.resolve(args.vehicle)
    text, responses = report(entry)
    print(text)
    if args.plot is not None:
        print(f"plot: {plot(entry.name, responses, args.plot)}")
    return 0


def listing() -> str:
    """One line per built-in vehicle."""
    lines = [
        f"{'name':10} {'mass':>8} {'T/W':>5} {'arm':>7} {'v_max':>6} {'dv_max':>7}  what",
        f"{'':10} {'[kg]':>8} {'':>5} {'[m]':>7} {'[m/s]':>6} {'[m/s]':>7}",
    ]
    for entry in vehicles.BUILTIN.values():
        vehicle, tuning = vehicles.tuning_of(entry)
        limits = vehicles.limits_for([entry], VehicleLimits(), T_C)
        lines.append(
            f"{entry.name:10} {vehicle.m:8.3f} {tuning.authority.twr:5.2f} "
            f"{_arm(tuning.authority.arm_length):>7} {limits.v_max:6.2f} {limits.dv_max:7.3f}  "
            f"{entry.summary}"
        )
    lines.append(
        "\nlimits: the paper's lowered to what the vehicle follows (--limits from-vehicle), "
        f"dv_max per MPC step of {T_C} s"
    )
    return "\n".join(lines)


def _arm(length: float) -> str:
    return f"{length:.3f}" if length > 0.0 else "-"


def report(entry: vehicles.VehicleEntry) -> tuple[str, list[StepResponse]]:
    """The report's text and the step responses behind it.

    Raises:
        VehicleFileError, UnflyableModelError: a model that cannot be read or cannot fly.
    """
    vehicle, tuning = vehicles.tuning_of(entry)
    auth, gains = tuning.authority, tuning.gains
    out = [f"vehicle {entry.name}: {entry.path}"]
    arm = f"arm {auth.arm_length:.3g} m" if auth.arm_length > 0.0 else "no arms (wrench site)"
    out.append(
        f"mass {vehicle.m:.4g} kg, hover thrust {vehicle.T_hover:.4g} N, max thrust "
        f"{vehicle.T_max:.4g} N (thrust-to-weight {auth.twr:.3g}), {arm}"
    )
    J = np.diag(vehicle.J)
    out.append(f"inertia about the COM (diagonal) {np.array2string(J, precision=4)} kg m^2")
    out.append(f"actuators: {', '.join(vehicle.actuator_names)}")
    out.append("allocation (rows Fz [N], tau_x, tau_y, tau_z [N m] per unit control):")
    M = vehicle.B[list(ALLOCATED_ROWS)]
    for name, row in zip(("Fz", "tau_x", "tau_y", "tau_z"), M, strict=True):
        out.append(f"  {name:6} {np.array2string(row, precision=4, suppress_small=True)}")
    out.append("authority at hover (each axis alone):")
    for axis, tau, alpha in zip(
        ("roll", "pitch", "yaw"), auth.tau_max, auth.alpha_max, strict=True
    ):
        out.append(f"  {axis:5} torque {tau:.3g} N m, angular acceleration {alpha:.4g} rad/s^2")
    source = "explicit tuning" if entry.gains is not None else "derived"
    out.append(
        f"loop gains ({source}; time scale s_rp {tuning.s_rp:.3f}, s_yaw {tuning.s_yaw:.3f}):"
    )
    out.append(
        f"  rate loop K_omega_xy {gains.K_omega_xy:.3g} 1/s (bound {gains.omega_max_xy:.3g} "
        f"rad/s), K_omega_z {gains.K_omega_z:.3g} 1/s (bound {gains.omega_max_z:.3g} rad/s)"
    )
    out.append(f"  attitude K_R {gains.K_R:.3g} 1/s, K_yaw {gains.K_yaw:.3g} 1/s")
    out.append(
        f"  velocity K_v_xy {gains.K_v_xy:.3g} 1/s, K_i_xy {gains.K_i_xy:.3g} 1/s^2, "
        f"K_v_z {gains.K_v_z:.3g} 1/s, K_i_z {gains.K_i_z:.3g} 1/s^2"
    )
    out.append(
        f"  bounds a_max_xy {gains.a_max_xy:.3g}, a_max_z {gains.a_max_z:.3g} m/s^2, "
        f"tilt {math.degrees(gains.tilt_max):.1f} deg"
    )
    rp = gains.K_omega_xy * gains.omega_max_xy
    out.append(
        f"  a full roll/pitch rate command asks {rp:.3g} rad/s^2 of "
        f"{min(auth.alpha_max[:2]):.4g} ({rp / min(auth.alpha_max[:2]):.0%})"
    )
    d = vehicles.C_D_REF / vehicles.M_REF  # still-air drag over mass, the same for all, 1/s
    share = gains.K_v_xy / (gains.K_v_xy + d)
    slow = (gains.K_v_xy + d) / gains.K_i_xy
    out.append(
        f"  still-air drag c_d/m {d:.3g} 1/s: a horizontal step reaches {share:.0%} on the "
        f"proportional term, the integral the rest over ~{slow:.3g} s"
    )
    (cap,) = vehicles.capabilities([entry])
    paper = VehicleLimits()
    derived = vehicle_limits.derive(paper, T_C, [cap])
    out.append(
        f"follows ramps up to {cap.a_ramp_max:.3g} m/s^2 (the paper's limits ask "
        f"{vehicle_limits.ramp(paper, T_C):.3g}), top speed {cap.speed_max:.3g} m/s"
    )
    try:
        vehicle_limits.check(paper, T_C, [cap])
        out.append("the paper's limits: followed")
    except vehicle_limits.VehicleLimitsError as e:
        out.append(f"the paper's limits: refused ({e})")
    out.append(
        f"limits from the vehicle: v_max {derived.v_max:.3g} m/s, dv_max {derived.dv_max:.3g} "
        f"m/s per step, omega_max {derived.omega_max:.3g} rad/s"
    )
    responses = []
    out.append(
        "step responses from hover to the derived limits (rise 10-90 %, overshoot, within 10 % "
        "after, tilt):"
    )
    for axis in StepAxis:
        s = tuning.s_yaw if axis is StepAxis.YAW_RATE else tuning.s_rp
        seconds = min(STEP_SECONDS / s, STEP_SECONDS_MAX)  # a slowed cascade needs longer
        amplitude = derived.omega_max if axis is StepAxis.YAW_RATE else derived.v_max
        r = step_response(entry.path, axis, amplitude, seconds=seconds)
        responses.append(r)
        out.append(
            f"  {axis.value:8} {r.amplitude:g}: rise {r.rise_time:.2f} s, overshoot "
            f"{r.overshoot:.1%}, settled {r.settling_time:.2f} s, tilt {r.tilt_max_deg:.1f} "
            f"deg, saturated {r.saturated_fraction:.0%}"
        )
    return "\n".join(out), responses


def plot(name: str, responses: list[StepResponse], path: Path) -> Path:
    """The step responses, one panel per axis, as a figure at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(responses), figsize=(4 * len(responses), 3.2))
    for ax, r in zip(np.atleast_1d(axes), responses, strict=True):
        ax.plot(r.t, r.response)
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax.set_title(f"{r.axis.value} step of {r.amplitude:g}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("response / step")
    fig.suptitle(f"{name}: step responses behind the velocity loops")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
