"""Holding a streamed run until the vehicles that follow it have caught up.

A run streamed to autopilots (``mjdmpc run ... --mavlink``) is open loop: the MPC flies its own
plant and the vehicles follow the setpoints, each with its own lag (PX4's take-off, its
position loop). Vehicles that lag by different amounts leave the plan's geometry, and two of
them can come closer than D where the plan keeps D + D_margin: on PX4 the take-off alone puts
them up to 1.9 s apart in time. :class:`VehicleGate` holds each step of the run until no
followed vehicle is more than ``tolerance_m`` behind its position in the run, measured along
the direction the run moves it next; the run's clock then goes at the pace of the slowest
vehicle. What is left is the difference of the vehicles' lags within the tolerance, their
errors across their paths and their estimators' noise, which the margin must cover: two
vehicles each within D_margin / 2 of plans D + D_margin apart are at least D apart (the
triangle inequality).

The lag is measured along the path, not as a distance, because an autopilot's position estimate
wanders by tenths of a metre in hover (PX4 SIH: about 0.5 m over seconds): a vehicle held
at rest on its run position would pass a distance test only by chance, an along-path test
as soon as it has come up to it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FollowStats", "VehicleGate", "VehicleLagError"]


class VehicleLagError(RuntimeError):
    """A followed vehicle did not come within the tolerance of the run in the time allowed."""


@dataclass
class FollowStats:
    """How much the vehicles held the run."""

    steps: int = 0
    """Steps checked."""
    held_steps: int = 0
    """Steps that waited for a vehicle."""
    held_s: float = 0.0
    """Wall-clock time spent waiting (s)."""
    longest_s: float = 0.0
    """Longest wait of one step (s)."""
    gap_max_m: float = 0.0
    """Largest lag of a followed vehicle behind the run when a step was let go (m)."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "held_steps": self.held_steps,
            "held_s": round(self.held_s, 3),
            "longest_s": round(self.longest_s, 3),
            "gap_max_m": round(self.gap_max_m, 4),
        }


class VehicleGate:
    """Holds a step until no followed vehicle is more than ``tolerance_m`` behind the run.

    Args:
        positions: Returns the vehicles' latest world ENU positions, (n, 3) m (NaN rows where a
            vehicle has not reported).
        tolerance_m: Largest lag of a vehicle behind its position in the run, along the run's
            direction of motion, for the run to go on (m), > 0.
        timeout_s: Longest wait of one step (s), > 0; past it :class:`VehicleLagError`.
        clock: Monotonic time source (s).
        sleep: How to wait between checks (s).
        poll_s: Time between checks while waiting (s).
    """

    def __init__(
        self,
        positions: Callable[[], np.ndarray],
        tolerance_m: float,
        *,
        timeout_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        poll_s: float = 0.01,
    ) -> None:
        for name, value in (("tolerance_m", tolerance_m), ("timeout_s", timeout_s)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.tolerance_m = float(tolerance_m)
        self.timeout_s = float(timeout_s)
        self._positions = positions
        self._clock = clock
        self._sleep = sleep
        self._poll_s = poll_s
        self.stats = FollowStats()

    def _gaps(
        self, targets: np.ndarray, directions: np.ndarray, followed: Sequence[int]
    ) -> np.ndarray:
        """Each followed vehicle's lag behind its target along its direction (m, >= 0); inf
        where it has not reported."""
        rows = list(followed)
        positions = np.asarray(self._positions(), dtype=float)[rows]
        lags = np.einsum("ij,ij->i", targets[rows] - positions, directions[rows])
        return np.where(np.isfinite(lags), np.maximum(lags, 0.0), np.inf)

    def wait(
        self,
        t: float,
        targets: np.ndarray,
        heading: np.ndarray,
        followed: Sequence[int],
        on_hold: Callable[[], None] | None = None,
    ) -> float:
        """Return once no vehicle in ``followed`` lags its target by more than the tolerance.

        Args:
            t: The run's time of the step (s), for the error message.
            targets: (n, 3) the run's world ENU positions at ``t`` (m).
            heading: (n, 3) where the run moves each UAV next (any length, world ENU): its lag
                is measured along this; a UAV that the run keeps still (a row shorter than
                1 mm) is not waited for.
            followed: Indices of the vehicles to wait for.
            on_hold: Called once when the step has to wait, before waiting (e.g. to stream
                the targets as setpoints to hold at: the previous step's velocity would carry
                the vehicles past them).

        Returns:
            The time waited (s).

        Raises:
            VehicleLagError: A vehicle is still farther than the tolerance after ``timeout_s``.
        """
        self.stats.steps += 1
        if not len(followed):
            return 0.0
        targets = np.asarray(targets, dtype=float)
        heading = np.asarray(heading, dtype=float)
        length = np.linalg.norm(heading, axis=1, keepdims=True)
        directions = np.where(length > 1e-3, heading / np.maximum(length, 1e-3), 0.0)
        start = self._clock()
        gaps = self._gaps(targets, directions, followed)
        held = bool(np.any(gaps > self.tolerance_m))
        if held and on_hold is not None:
            on_hold()
        while np.any(gaps > self.tolerance_m):
            waited = self._clock() - start
            if waited > self.timeout_s:
                k = int(np.argmax(gaps))
                i = followed[k]
                at = np.round(np.asarray(self._positions(), dtype=float)[i], 2).tolist()
                raise VehicleLagError(
                    f"uav{i} at {at} is {gaps[k]:.2f} m behind its position in the run "
                    f"{np.round(targets[i], 2).tolist()} (world ENU m, t = {t:.2f} s) after "
                    f"{waited:.1f} s of waiting for it; it must come within "
                    f"{self.tolerance_m:g} m of it (--max-lag)"
                )
            self._sleep(self._poll_s)
            gaps = self._gaps(targets, directions, followed)
        waited = self._clock() - start if held else 0.0
        if held:
            self.stats.held_steps += 1
            self.stats.held_s += waited
            self.stats.longest_s = max(self.stats.longest_s, waited)
        self.stats.gap_max_m = max(self.stats.gap_max_m, float(gaps.max()))
        return waited
