"""How a team of agent processes runs: clock, faults, endpoints, time-outs."""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from controllers.parameters import MPCParameters, VehicleLimits
from mjdmpc.agents import transport
from mjdmpc.agents.faults import FaultSettings


class Clock(enum.Enum):
    """Whose time the agents keep."""

    LOCKSTEP = "lockstep"
    """The plant waits for every agent's input and each round for every message a simulated
    radio delivers in time (rounds of T_c / P_max, simulated): a fault-free run is
    deterministic and equals the in-process one."""
    REALTIME = "realtime"
    """Each step lasts T_c of wall-clock time; rounds have deadlines inside it and a message
    that misses its round's deadline counts as late."""


class Launch(enum.Enum):
    """Who starts the agent processes."""

    PROCESSES = "processes"
    """The plant spawns one process per agent on this machine (and ends them)."""
    EXTERNAL = "external"
    """The agents are started on their own (``mjdmpc agent``); the plant waits for them."""


INPUT_MARGIN_S = 0.02
"""Realtime: the part of T_c kept for an agent's input to reach the plant [s]."""


@dataclass(frozen=True)
class TeamSettings:
    """One run's agent processes, as the plant and every agent must agree on them.

    Attributes:
        scenario: the scenario name or file each agent loads (its own goal and parameters).
        preset: the parameter preset.
        solver: the agents' solver (``controllers.solvers.nlp.Solver`` value).
        run: the run's name in the key expressions (``mjdmpc/<run>/...``).
        clock: lockstep or realtime (:class:`Clock`).
        faults: loss, delay, jitter, a dropped agent, and their seed.
        host, port: the one-host mesh (plant at port, agent i at port + 1 + i).
        listen, connect: this process's explicit endpoints, overriding host and port (other
            machines: docs/agents.md).
        round_s: the length of one Jacobi round [s], simulated in lockstep, on the wall clock
            in realtime (None: T_c / P_max, less the input margin in realtime).
        v_stale: the speed bound by which a stale neighbour's separation is widened [m/s]
            (None: sqrt(3) v_max, the fastest a UAV can fly within its per-axis bounds).
        startup_timeout_s: the longest wait for every agent to be up and hear the others [s].
        step_timeout_s: lockstep: the longest wait for one step's inputs (plant) or one
            round's messages (agent) [s].
        plant_timeout_s: the longest an agent waits for its next state before it gives up [s].
        input_hold_s: realtime: how long a UAV whose agent's inputs are late keeps its last
            input [s]; after that its autopilot brakes it within the rate bound to a hover and
            beacons its held positions, as for a dropped agent, until inputs come in time again
            (an autopilot's offboard-loss failsafe, PX4's COM_OF_LOSS_T). 0: brake at the
            first late input.
    """

    scenario: str
    preset: str
    solver: str = "auto"
    run: str = "run"
    clock: Clock = Clock.LOCKSTEP
    faults: FaultSettings = field(default_factory=FaultSettings)
    host: str = transport.DEFAULT_HOST
    port: int = transport.DEFAULT_PORT
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    round_s: float | None = None
    v_stale: float | None = None
    startup_timeout_s: float = 120.0
    step_timeout_s: float = 60.0
    plant_timeout_s: float = 60.0
    input_hold_s: float = 0.2

    def __post_init__(self) -> None:
        transport.Keys(self.run)  # checks the name
        if not (0 < self.port < 65536 - 256):
            raise ValueError(f"port: expected 1..65279, got {self.port!r}")
        for name in ("round_s", "v_stale"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a positive finite value, got {v!r}")
        for name in ("startup_timeout_s", "step_timeout_s", "plant_timeout_s"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"{name}: expected > 0, got {v!r}")
        hold = self.input_hold_s
        if not (math.isfinite(hold) and hold >= 0):
            raise ValueError(f"input_hold_s: expected a finite value >= 0, got {hold!r}")

    @property
    def keys(self) -> transport.Keys:
        return transport.Keys(self.run)

    def endpoints(self, n: int, who: int | None) -> transport.Endpoints:
        """The plant's (``who`` None) or agent ``who``'s endpoints."""
        mesh = transport.local_mesh(self.host, self.port, n, who)
        if self.listen or self.connect:
            return transport.Endpoints(self.listen or mesh.listen, self.connect)
        return mesh

    def round_length(self, params: MPCParameters) -> float:
        """One Jacobi round [s]."""
        if self.round_s is not None:
            return self.round_s
        if self.clock is Clock.REALTIME:
            return (params.T_c - INPUT_MARGIN_S) / params.P_max
        return params.T_c / params.P_max

    def hold_steps(self, params: MPCParameters) -> int:
        """Late steps a UAV keeps its last input before its failsafe brakes it."""
        return int(math.floor(self.input_hold_s / params.T_c + 1e-9))

    def stale_speed(self, limits: VehicleLimits) -> float:
        """[m/s] the widening speed of a stale neighbour's separation."""
        return self.v_stale if self.v_stale is not None else math.sqrt(3.0) * limits.v_max


def digest(
    settings: TeamSettings, goals: np.ndarray, params: MPCParameters, limits: VehicleLimits
) -> dict:
    """What plant and agents compare before a run: the fields that must agree, and a hash."""
    fields = {
        "n": int(len(goals)),
        "goals": hashlib.sha1(np.ascontiguousarray(goals, dtype=float).tobytes()).hexdigest(),
        "params": _hash(dataclasses.asdict(params)),
        "limits": _hash(dataclasses.asdict(limits)),
        "clock": settings.clock.value,
        "loss": settings.faults.loss,
        "delay_s": settings.faults.delay_s,
        "jitter_s": settings.faults.jitter_s,
        "seed": settings.faults.seed,
        "round_s": settings.round_length(params),
        "v_stale": settings.stale_speed(limits),
        "solver": settings.solver,
    }
    return fields


def _hash(d: dict) -> str:
    text = json.dumps(d, sort_keys=True, default=lambda x: getattr(x, "value", repr(x)))
    return hashlib.sha1(text.encode()).hexdigest()
