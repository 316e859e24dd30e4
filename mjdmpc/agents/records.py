"""What a run of agent processes records, per control step and agent, and its summary."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

COUNTED = ("sent", "delivered", "lost", "late", "stale_used", "late_rounds")
"""Per-step, per-agent counts (``sent``: links, one message to one live receiver)."""


@dataclass
class MessageRecord:
    """The message counts of a run, one row per control step.

        ``rows[name]`` holds one (n,) row per step for each of COUNTED and ``max_age_s`` (the
        oldest message an agent used in the step [s]), ``iterations`` and ``alive``; ``late_inputs``
        one count per step (realtime: inputs that missed the step, or came without a solve; the UAV
    kept its last input, then its failsafe braked it).
    """

    n: int
    rows: dict[str, list[np.ndarray]] = field(default_factory=dict)
    late_inputs: list[int] = field(default_factory=list)
    t: list[float] = field(default_factory=list)

    def add(self, t: float, per_agent: dict[str, np.ndarray], late_inputs: int) -> None:
        self.t.append(t)
        for name, row in per_agent.items():
            self.rows.setdefault(name, []).append(np.asarray(row))
        self.late_inputs.append(late_inputs)

    def amend(self, step: int, i: int, counts: dict[str, float]) -> None:
        """Adds the counts of agent i's input for ``step`` that came after its step ended."""
        if step >= len(self.t):
            return
        for name, value in counts.items():
            self.rows[name][step][i] += value

    def arrays(self) -> dict[str, np.ndarray]:
        """``t`` (K,) [s], each count (K, n), ``late_inputs`` (K,)."""
        out = {"t": np.asarray(self.t, dtype=float)}
        for name, rows in self.rows.items():
            out[name] = np.array(rows) if rows else np.zeros((0, self.n))
        out["late_inputs"] = np.asarray(self.late_inputs, dtype=int)
        return out

    def messages(self) -> dict:
        """The summary's ``messages``: totals over the run, the oldest message used [s]."""
        a = self.arrays()
        out = {name: int(a[name].sum()) if name in a else 0 for name in COUNTED[:5]}
        ages = a.get("max_age_s")
        out["max_age_s"] = float(ages.max()) if ages is not None and ages.size else 0.0
        return out
