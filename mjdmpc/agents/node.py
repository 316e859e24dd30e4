"""The agent process: one UAV's distributed MPC on its own, over Zenoh.

It receives only its own state (``agent/<i>/state/<k>``, from its autopilot: the plant) and
its neighbours' predictions, runs the paper's Jacobi rounds (``jacobi.AgentSolver``) with the
messages its mailbox lets each round use (stale ones as ``stale`` says), and publishes its
input with what the step recorded (``agent/<i>/input/<k>``). Before the first step it
announces itself (``agent/<i>/hello``) until the plant has heard everyone.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time

import numpy as np

from controllers.mpc.distributed import REALTIME_SOLVE_SHARE
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers.nlp import Solver
from mjdmpc.agents import codec, stale, transport
from mjdmpc.agents.codec import Prediction
from mjdmpc.agents.jacobi import AgentSolver
from mjdmpc.agents.mailbox import Mailbox
from mjdmpc.agents.settings import INPUT_MARGIN_S, Clock, TeamSettings, digest

log = logging.getLogger(__name__)

HELLO_PERIOD_S = 0.1
DROPPED_STATUS = 9
"""Exit status of an agent the plant dropped (``--drop-agent`` with external agents)."""


class PlantSilent(TimeoutError):
    """The plant published no state for this agent within ``plant_timeout_s``."""


class AgentNode:
    """Agent ``index`` of a team with these ``goals`` ((n, 3), ENU [m])."""

    def __init__(
        self,
        index: int,
        goals: np.ndarray,
        params: MPCParameters,
        limits: VehicleLimits,
        settings: TeamSettings,
    ):
        self.index, self.settings = index, settings
        self.params, self.limits = params, limits
        self.n = len(goals)
        self.keys = settings.keys
        self.solver = AgentSolver(index, goals, params, limits, Solver(settings.solver))
        if settings.clock is Clock.REALTIME:  # no solver build inside a step, hand-overs bounded
            self.solver.problems.prepare(params.T_c * REALTIME_SOLVE_SHARE)
        self._warm_up(goals)
        self.round_s = settings.round_length(params)
        self.v_stale = settings.stale_speed(limits)
        self.digest = digest(settings, np.asarray(goals, dtype=float), params, limits)
        self.mailbox = Mailbox(index, settings.clock, settings.faults, params.T_c, self.round_s)
        self.peers = [j for j in range(self.n) if j != index]
        self._states: queue.Queue = queue.Queue()
        self._heard: set[int] = set()
        self._heard_plant = False
        self._started = threading.Event()
        self._stop = threading.Event()
        self._session = None

    def _warm_up(self, goals: np.ndarray) -> None:
        """One throw-away solve, so that the first step does not pay for loading the solver
        (which would make the first rounds late on the realtime clock)."""
        if self.n < 2:
            return
        w = AgentSolver(self.index, goals, self.params, self.limits, Solver(self.settings.solver))
        state = np.zeros(6)
        state[:3] = np.asarray(goals, dtype=float)[self.index] - [3.0, 0.0, 0.0]
        own = w.begin(state)
        w.iterate({(self.index + 1) % self.n: own + [3.0, 0.0, 0.0]})

    def run(self) -> None:
        """Serves until the plant says stop.

        Raises:
            transport.EndpointInUse: its listen endpoint is taken.
            PlantSilent: no state came within ``plant_timeout_s``.
        """
        endpoints = self.settings.endpoints(self.n, self.index)
        self._session = session = transport.open_session(endpoints)
        try:
            subs = [
                session.declare_subscriber(self.keys.all_preds, self._on_pred),
                session.declare_subscriber(self.keys.states_of(self.index), self._on_state),
                session.declare_subscriber(self.keys.all_hellos, self._on_hello),
                session.declare_subscriber(self.keys.control, self._on_control),
            ]
            log.info("agent %d up on %s", self.index, endpoints.listen)
            hello = threading.Thread(target=self._announce, daemon=True)
            hello.start()
            self._serve()
            hello.join(timeout=1.0)
            del subs
        finally:
            self.mailbox.close()
            session.close()

    def _on_pred(self, sample) -> None:
        try:
            self.mailbox.receive(Prediction.from_bytes(sample.payload.to_bytes()))
        except codec.CodecError as e:
            log.warning("agent %d: bad prediction on %s: %s", self.index, sample.key_expr, e)

    def _on_state(self, sample) -> None:
        self._states.put((time.monotonic(), codec.decode(sample.payload.to_bytes())))

    def _on_hello(self, sample) -> None:
        j = transport.agent_of(str(sample.key_expr))
        if j != self.index:
            self._heard.add(j)

    def _on_control(self, sample) -> None:
        body = codec.decode(sample.payload.to_bytes())
        what = body.get("type")
        self._heard_plant = True
        if what == "drop" and body.get("id") == self.index:  # started on its own: die now
            log.warning("agent %d: dropped by the plant", self.index)
            os._exit(DROPPED_STATUS)
        if what == "start":
            self._started.set()
        elif what == "stop":
            self._stop.set()
            self._states.put(None)

    def _announce(self) -> None:
        key = self.keys.hello(self.index)
        while not (self._started.is_set() or self._stop.is_set()):
            body = {
                "id": self.index,
                "heard": sorted(self._heard),
                "plant": self._heard_plant,
                "digest": self.digest,
            }
            self._session.put(key, codec.encode(body))
            time.sleep(HELLO_PERIOD_S)

    def _serve(self) -> None:
        timeout = self.settings.plant_timeout_s
        realtime = self.settings.clock is Clock.REALTIME
        first = True
        phase = np.inf  # realtime: the plant's step 0 on this agent's clock, its earliest estimate
        while not self._stop.is_set():
            wait = self.settings.startup_timeout_s + timeout if first else timeout
            try:
                item = self._states.get(timeout=wait)
            except queue.Empty:
                raise PlantSilent(
                    f"agent {self.index}: no state from the plant on "
                    f"{self.keys.states_of(self.index)} within {wait:g} s (is `mjdmpc run "
                    f"... --agents external --run {self.settings.run}` running?)"
                ) from None
            while realtime and item is not None and not self._states.empty():
                item = self._states.get_nowait()  # behind: a past step's input is no use
            if item is None:
                return
            arrived, msg = item
            first = False
            k = int(msg["step"])
            phase = min(phase, arrived - k * self.params.T_c)
            u_prev = msg.get("u_prev")
            self._step(
                k,
                np.asarray(msg["state"], dtype=float),
                None if u_prev is None else np.asarray(u_prev, dtype=float),
                phase + k * self.params.T_c if realtime else time.monotonic(),
            )

    def _publish(self, pred: Prediction) -> None:
        self._session.put(self.keys.pred(self.index, pred.step, pred.round), pred.to_bytes())

    def _step(self, k: int, state: np.ndarray, u_prev: np.ndarray | None, t_begin: float) -> None:
        """One control step from the (6,) state and the (6,) input the vehicle applied last
        (None: the agent's own last input), begun at the monotonic ``t_begin`` (realtime: when
        the plant began the step, which a late state does not move): iteration 0, the Jacobi
        rounds, the input (none in realtime when no round could be solved in time: the
        vehicle's failsafe then acts, not an unsolved plan)."""
        p, s = self.params, self.solver
        positions = s.begin(state, u_prev)
        k_own = p.K_i
        self._publish(Prediction(self.index, k, 0, positions, k_own, False))
        sent = 1
        rounds = 0
        r = 1
        while r <= p.P_max:
            if self.settings.clock is Clock.LOCKSTEP:
                deadline = time.monotonic() + self.settings.step_timeout_s
            else:
                deadline = t_begin + r * self.round_s
            self.mailbox.wait_round(k, r, self.peers, deadline)
            used = self.mailbox.inbox(k, r)
            if r > 1:
                ks = [k_own]
                for j in self.peers:
                    u = used.get(j)
                    if u is None or not u.fresh:
                        ks.append(np.inf)
                    else:
                        ks.append(0.0 if u.pred.final else u.pred.K)
                if max(ks) <= p.eps:
                    break
            if self.settings.clock is Clock.REALTIME and time.monotonic() > t_begin + (
                p.T_c - INPUT_MARGIN_S
            ):
                break  # no time left for another solve
            others = {
                j: stale.as_seen(
                    s.own,
                    u.pred.positions,
                    u.age_steps,
                    p.T_c,
                    self.v_stale,
                    s.half_planes,
                )
                for j, u in used.items()
            }
            k_own, positions = s.iterate(others)
            rounds += 1
            self._publish(Prediction(self.index, k, r, positions, k_own, False))
            sent += 1
            r += 1
        self._publish(Prediction(self.index, k, r - 1, positions, k_own, True))
        u = s.commit()
        if rounds == 0 and self.settings.clock is Clock.REALTIME:
            log.debug("agent %d: step %d came too late for a round; no input", self.index, k)
            u = None
        a = s.agent
        counts = self.mailbox.take_counts()
        body = {
            "id": self.index,
            "step": k,
            "u": u,
            "positions": positions,
            "iterations": rounds,
            "compute_time_s": a.compute_time_s,
            "failures": a.failures,
            "fell_back": a.fell_back,
            "relaxed": a.relaxed,
            "solve_time_median_s": float(np.median(s.solve_times)) if s.solve_times else None,
            "sent": sent,
            **counts.as_dict(),
        }
        self._session.put(self.keys.input(self.index, k), codec.encode(body))
