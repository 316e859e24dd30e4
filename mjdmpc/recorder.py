"""The run's time series, kept step by step and saved as ``.npz`` plus a JSON summary."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.step import ControllerStep
from mjdmpc.sim.plant import PlantStep


@dataclass
class Recorder:
    """Collects what the closed loop produces.

    Arrays after :meth:`arrays` (K control steps, n UAVs, N_p prediction steps, M fine samples):
    ``t`` (K+1,), ``states`` (K+1, n, 6), ``inputs`` (K, n, 6), ``predictions``
    (K, n, H, 3), ``step_time_s`` (K,), ``agent_time_max_s`` (K,), ``agent_solve_median_s``
    (K,) (NaN for the centralized MPC), ``iterations`` (K,)
    (-1 where the controller does not iterate), ``failures`` (K,), ``relaxed`` (K,),
    ``fallback`` (K, n),
    ``fine_t`` (M,), ``fine_positions`` (M, n, 3), ``goals`` (n, 3), ``wall_s`` (K+1,) (the
    closed loop's wall-clock time at each step since :meth:`start` [s]: controller, observers and
    plant together), and ``info_<key>`` for each plant diagnostic.
    """

    goals: np.ndarray
    T_c: float
    t: list[float] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)
    steps: list[ControllerStep] = field(default_factory=list)
    fine_t: list[np.ndarray] = field(default_factory=list)
    fine_positions: list[np.ndarray] = field(default_factory=list)
    info: dict[str, list[np.ndarray]] = field(default_factory=dict)
    wall: list[float] = field(default_factory=list)
    _arrays: tuple[int, dict[str, np.ndarray]] | None = field(default=None, repr=False)

    def start(self, state: np.ndarray) -> None:
        """Records the initial state at t = 0."""
        self.t.append(0.0)
        self.wall.append(time.perf_counter())
        self.states.append(np.array(state, dtype=float))
        self.fine_t.append(np.zeros(1))
        self.fine_positions.append(np.array(state, dtype=float)[None, :, :3])

    def record(self, step: ControllerStep, plant_step: PlantStep) -> None:
        """Records one control step and the plant's interval that followed it."""
        t0 = self.t[-1]
        m = len(plant_step.fine_positions)
        self.steps.append(step)
        self.t.append(t0 + self.T_c)
        self.wall.append(time.perf_counter())
        self.states.append(plant_step.state.copy())
        self.fine_t.append(t0 + self.T_c * np.arange(1, m + 1) / m)
        self.fine_positions.append(np.asarray(plant_step.fine_positions, dtype=float))
        for key, value in plant_step.info.items():
            self.info.setdefault(key, []).append(np.asarray(value))

    @property
    def n_steps(self) -> int:
        return len(self.steps)

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as numpy arrays (see the class docstring); built once per length of the
        record (summary, saving and plotting all read them)."""
        if self._arrays is not None and self._arrays[0] == len(self.t):
            return self._arrays[1]
        n = len(self.goals)
        s = self.steps
        out = {
            "t": np.array(self.t),
            "states": np.array(self.states).reshape(-1, n, 6),
            "inputs": np.array([x.u for x in s]).reshape(-1, n, 6),
            "predictions": (np.array([x.predictions for x in s]) if s else np.zeros((0, n, 0, 3))),
            "step_time_s": np.array([x.solve_time_s for x in s]),
            "agent_time_max_s": np.array([x.agent_time_max_s for x in s]),
            "agent_solve_median_s": np.array(
                [np.nan if x.agent_solve_median_s is None else x.agent_solve_median_s for x in s]
            ),
            "iterations": np.array(
                [-1 if x.iterations is None else x.iterations for x in s], dtype=int
            ),
            "failures": np.array([x.failures for x in s], dtype=int),
            "relaxed": np.array([x.relaxed for x in s], dtype=int),
            "fallback": np.array([x.fallback for x in s], dtype=bool).reshape(-1, n),
            "fine_t": np.concatenate(self.fine_t),
            "fine_positions": np.concatenate(self.fine_positions),
            "goals": np.asarray(self.goals, dtype=float),
            "wall_s": np.array(self.wall) - (self.wall[0] if self.wall else 0.0),
        }
        for key, values in self.info.items():
            out[f"info_{key}"] = np.array(values)
        self._arrays = (len(self.t), out)
        return out


def save(
    path_stem: str | Path, arrays: dict[str, np.ndarray], summary: dict[str, Any]
) -> tuple[Path, Path]:
    """Writes ``<stem>.npz`` (the arrays, and the summary as JSON text) and ``<stem>.json``."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    npz, js = (
        stem.parent / f"{stem.name}.npz",
        stem.parent / f"{stem.name}.json",
    )  # a stem may hold dots
    text = json.dumps(summary, indent=2)
    np.savez_compressed(npz, summary_json=np.array(text), **arrays)
    js.write_text(text + "\n")
    return npz, js


def load_run(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Reads a saved run back: (arrays, summary)."""
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files if k != "summary_json"}
        summary = json.loads(str(f["summary_json"]))
    return arrays, summary
