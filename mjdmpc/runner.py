"""Builds a run from names (scenario, controller, preset, plant) and carries it out."""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from controllers.mpc.centralized import CentralizedMPC
from controllers.mpc.decentralized import DecentralizedMPC
from controllers.mpc.distributed import DistributedMPC
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers.nlp import Solver
from mjdmpc import loop, preflight, presets, recorder
from mjdmpc.scenario import Scenario
from mjdmpc.sim.mujoco_plant import Disturbances
from mjdmpc.sim.plant import KinematicPlant, Plant

log = logging.getLogger(__name__)


class ControllerKind(enum.Enum):
    CENTRALIZED = "centralized"
    DISTRIBUTED = "distributed"
    DECENTRALIZED = "decentralized"


CONTROLLERS = {
    ControllerKind.CENTRALIZED: CentralizedMPC,
    ControllerKind.DISTRIBUTED: DistributedMPC,
    ControllerKind.DECENTRALIZED: DecentralizedMPC,
}

PLANTS = ("kinematic", "mujoco", "mavlink:URL")
"""Plants this build can run (mavlink:URL: vehicles behind a MAVLink link, e.g. ``mjdmpc
sitl`` or a PX4/ArduPilot SITL)."""


@dataclass(frozen=True)
class RunRequest:
    """Everything that names one run."""

    scenario: Scenario
    controller: ControllerKind = ControllerKind.DISTRIBUTED
    preset: str = presets.DEFAULT_PRESET
    plant: str = "kinematic"
    t_max: float = 60.0
    disturbances: Disturbances | None = None
    """MuJoCo plant only: wind, gusts, mass mismatch, motor lag (None: still air)."""
    seed: int = 0
    """Seed of the plant's randomness (gusts)."""
    solver: Solver = Solver.AUTO
    """The solver: for the distributed and decentralized MPC the agents' (native, gauss-newton,
    ipopt), for the centralized MPC native (its compiled interior-point method, IPOPT where
    it does not converge) or ipopt."""
    plant_settings: Any = None
    """Settings of the plant (``mavlink:`` plants: a MavlinkPlantSettings; None: defaults)."""
    hold_s: float = 2.0
    """The run settles once every UAV has stayed within r_goal of its goal this long [s]."""
    agents: Any = None
    """How the distributed MPC's agents run: None in this process; otherwise an object whose
    ``build(goals, params, limits, solver)`` returns the controller (e.g. agents in processes
    of their own)."""
    vehicle: str | tuple[str, ...] | None = None
    """MuJoCo plant: the vehicle, a built-in name (``mjdmpc vehicles``) or an MJCF path, or one
    per UAV; None: the scenario's ``vehicle`` keys, else the quadrotor."""
    limits_from_vehicle: bool = False
    """Lower the preset's vehicle limits to what the vehicles can follow (``--limits
    from-vehicle``); otherwise the MuJoCo plant refuses limits they cannot follow."""
    d_margin: float | None = None
    """The margin D_margin [m] the controllers add to D, in place of the preset's and the
    scenario's (``--d-margin``; None: theirs). Vehicles that track the plan less tightly than
    the model need more: the summary's ``prediction_error_m`` says how much (docs/runs.md)."""

    def fleet(self) -> list:
        """The vehicle entry of each UAV (:func:`mjdmpc.sim.vehicles.fleet`)."""
        from mjdmpc.sim import vehicles

        chosen = self.vehicle if self.vehicle is not None else self.scenario.vehicles or None
        return vehicles.fleet(chosen, self.scenario.n)

    def parameters(self) -> tuple[MPCParameters, VehicleLimits]:
        p = presets.get(self.preset)
        params, limits = self.scenario.apply(p.params_for(self.controller.value), p.limits)
        if self.d_margin is not None:
            try:
                params = dataclasses.replace(params, D_margin=self.d_margin)
            except ValueError as e:
                raise ValueError(f"--d-margin {self.d_margin:g}: {e}") from None
        if self.limits_from_vehicle:
            from mjdmpc.sim import vehicles

            limits = vehicles.limits_for(self.fleet(), limits, params.T_c)
        return params, limits

    @property
    def stem(self) -> str:
        """The run's file-name stem: ``<scenario>-<controller>-<preset>-<plant>``, then
        ``-<solver>`` unless the solver is ``auto``, ``-margin-<m>`` for ``--d-margin`` and
        ``-disturbed-<hash>`` (of the disturbances and the seed) for a disturbed run, so
        different requests never share files."""
        plant = self.plant.split(":", 1)[0]
        stem = f"{self.scenario.name}-{self.controller.value}-{self.preset}-{plant}"
        if self.solver is not Solver.AUTO:
            stem += f"-{self.solver.value}"
        names = sorted({e.name for e in self.fleet()}) if self.plant == "mujoco" else []
        if names and names != ["quadrotor"]:
            stem += "-" + "+".join(names)
        if self.limits_from_vehicle:
            stem += "-vehicle-limits"
        if self.d_margin is not None:
            stem += f"-margin-{self.d_margin:g}"
        if self.disturbances is not None:
            key = repr((dataclasses.astuple(self.disturbances), self.seed)).encode()
            stem += f"-disturbed-{hashlib.sha1(key).hexdigest()[:6]}"
        tag = getattr(self.agents, "stem_tag", None)  # agents of their own: launch and faults
        if tag:
            stem += f"-{tag}"
        return stem

    def preflight(self) -> list[str]:
        """Checks before any work (:mod:`mjdmpc.preflight`): raises for a request that cannot
        settle, returns warnings for one that will fly badly."""
        params, limits = self.parameters()
        return preflight.check(self.scenario, params, limits, self.t_max)


def make_plant(request: RunRequest, params: MPCParameters) -> Plant:
    """The plant named by the request."""
    scn = request.scenario
    if request.plant != "mujoco" and request.disturbances is not None:
        raise ValueError(f"disturbances need --plant mujoco, got --plant {request.plant}")
    if request.plant == "kinematic":
        return KinematicPlant(scn.initial_state(), params.T_c)
    if request.plant == "mujoco":
        from mjdmpc.sim.mujoco_plant import MujocoPlant

        if np.any(scn.attitudes[:, :2] != 0.0):
            log.warning(
                "the MuJoCo vehicles start level: the scenario's initial roll and "
                "pitch are not applied"
            )
        return MujocoPlant(
            scn.starts,
            scn.attitudes[:, 2],
            params.T_c,
            model_path=[e.path for e in request.fleet()],
            disturbances=request.disturbances,
            rng=np.random.default_rng(request.seed),
            limits=request.parameters()[1],
        )
    if request.plant.startswith("mavlink:") and len(request.plant) > len("mavlink:"):
        from mjdmpc.mavlink.plant import MavlinkPlant

        return MavlinkPlant(
            request.plant.removeprefix("mavlink:"),
            scn.n,
            params.T_c,
            request.plant_settings,
            starts=scn.starts,
        )
    raise ValueError(f"unknown plant {request.plant!r}: expected one of {list(PLANTS)}")


def execute(
    request: RunRequest,
    *,
    progress: bool = True,
    observers: Sequence[loop.Observer] = (),
    wall_limit_s: float | None = None,
    stop: loop.StopSignal | None = None,
) -> loop.Run:
    """Builds controller and plant, runs the closed loop, returns the run (even a failed one).

    Errors building the plant or controller (a bad model, bad parameters) and starting the
    plant (no vehicle answers) are raised before any step; errors during the run end it and
    are kept in the run (``Run.error``). ``stop`` (e.g. a :class:`mjdmpc.interrupt.StopRequest`)
    ends the run after the step in progress.
    """
    params, limits = request.parameters()
    kind = request.controller
    if kind is ControllerKind.CENTRALIZED:
        if request.solver is Solver.GAUSS_NEWTON:
            raise ValueError(
                f"--solver {request.solver.value}: the centralized MPC solves with native "
                "(its compiled interior-point method) or ipopt"
            )
        controller = CentralizedMPC(request.scenario.goals, params, limits, solver=request.solver)
    elif request.agents is not None:
        if kind is not ControllerKind.DISTRIBUTED:
            raise ValueError(f"agents of their own run the distributed MPC, not {kind.value}")
        controller = request.agents.build(request.scenario.goals, params, limits, request.solver)
    else:
        controller = CONTROLLERS[kind](
            request.scenario.goals, params, limits, solver=request.solver
        )
    try:
        plant = make_plant(request, params)
    except BaseException:
        _close(controller)
        raise
    total = int(round(request.t_max / params.T_c))
    desc = f"{request.scenario.name} {request.controller.value} ({request.preset})"
    try:
        with tqdm(total=total, desc=desc, unit="step", leave=False, disable=not progress) as bar:
            rec, outcome, error = loop.run_closed_loop(
                controller,
                plant,
                request.scenario.goals,
                t_max=request.t_max,
                progress=bar,
                observers=observers,
                wall_limit_s=wall_limit_s,
                stop=stop,
                hold_s=request.hold_s,
            )
            bar.total = bar.n  # a run that settles early ends its bar at 100 %
            bar.set_postfix_str(outcome.value)
            bar.refresh()
        finish = getattr(plant, "finish", None)  # vehicles behind MAVLink: hold or land
        if finish is not None:
            finish()
        summary = plant.summary()
    finally:
        _close(plant)  # vehicles' links
        _close(controller)  # agents' processes
    return loop.Run(
        request.scenario.name,
        request.controller.value,
        request.preset,
        request.plant,
        params,
        limits,
        rec,
        outcome,
        summary,
        error,
        reference_solves=getattr(controller, "reference_solves", None),
    )


def _close(block: object) -> None:
    close = getattr(block, "close", None)
    if close is not None:
        close()


def save_run(
    run: loop.Run, out_dir: str | Path, stem: str, summary: dict | None = None
) -> tuple[Path, Path]:
    """Writes the run's arrays and summary (``run.summary()`` unless given) under out_dir."""
    summary = run.summary() if summary is None else summary
    return recorder.save(Path(out_dir) / stem, run.recorder.arrays(), summary)


def summary_line(s: dict) -> str:
    """One line for the terminal."""

    def f(x: float | None, fmt: str = ".2f") -> str:
        return "-" if x is None else format(x, fmt)

    st = s["step_time_s"]
    it = "" if s["iterations_mean"] is None else f", iterations {s['iterations_mean']:.2f}"
    return (
        f"{s['scenario']} {s['controller']} ({s['preset']}, {s['plant']}): "
        f"{'reached' if s['reached'] else 'NOT reached'}, flight {f(s['flight_time_s'])} s, "
        f"settle {f(s['settle_time_s'])} s, overshoot {f(s['overshoot_m'])} m, "
        f"min separation {f(s['min_separation_m'], '.3f')} m (D = {s['D_m']} m), "
        f"step median {f(None if st['median'] is None else st['median'] * 1e3, '.1f')} ms{it}, "
        f"{f(s.get('realtime_factor'), '.1f')}x real time, "
        f"failures {s['solver_failures']}, relaxed {s['relaxed_steps']}, "
        f"bound violations {s['bound_violations']}, outcome {s['outcome']}"
        + (f" ({s['error']})" if s["error"] else "")
    )
