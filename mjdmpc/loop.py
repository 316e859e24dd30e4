"""The closed loop: controller step, plant step, recorder (do-mpc's shape).

The loop runs until every UAV has stayed within r_goal of its goal for ``hold_s`` seconds, or
until ``t_max``, the wall limit, or a stop request (Ctrl-C, SIGTERM: see :mod:`mjdmpc.interrupt`),
each checked after every step. A run that fails part-way keeps what it recorded.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from controllers.parameters import MPCParameters, VehicleLimits
from controllers.step import ControllerStep
from mjdmpc import metrics
from mjdmpc.recorder import Recorder
from mjdmpc.sim.plant import Plant


class Controller(Protocol):
    """What the loop needs of a controller."""

    def step(self, state: np.ndarray) -> ControllerStep:
        """Inputs (and what the step learned) from the measured (n, 6) states."""


class Observer(Protocol):
    """Watches the run (a streamer, a pacer); it never owns the loop. One that holds the run
    to the wall clock says so with a true ``realtime`` attribute (:func:`run_closed_loop` then
    builds the controller's solvers before the first step)."""

    def on_step(self, t: float, state: np.ndarray, step: ControllerStep) -> None:
        """Called after each control step: t [s] at which ``step.u`` is applied to the (n, 6)
        measured ``state``."""


class StopSignal(Protocol):
    """Asks the loop to stop at the next step (e.g. :class:`mjdmpc.interrupt.StopRequest`)."""

    def is_set(self) -> bool:
        """Whether a stop was asked for."""


class Outcome(enum.Enum):
    SETTLED = "settled"
    """Every UAV stayed within r_goal of its goal for ``hold_s``."""
    TIME_LIMIT = "time-limit"
    WALL_LIMIT = "wall-limit"
    FAILED = "failed"
    INTERRUPTED = "interrupted"
    """Stopped on request (SIGINT, SIGTERM) after a finished step."""


@dataclass
class Run:
    """A finished (or failed) closed-loop run: its recording and identity."""

    scenario: str
    controller: str
    preset: str
    plant: str
    params: MPCParameters
    limits: VehicleLimits
    recorder: Recorder
    outcome: Outcome
    plant_summary: dict[str, Any]
    error: str | None = None
    r_goal: float = metrics.R_GOAL
    reference_solves: int | None = None
    """Solves the controller's fast solver did not converge on and handed to IPOPT (None:
    a controller without a fast solver)."""

    def summary(self) -> dict[str, Any]:
        """The JSON summary (docs/runs.md lists the fields)."""
        a = self.recorder.arrays()
        dist = metrics.goal_distances(a["fine_positions"], a["goals"])
        arrive = metrics.arrival_times(a["fine_t"], dist, self.r_goal)
        reached = bool(np.all(np.isfinite(arrive)))
        sep = metrics.min_separation(a["fine_t"], a["fine_positions"])
        iters = a["iterations"]
        return {
            "scenario": self.scenario,
            "n": int(len(a["goals"])),
            "controller": self.controller,
            "preset": self.preset,
            "plant": self.plant,
            "outcome": self.outcome.value,
            "error": self.error,
            "reached": reached,
            "r_goal_m": self.r_goal,
            "flight_time_s": _num(np.max(arrive)) if reached else None,
            "arrival_times_s": [_num(x) for x in arrive],
            "settle_time_s": _num(metrics.settle_time(a["fine_t"], dist, self.r_goal)),
            "overshoot_m": _num(metrics.overshoot(a["fine_t"], dist, self.r_goal)),
            "min_separation_m": _num(sep.distance_m),
            "min_separation_pair": list(sep.pair),
            "min_separation_time_s": _num(sep.time_s),
            "D_m": self.params.D,
            "D_margin_m": self.params.D_margin,
            "prediction_error_m": metrics.error_stats(
                metrics.prediction_errors(a["predictions"], a["states"])
            ),
            "final_tilt_max_rad": _num(np.max(metrics.tilt(a["states"][-1]))),
            "final_rate_max_rad_s": _final_rate(a["inputs"]),
            "bound_violations": metrics.bound_violations(a["inputs"], self.params, self.limits),
            "solver_failures": int(a["failures"].sum()),
            "fallback_steps": int(a["fallback"].any(axis=1).sum()),
            "relaxed_steps": int(a["relaxed"].sum()),
            "reference_solves": self.reference_solves,
            "steps": int(len(a["step_time_s"])),
            "duration_s": float(a["t"][-1]),
            "wall_time_s": float(a["wall_s"][-1]),
            "realtime_factor": _realtime_factor(float(a["t"][-1]), float(a["wall_s"][-1])),
            "step_time_s": metrics.time_stats(a["step_time_s"]),
            "agent_time_max_s": metrics.time_stats(a["agent_time_max_s"]),
            "agent_solve_median_s": _agent_solve_median(a.get("agent_solve_median_s")),
            "iterations_mean": float(iters.mean()) if len(iters) and iters[0] >= 0 else None,
            "iterations_max": int(iters.max()) if len(iters) and iters[0] >= 0 else None,
            "params": _params_dict(self.params),
            "limits": _params_dict(self.limits),
            "plant_summary": self.plant_summary,
        }


def _final_rate(inputs: np.ndarray) -> float | None:
    """The largest |P|, |Q|, |R| of the last applied input [rad/s] (None before any step)."""
    if not len(inputs):
        return None
    return float(np.max(np.abs(inputs[-1][:, 3:6])))


def _agent_solve_median(per_step: np.ndarray | None) -> float | None:
    """Median over the steps of each step's median agent solve [s] (None where not solved
    per agent, as in the centralized MPC)."""
    if per_step is None or not len(per_step) or np.all(np.isnan(per_step)):
        return None
    return float(np.nanmedian(per_step))


class RunFailed(RuntimeError):
    """A run stopped part-way; ``run`` holds what was recorded up to then."""

    def __init__(self, message: str, run: Run):
        super().__init__(message)
        self.run = run


def _num(x: float) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None


def _params_dict(obj: Any) -> dict[str, Any]:
    out = {}
    for key, value in vars(obj).items():
        out[key] = value.value if isinstance(value, enum.Enum) else value
    return out


def _realtime_factor(simulated_s: float, wall_s: float) -> float | None:
    """Simulated time over the closed loop's wall time (None before the first step)."""
    return simulated_s / wall_s if simulated_s > 0 and wall_s > 0 else None


def run_closed_loop(
    controller: Controller,
    plant: Plant,
    goals: np.ndarray,
    *,
    t_max: float = 60.0,
    r_goal: float = metrics.R_GOAL,
    hold_s: float = 2.0,
    progress: Any = None,
    observers: Sequence[Observer] = (),
    wall_limit_s: float | None = None,
    stop: StopSignal | None = None,
) -> tuple[Recorder, Outcome, str | None]:
    """Runs controller and plant until settled or t_max.

    Args:
        goals: (n, 3) destinations, ENU [m].
        t_max: time limit [s].
        r_goal: arrival radius [m].
        hold_s: the UAVs count as settled once all have stayed within r_goal this long [s].
        progress: an optional tqdm-like object with ``update(n)``.
        observers: told of every control step, before the plant applies it.
        wall_limit_s: stop (``Outcome.WALL_LIMIT``) once the run has taken this long [s].
        stop: checked after every step; once set the run ends as ``Outcome.INTERRUPTED``.

    Returns:
        (recorder, outcome, error text or None). Exceptions of the controller or plant during
        the run are caught and reported as ``Outcome.FAILED``, a KeyboardInterrupt as
        ``Outcome.INTERRUPTED``; the recorder keeps every finished step.

    Where the plant or an observer holds the run to the wall clock (a true ``realtime``
    attribute: vehicles behind MAVLink, a paced stream), the controller's ``prepare`` (where it
    has one) builds its solvers before the plant starts, so that no step pays for a build.

    Raises:
        Exception: whatever ``controller.prepare()`` or ``plant.reset()`` raises (no step was
            flown: nothing to keep).
    """
    goals = np.asarray(goals, dtype=float)
    prepare = getattr(controller, "prepare", None)
    on_wall_clock = any(getattr(x, "realtime", False) for x in (plant, *observers))
    if on_wall_clock and prepare is not None:
        prepare(realtime=True)
    recorder = Recorder(goals=goals, T_c=plant.T_c)
    hold_steps = max(1, int(round(hold_s / plant.T_c)))
    max_steps = int(round(t_max / plant.T_c))
    inside_for = 0
    deadline = None if wall_limit_s is None else time.perf_counter() + wall_limit_s
    state = plant.reset()
    recorder.start(state)
    try:
        for _ in range(max_steps):
            step = controller.step(state)
            for observer in observers:
                observer.on_step(recorder.t[-1], state, step)
            plant_step = plant.step(step.u)
            recorder.record(step, plant_step)
            state = plant_step.state
            if progress is not None:
                progress.update(1)
            dist = np.linalg.norm(plant_step.fine_positions - goals[None], axis=-1)
            inside_for = inside_for + 1 if np.all(dist <= r_goal) else 0
            if inside_for >= hold_steps:
                return recorder, Outcome.SETTLED, None
            if deadline is not None and time.perf_counter() > deadline:
                return recorder, Outcome.WALL_LIMIT, None
            if stop is not None and stop.is_set():
                return recorder, Outcome.INTERRUPTED, None
    except KeyboardInterrupt:  # a second Ctrl-C, or no handler installed: keep the record
        return recorder, Outcome.INTERRUPTED, None
    except Exception as e:  # noqa: BLE001 - any failure of a block ends the run, kept
        return recorder, Outcome.FAILED, f"{type(e).__name__}: {e}"
    return recorder, Outcome.TIME_LIMIT, None
