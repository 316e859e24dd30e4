"""One run of a campaign: what it flies, its key, the command that reproduces it, and the
function a worker (a pool process or a Ray task) calls to fly it."""

from __future__ import annotations

import dataclasses
import logging
import shlex
import time
from dataclasses import dataclass
from typing import Any

from controllers.solvers.native import CompilerError
from mjdmpc import loop, runner, scenario
from mjdmpc.runner import ControllerKind, RunRequest

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Task:
    """One run, named by plain values so that it pickles small and reads back from JSON."""

    key: str
    """Unique within a campaign's results: the run's file stem and its time limit."""
    scenario: str
    """A built-in or generated scenario name, or a scenario file (.toml)."""
    n: int
    """Number of UAVs."""
    controller: str
    preset: str
    plant: str
    """``kinematic`` or ``mujoco``."""
    t_max: float
    """Simulated time limit [s]."""
    wind: tuple[float, float, float] | None = None
    """Constant wind, world ENU [m/s] (MuJoCo only; None: none)."""
    gust_std: float | None = None
    """Standard deviation of the gusts per axis [m/s] (MuJoCo only)."""
    mass_scale: float | None = None
    """Simulated mass over the MJCF's (MuJoCo only)."""
    motor_lag: float | None = None
    """First-order motor lag [s] (MuJoCo only)."""
    seed: int = 0
    """Seed of the plant's randomness (the gusts)."""

    @property
    def disturbed(self) -> bool:
        return any(
            v is not None for v in (self.wind, self.gust_std, self.mass_scale, self.motor_lag)
        )

    def disturbances(self):
        """The MuJoCo Disturbances of the run, or None for still air and the nominal model."""
        if not self.disturbed:
            return None
        from mjdmpc.sim.mujoco_plant import Disturbances

        given = {
            "wind": self.wind,
            "gust_std": self.gust_std,
            "mass_scale": self.mass_scale,
            "motor_tau": self.motor_lag,
        }
        return Disturbances(**{k: v for k, v in given.items() if v is not None})

    def request(self, scn: scenario.Scenario | None = None) -> RunRequest:
        """The run's request (``scn``: the scenario, if already loaded)."""
        return RunRequest(
            scn if scn is not None else scenario.load(self.scenario),
            ControllerKind(self.controller),
            self.preset,
            self.plant,
            self.t_max,
            self.disturbances(),
            self.seed,
        )

    def command(self) -> str:
        """The ``mjdmpc run`` command line that flies this run alone."""
        argv = ["mjdmpc", "run", self.scenario, "--controller", self.controller]
        argv += ["--preset", self.preset, "--plant", self.plant, "--t-max", f"{self.t_max:g}"]
        if self.wind is not None:
            argv += ["--wind", ",".join(f"{w:g}" for w in self.wind)]
        for flag, value in (
            ("--gust-std", self.gust_std),
            ("--mass-scale", self.mass_scale),
            ("--motor-lag", self.motor_lag),
        ):
            if value is not None:
                argv += [flag, f"{value:g}"]
        if self.disturbed and self.seed:
            argv += ["--seed", str(self.seed)]
        return shlex.join(argv)

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["wind"] = None if self.wind is None else list(self.wind)
        return d


def key_of(task_fields: dict[str, Any], scn: scenario.Scenario) -> str:
    """The key of the run ``task_fields`` names: the run's file stem, then ``-t<t_max>``."""
    probe = Task(key="", scenario=scn.name, n=scn.n, **task_fields)
    return f"{probe.request(scn).stem}-t{probe.t_max:g}"


def execute(task: Task, stop: loop.StopSignal | None = None) -> dict[str, Any]:
    """Flies one task; its row: the run's summary with ``key``, ``command``, ``task``,
    ``warnings`` and ``wall_s``. Never raises for a run that cannot be built or flown: the row
    then has outcome ``failed`` and the error."""
    started = time.perf_counter()
    warnings: list[str] = []
    try:
        request = task.request()
        warnings = request.preflight()
        summary = runner.execute(request, progress=False, stop=stop).summary()
    except (ValueError, CompilerError, ArithmeticError, RuntimeError, OSError) as e:
        summary = failed_summary(task, f"{type(e).__name__}: {e}")
    return row(task, summary, warnings, time.perf_counter() - started)


def row(
    task: Task, summary: dict[str, Any], warnings: list[str], wall_s: float | None
) -> dict[str, Any]:
    """A task's row in ``results.jsonl``: the run's summary with ``key``, ``command``, ``task``,
    ``warnings`` (the checks before the run) and ``wall_s`` (the run's wall time [s])."""
    return {
        **summary,
        "key": task.key,
        "command": task.command(),
        "task": task.as_dict(),
        "warnings": warnings,
        "wall_s": wall_s,
    }


def failed_summary(task: Task, error: str) -> dict[str, Any]:
    """The summary fields a report reads, for a run that could not be built or started."""
    return {
        "scenario": task.scenario,
        "n": task.n,
        "controller": task.controller,
        "preset": task.preset,
        "plant": task.plant,
        "outcome": loop.Outcome.FAILED.value,
        "error": error,
        "reached": False,
        "flight_time_s": None,
        "min_separation_m": None,
        "D_m": None,
    }
