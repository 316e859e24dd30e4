"""The plant side of a run of agent processes: a Controller whose agents live elsewhere.

:class:`ProcessAgents` is what ``RunRequest.agents`` takes: its ``build`` starts the agents
(or waits for agents started on their own), checks that every one of them runs the same
scenario, parameters, clock and faults, and returns an :class:`AgentTeamController`. Each
step that controller publishes every UAV's state (and the input it applied) to its own agent
and collects their inputs: in lockstep it waits for all of them, in realtime it paces the run
at T_c of wall-clock time and a UAV whose input is late keeps its last one for
``input_hold_s``, then brakes within the rate bound to a hover (``formulation.safe_fallback``,
an offboard-loss failsafe) and its autopilot beacons the held positions until the agent's
inputs come in time again. A dropped agent's process is killed at its time; its vehicle then
brakes and beacons in the same way for the rest of the run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import threading
import time
from pathlib import Path

import numpy as np

from controllers.mpc import formulation
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers.nlp import Solver
from controllers.step import ControllerStep
from mjdmpc.agents import codec, transport
from mjdmpc.agents.codec import Prediction
from mjdmpc.agents.launch import AgentProcesses
from mjdmpc.agents.records import COUNTED, MessageRecord
from mjdmpc.agents.settings import Clock, Launch, TeamSettings, digest

log = logging.getLogger(__name__)

WAITING_PERIOD_S = 0.1
POLL_S = 0.05


class AgentCrashed(RuntimeError):
    """An agent process ended unasked."""


class AgentsNotReady(TimeoutError):
    """Not every agent came up, or they do not all hear each other, within the time-out."""


class AgentSettingsMismatch(ValueError):
    """An agent runs another scenario, parameters, clock or faults than the plant."""


class InputTimeout(TimeoutError):
    """Lockstep: an agent sent no input for a step within ``step_timeout_s``."""


class ProcessAgents:
    """``RunRequest.agents``: the distributed MPC's agents in processes of their own.

    Args:
        settings: the team's settings (scenario, preset, clock, faults, endpoints).
        launch: spawn the processes here, or wait for agents started on their own.
        log_dir: where spawned agents write their output (default: a temporary folder).
        report: where to write the message summary and records (``.json``) and the plot of
            message ages (``-ages.png`` beside it) when the controller closes, or None.
    """

    def __init__(
        self,
        settings: TeamSettings,
        launch: Launch = Launch.PROCESSES,
        log_dir: Path | None = None,
        report: Path | None = None,
    ):
        self.settings, self.launch = settings, launch
        self.log_dir, self.report = log_dir, report
        self.controller: AgentTeamController | None = None
        """The controller of the last :meth:`build` (its summary once the run is over)."""

    @property
    def stem_tag(self) -> str:
        """What the run's file names carry: the launch, the clock unless lockstep, and a
        short hash of the faults when there are any, so runs with other agents' settings
        never overwrite each other's files."""
        tag = self.launch.value
        if self.settings.clock is not Clock.LOCKSTEP:
            tag += f"-{self.settings.clock.value}"
        f = self.settings.faults
        if f.any or f.drop_agent is not None:
            key = repr((f.loss, f.delay_s, f.jitter_s, f.drop_agent, f.seed)).encode()
            tag += f"-faults-{hashlib.sha1(key).hexdigest()[:6]}"
        return tag

    def build(
        self,
        goals: np.ndarray,
        params: MPCParameters,
        limits: VehicleLimits,
        solver: Solver = Solver.AUTO,
    ) -> AgentTeamController:
        settings = dataclasses.replace(self.settings, solver=solver.value)
        self.controller = AgentTeamController(
            settings, goals, params, limits, self.launch, self.log_dir, self.report
        )
        return self.controller


class AgentTeamController:
    """The plant's view of the agents: ``step(state) -> ControllerStep``, ``summary()``,
    ``close()``. Built by :class:`ProcessAgents`; the constructor returns once every agent is
    up and hears every other (or raises, with every process it started ended).

    Raises:
        transport.EndpointInUse: the plant's endpoint is taken.
        AgentCrashed: an agent process ended during the start.
        AgentsNotReady: not all agents came up within ``startup_timeout_s``.
        AgentSettingsMismatch: an agent's scenario, parameters, clock or faults differ.
    """

    def __init__(
        self,
        settings: TeamSettings,
        goals: np.ndarray,
        params: MPCParameters,
        limits: VehicleLimits,
        launch: Launch = Launch.PROCESSES,
        log_dir: Path | None = None,
        report: Path | None = None,
    ):
        self.settings, self.launch, self.report = settings, launch, report
        self.goals = np.asarray(goals, dtype=float)
        self.params, self.limits = params, limits
        self.n = n = len(self.goals)
        self.keys = settings.keys
        self.digest = digest(settings, self.goals, params, limits)
        self.records = MessageRecord(n)
        self.dead: set[int] = set()
        self.dropped_at: dict[int, float] = {}
        self.reference_solves = None
        self._u_prev = np.zeros((n, 6))
        self._late = np.zeros(n, dtype=int)
        """Per UAV, the consecutive steps its input was late (realtime)."""
        self.failsafe_steps = np.zeros(n, dtype=int)
        """Per UAV, the steps its failsafe braked it while its agent was late."""
        self._predictions = np.zeros((n, params.horizon, 3))
        self._k = 0
        self._t0_wall: float | None = None
        self._cond = threading.Condition()
        self._inputs: dict[tuple[int, int], dict] = {}
        self._hellos: dict[int, dict] = {}
        self._closed = False
        self.processes: AgentProcesses | None = None
        self.hold_steps = settings.hold_steps(params)
        drop = settings.faults.drop_agent
        if drop is not None and drop.index >= n:
            raise ValueError(
                f"--drop-agent: agent {drop.index + 1}, but the scenario has {n} UAVs (1..{n})"
            )
        self.endpoints = settings.endpoints(n, None)
        self._session = transport.open_session(self.endpoints)
        try:
            self._subs = [
                self._session.declare_subscriber(self.keys.all_inputs, self._on_input),
                self._session.declare_subscriber(self.keys.all_hellos, self._on_hello),
            ]
            if launch is Launch.PROCESSES:
                self.processes = AgentProcesses(settings, n, log_dir)
                self.processes.start()
            self._wait_ready()
        except BaseException:
            self.close()
            raise

    # -- Zenoh callbacks --------------------------------------------------------------------

    def _on_input(self, sample) -> None:
        body = codec.decode(sample.payload.to_bytes())
        with self._cond:
            self._inputs[(int(body["id"]), int(body["step"]))] = body
            self._cond.notify_all()

    def _on_hello(self, sample) -> None:
        body = codec.decode(sample.payload.to_bytes())
        with self._cond:
            self._hellos[int(body["id"])] = body
            self._cond.notify_all()

    # -- start ------------------------------------------------------------------------------

    def _control(self, what: str, **extra) -> None:
        self._session.put(self.keys.control, codec.encode({"type": what, **extra}))

    def _check_processes(self, during: str) -> None:
        if self.processes is None:
            return
        for i, rc in self.processes.exited().items():
            raise AgentCrashed(
                f"agent {i}'s process exited with status {rc} {during}; its log "
                f"{self.processes.log_path(i)}: {self.processes.log_tail(i)}"
            )

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.settings.startup_timeout_s
        everyone = set(range(self.n))
        while True:
            self._control("waiting")
            self._check_processes("during the start")
            with self._cond:
                hellos = dict(self._hellos)
            for i, h in hellos.items():
                if i not in everyone:
                    raise AgentSettingsMismatch(
                        f"agent {i} answered, but the scenario has {self.n} UAVs "
                        f"(ids 0..{self.n - 1})"
                    )
                diff = {
                    key: (value, h["digest"].get(key))
                    for key, value in self.digest.items()
                    if h["digest"].get(key) != value
                }
                if diff:
                    text = ", ".join(f"{k}: plant {a!r}, agent {b!r}" for k, (a, b) in diff.items())
                    raise AgentSettingsMismatch(f"agent {i} runs other settings: {text}")
            ready = {
                i for i, h in hellos.items() if h["plant"] and set(h["heard"]) >= everyone - {i}
            }
            if ready == everyone:
                break
            if time.monotonic() > deadline:
                missing = sorted(everyone - set(hellos))
                deaf = {i: sorted(everyone - {i} - set(h["heard"])) for i, h in hellos.items()}
                deaf = {i: d for i, d in deaf.items() if d}
                raise AgentsNotReady(
                    f"within {self.settings.startup_timeout_s:g} s on "
                    f"{', '.join(self.endpoints.listen)} (run {self.settings.run!r}): "
                    f"agents never heard from: {missing or 'none'}; agents not hearing all "
                    f"others: {deaf or 'none'}"
                )
            time.sleep(WAITING_PERIOD_S)
        self._control("start")
        log.info("%d agents up (run %s)", self.n, self.settings.run)

    # -- steps ------------------------------------------------------------------------------

    def _drop_due(self, t: float) -> None:
        drop = self.settings.faults.drop_agent
        if drop is None or drop.index in self.dead or t < drop.t_s - 1e-9:
            return
        if self.processes is not None:
            self.processes.kill(drop.index)
        else:
            self._control("drop", id=drop.index)
        self.dead.add(drop.index)
        self.dropped_at[drop.index] = t
        log.warning("t = %.2f s: agent %d dropped; its UAV brakes and hovers", t, drop.index)

    def _beacon(self, j: int, k: int, state: np.ndarray) -> None:
        """Agent j's vehicle without an input (dropped, or late past ``input_hold_s``): the
        failsafe's input, and its held positions broadcast in the agent's place."""
        p = self.params
        u = formulation.safe_fallback(self._u_prev[j], p, self.limits)
        self._u_prev[j] = u
        moves = np.tile(u, (1, p.N_c, 1))
        positions = formulation.predict_positions(np.asarray(state[j])[None], moves, p)[0]
        self._predictions[j] = positions
        pred = Prediction(j, k, 0, positions, 0.0, True, beacon=True)
        self._session.put(self.keys.pred(j, k, 0), pred.to_bytes())

    def step(self, state: np.ndarray) -> ControllerStep:
        """Every UAV's input from the measured (n, 6) states."""
        t_start = time.perf_counter()
        p = self.params
        k = self._k
        t = k * p.T_c
        state = np.asarray(state, dtype=float)
        realtime = self.settings.clock is Clock.REALTIME
        if realtime:
            if self._t0_wall is None:
                self._t0_wall = time.monotonic()
            delay = self._t0_wall + k * p.T_c - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self._drop_due(t)
        alive = [i for i in range(self.n) if i not in self.dead]
        applied = self._u_prev.copy()
        for j in sorted(self.dead):
            self._beacon(j, k, state)
        for i in alive:
            body = {"step": k, "t": t, "state": state[i], "u_prev": applied[i]}
            self._session.put(self.keys.state(i, k), codec.encode(body))
        if realtime:
            got = self._collect(k, alive, self._t0_wall + (k + 1) * p.T_c, wait_all=False)
        else:
            got = self._collect(k, alive, time.monotonic() + self.settings.step_timeout_s)
        self._k += 1
        return self._record(k, t, alive, got, state, time.perf_counter() - t_start)

    def _collect(self, k: int, alive: list[int], deadline: float, wait_all: bool = True):
        """The inputs of step ``k`` that came by the monotonic ``deadline`` (lockstep: all of
        them, or InputTimeout)."""
        while True:
            with self._cond:
                got = {i: self._inputs[(i, k)] for i in alive if (i, k) in self._inputs}
                left = deadline - time.monotonic()
                if len(got) < len(alive) and left > 0:
                    self._cond.wait(timeout=min(left, POLL_S))
                    got = None
            if got is not None:
                break
            self._check_processes(f"during step {k}")
        if len(got) < len(alive) and wait_all:
            missing = sorted(set(alive) - set(got))
            raise InputTimeout(
                f"step {k}: no input from agents {missing} within "
                f"{self.settings.step_timeout_s:g} s"
            )
        with self._cond:
            for key in [key for key in self._inputs if key[1] <= k]:
                body = self._inputs.pop(key)
                if key[1] < k:  # realtime: an input that came after its step; keep its counts
                    self._amend(key[1], key[0], body)
        return got

    def _amend(self, step: int, i: int, body: dict) -> None:
        links = int(self.records.rows["alive"][step].sum()) - 1
        counts = {name: body[name] for name in COUNTED}
        counts["sent"] = body["sent"] * links
        self.records.amend(step, i, counts)

    def _record(self, k, t, alive, got, state, wall_s) -> ControllerStep:
        n = self.n
        row = {name: np.zeros(n) for name in COUNTED}
        row["max_age_s"] = np.zeros(n)
        row["iterations"] = np.zeros(n)
        row["alive"] = np.zeros(n)
        fallback = np.zeros(n, dtype=bool)
        compute, medians, failures, relaxed = [0.0], [], 0, 0
        links = len(alive) - 1
        for i in alive:
            row["alive"][i] = 1.0
            body = got.get(i)
            if body is not None:
                for name in COUNTED:
                    row[name][i] = body[name]
                row["sent"][i] = body["sent"] * links
            if body is None or body["u"] is None:
                # realtime: late (or too late to solve); the UAV keeps its last input, then
                # its failsafe brakes it and beacons in the agent's place
                self._late[i] += 1
                if self._late[i] > self.hold_steps:
                    self._beacon(i, k, state)
                    self.failsafe_steps[i] += 1
                    fallback[i] = True
                    row["sent"][i] += links
                if body is None:
                    continue
            else:
                self._late[i] = 0
                self._u_prev[i] = np.asarray(body["u"], dtype=float)
                self._predictions[i] = np.asarray(body["positions"], dtype=float)
            row["max_age_s"][i] = body["max_age_s"]
            row["iterations"][i] = body["iterations"]
            compute.append(body["compute_time_s"])
            if body["solve_time_median_s"] is not None:
                medians.append(body["solve_time_median_s"])
            failures += body["failures"]
            relaxed += int(body["relaxed"])
            fallback[i] = fallback[i] or body["fell_back"]
        for j in self.dead:
            fallback[j] = True
            row["sent"][j] = len(alive)  # its beacon, to every live agent
        late = sum(1 for i in alive if got.get(i) is None or got[i]["u"] is None)
        self.records.add(t, row, late)
        return ControllerStep(
            u=self._u_prev.copy(),
            predictions=self._predictions.copy(),
            solve_time_s=wall_s,
            agent_time_max_s=max(compute),
            iterations=int(row["iterations"].max()),
            failures=failures,
            fallback=fallback,
            relaxed=int(relaxed > 0),
            agent_solve_median_s=float(np.median(medians)) if medians else None,
        )

    # -- the end ----------------------------------------------------------------------------

    def summary(self) -> dict:
        """What the run's JSON carries under ``agents`` (docs/agents.md)."""
        f = self.settings.faults
        a = self.records.arrays()
        return {
            "agents": self.launch.value,
            "transport": "zenoh",
            "clock": self.settings.clock.value,
            "run": self.settings.run,
            "endpoint": list(self.endpoints.listen),
            "faults": {
                "loss": f.loss,
                "delay_s": f.delay_s,
                "jitter_s": f.jitter_s,
                "seed": f.seed,
                "drop_agent": None
                if f.drop_agent is None
                else {"index": f.drop_agent.index, "t_s": f.drop_agent.t_s},
            },
            "round_s": self.settings.round_length(self.params),
            "v_stale_m_s": self.settings.stale_speed(self.limits),
            "messages": self.records.messages(),
            "late_rounds": int(a["late_rounds"].sum()) if "late_rounds" in a else 0,
            "late_inputs": int(a["late_inputs"].sum()),
            "input_hold_s": self.settings.input_hold_s,
            "failsafe_steps": int(self.failsafe_steps.sum()),
            "dropped": {str(i): t for i, t in self.dropped_at.items()},
            "log_dir": None if self.processes is None else str(self.processes.log_dir),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """Per step and agent: the counts of :mod:`mjdmpc.agents.records`."""
        return self.records.arrays()

    def close(self) -> None:
        """Asks every agent to stop, ends the processes it started, closes the session."""
        if self._closed:
            return
        self._closed = True
        try:
            self._control("stop")
        except Exception as e:  # noqa: BLE001 - a closed session must not hide the cause
            log.warning("could not ask the agents to stop: %s", e)
        if self.processes is not None:
            self.processes.stop()
        self._session.close()
        if self.report is not None and self._k > 0:
            self.write_report(self.report)

    def write_report(self, path: Path) -> list[Path]:
        """The summary and the per-step records as JSON, and the plot of message ages."""
        from mjdmpc.agents import plots

        path = Path(path)
        arrays = self.arrays()
        body = {"summary": self.summary(), "records": {k: v.tolist() for k, v in arrays.items()}}
        path.write_text(json.dumps(body, indent=1) + "\n")
        png = plots.message_ages(arrays, path.with_name(path.stem + "-ages.png"))
        return [path, png]
