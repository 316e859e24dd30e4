"""Seeded faults of the agents' radio: loss, delay and jitter per link, and a dropped agent.

Faults are decided where a prediction arrives (the receiving agent's transport), per link and
per message, from a generator seeded with (seed, sender, receiver, step, round): the same run
loses and delays the same messages whatever the processes' timing, and every clock sees them.
Only the agents' predictions (and a failsafe's beacons) travel by radio; a UAV's own state and
input pass between its autopilot and its agent on board and are never lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DropAgent:
    """An agent whose process is killed during the run.

    Attributes:
        index: the agent (0-based, as in the scenario).
        t_s: the simulated time at which it is killed [s].
    """

    index: int
    t_s: float

    def __post_init__(self) -> None:
        if self.index < 0:
            raise ValueError(f"drop_agent.index: expected >= 0, got {self.index!r}")
        if not (math.isfinite(self.t_s) and self.t_s >= 0.0):
            raise ValueError(f"drop_agent.t_s: expected a finite time >= 0, got {self.t_s!r}")

    @classmethod
    def parse(cls, text: str) -> DropAgent:
        """``I@T``: UAV I (counted from 1, as plots and videos count) killed at T seconds."""
        number, sep, t = text.partition("@")
        if not sep:
            raise ValueError(f"--drop-agent: expected I@T (e.g. 2@4), got {text!r}")
        try:
            uav = int(number)
            if uav < 1:
                raise ValueError(f"UAVs count from 1, got {uav}")
            return cls(uav - 1, float(t))
        except ValueError as e:
            raise ValueError(f"--drop-agent {text!r}: {e}") from None


@dataclass(frozen=True)
class FaultSettings:
    """What the radio between agents does to their messages.

    Attributes:
        loss: probability that one message is lost on one link (0..1).
        delay_s: mean delay of a message on a link [s].
        jitter_s: each delay is drawn uniformly in delay_s +- jitter_s (at least 0) [s].
        drop_agent: an agent killed during the run, or None.
        seed: seed of the draws.
    """

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    drop_agent: DropAgent | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0.0 <= self.loss < 1.0):
            raise ValueError(f"loss: expected a probability in [0, 1), got {self.loss!r}")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: expected a finite value >= 0, got {v!r}")

    @property
    def any(self) -> bool:
        """Whether any message can be lost or delayed."""
        return self.loss > 0.0 or self.delay_s > 0.0 or self.jitter_s > 0.0


@dataclass(frozen=True)
class LinkFate:
    """What happens to one message on one link.

    Attributes:
        lost: it never arrives.
        delay_s: how long after sending it arrives [s].
    """

    lost: bool
    delay_s: float


def fate(faults: FaultSettings, sender: int, receiver: int, step: int, round_: int) -> LinkFate:
    """The seeded fate of the message (``step``, ``round_``) from ``sender`` to ``receiver``."""
    if not faults.any:
        return LinkFate(False, 0.0)
    rng = np.random.default_rng([faults.seed, sender + 1, receiver + 1, step, round_])
    lost = bool(rng.random() < faults.loss)
    jitter = rng.uniform(-faults.jitter_s, faults.jitter_s) if faults.jitter_s > 0 else 0.0
    return LinkFate(lost, max(0.0, faults.delay_s + jitter))
