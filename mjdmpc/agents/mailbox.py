"""An agent's received predictions: the radio's faults applied, what each round may use.

In lockstep the radio is simulated: the message of round q of step k leaves at
t_k + q tau (tau the round length) and arrives ``delay`` later, or never when lost; round r
of step k may use what has arrived by t_k + r tau. Every message physically arrives (over
loopback TCP, at once), so an agent waits for each peer's messages up to round r - 1, then
uses only those the simulated radio delivered in time: the outcome does not depend on the
processes' timing. In realtime a lost message is dropped where it arrives, a delayed one is
handed over only after its delay, and a round waits for its messages until its deadline.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from dataclasses import dataclass, field

from mjdmpc.agents import faults as faults_
from mjdmpc.agents.codec import Prediction
from mjdmpc.agents.settings import Clock

FINAL_ROUND_OFFSET = 1000
"""A final marker's fate is drawn as round + this (a draw of its own)."""
KEEP = 64
"""Messages kept per sender."""


@dataclass(frozen=True)
class Used:
    """What one round takes of one neighbour.

    Attributes:
        pred: the message used.
        age_steps: control steps since it was current (0: of this step).
        fresh: it is the neighbour's latest iterate for this round (or its final plan).
    """

    pred: Prediction
    age_steps: int
    fresh: bool


@dataclass
class Counts:
    """One agent's receptions in one control step (per link: one message, one receiver)."""

    delivered: int = 0
    lost: int = 0
    late: int = 0
    stale_used: int = 0
    max_age_s: float = 0.0
    late_rounds: int = 0

    def as_dict(self) -> dict:
        return dict(vars(self))


@dataclass(order=True)
class _Pending:
    due: float
    seq: int
    pred: Prediction = field(compare=False)


class Mailbox:
    """Agent ``index``'s receptions (thread-safe: Zenoh delivers on its own threads).

    Args:
        index: the receiving agent.
        clock: lockstep (simulated radio) or realtime.
        faults: the radio's faults.
        T_c: the control step [s].
        round_s: one Jacobi round [s].
    """

    def __init__(
        self,
        index: int,
        clock: Clock,
        faults: faults_.FaultSettings,
        T_c: float,
        round_s: float,
    ):
        self.index, self.clock, self.faults = index, clock, faults
        self.T_c, self.round_s = T_c, round_s
        self._cond = threading.Condition()
        self._progress: dict[int, tuple[int, int, bool]] = {}
        self._usable: dict[int, list[tuple[float, Prediction]]] = {}
        self._delivered: dict[int, tuple[int, int, bool]] = {}
        self.need = (0, 1)
        """(step, round) whose solve is next: a message meant for an earlier one is late."""
        self.counts = Counts()
        self._pending: list[_Pending] = []
        self._seq = itertools.count()
        self._closed = False
        self._thread: threading.Thread | None = None
        if clock is Clock.REALTIME and faults.any:
            self._thread = threading.Thread(target=self._deliver_due, daemon=True)
            self._thread.start()

    def send_time(self, step: int, round_: int) -> float:
        """Lockstep: when the message of (step, round) leaves [s, simulated]."""
        return step * self.T_c + round_ * self.round_s

    def receive(self, pred: Prediction) -> None:
        """A prediction arrived (from a Zenoh callback)."""
        if pred.sender == self.index:
            return
        fate_round = pred.round + (FINAL_ROUND_OFFSET if pred.final and not pred.beacon else 0)
        fate = faults_.fate(self.faults, pred.sender, self.index, pred.step, fate_round)
        counted = not pred.final or pred.beacon  # a final marker repeats the last message
        marker_round = pred.round + 1 if pred.final and not pred.beacon else pred.round
        with self._cond:
            self._progress[pred.sender] = (pred.step, pred.round, pred.final)
            if self.clock is Clock.LOCKSTEP:
                if fate.lost:
                    self.counts.lost += counted
                else:
                    sent = self.send_time(pred.step, marker_round)
                    arrival = sent + fate.delay_s
                    deadline = self.send_time(pred.step, pred.round + 1)
                    if counted:
                        if arrival > deadline + 1e-9:
                            self.counts.late += 1
                        else:
                            self.counts.delivered += 1
                    self._store(arrival, pred)
                self._cond.notify_all()
                return
            if fate.lost:
                self.counts.lost += counted
                return
            if fate.delay_s <= 0.0:
                self._hand_over(pred, counted)
                return
            heapq.heappush(
                self._pending,
                _Pending(time.monotonic() + fate.delay_s, next(self._seq), pred),
            )
            self._cond.notify_all()

    def _store(self, arrival: float, pred: Prediction) -> None:
        box = self._usable.setdefault(pred.sender, [])
        box.append((arrival, pred))
        if len(box) > KEEP:
            del box[0]

    def _hand_over(self, pred: Prediction, counted: bool) -> None:
        """Realtime: the message is delivered now (lock held)."""
        if counted:
            if (pred.step, pred.round + 1) < self.need:
                self.counts.late += 1
            else:
                self.counts.delivered += 1
        self._store(time.monotonic(), pred)
        self._delivered[pred.sender] = (pred.step, pred.round, pred.final)
        self._cond.notify_all()

    def _deliver_due(self) -> None:
        with self._cond:
            while not self._closed:
                now = time.monotonic()
                while self._pending and self._pending[0].due <= now:
                    p = heapq.heappop(self._pending)
                    self._hand_over(p.pred, not p.pred.final or p.pred.beacon)
                timeout = self._pending[0].due - now if self._pending else 0.5
                self._cond.wait(timeout=max(timeout, 0.0))

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    @staticmethod
    def _done(progress: tuple[int, int, bool] | None, step: int, round_: int) -> bool:
        if progress is None:
            return False
        s, q, final = progress
        return (s, q) >= (step, round_ - 1) or (s == step and final) or s > step

    def wait_round(self, step: int, round_: int, peers: list[int], deadline: float) -> bool:
        """Waits until every peer's messages for round ``round_`` of ``step`` are in (lockstep:
        have physically arrived; realtime: have been delivered) or the monotonic ``deadline``
        passes; True when all were in."""
        progress = self._progress if self.clock is Clock.LOCKSTEP else self._delivered
        with self._cond:
            self.need = (step, round_)
            while True:
                if all(self._done(progress.get(j), step, round_) for j in peers):
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or self._closed:
                    self.counts.late_rounds += 1
                    return False
                self._cond.wait(timeout=left)

    def inbox(self, step: int, round_: int) -> dict[int, Used]:
        """Per neighbour, the newest message round ``round_`` of ``step`` may use."""
        start = self.send_time(step, round_)
        out = {}
        with self._cond:
            for j, box in self._usable.items():
                best = None
                for arrival, pred in box:
                    if (pred.step, pred.round) >= (step, round_):
                        continue
                    if self.clock is Clock.LOCKSTEP and arrival > start + 1e-9:
                        continue
                    if best is None or (pred.step, pred.round, pred.final) > (
                        best.step,
                        best.round,
                        best.final,
                    ):
                        best = pred
                if best is None:
                    continue
                fresh = (best.step, best.round) == (step, round_ - 1) or (
                    best.step == step and best.final
                )
                age = step - best.step
                if not fresh:
                    self.counts.stale_used += 1
                self.counts.max_age_s = max(self.counts.max_age_s, age * self.T_c)
                out[j] = Used(best, age, fresh)
        return out

    def take_counts(self) -> Counts:
        """This step's counts, reset for the next."""
        with self._cond:
            c, self.counts = self.counts, Counts()
        return c
