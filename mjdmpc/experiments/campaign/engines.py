"""Where a campaign's runs fly: a local pool of spawned processes, or Ray tasks.

Both engines keep at most twice as many runs in flight as there are workers, hand each finished
row to ``on_row`` in the calling thread as it arrives, and stop submitting once ``stop`` is
set. The local pool then asks the runs in progress to end at their next step (their rows,
outcome ``interrupted``, are not kept); Ray cancels its tasks. Each worker runs its compiled
solvers on one OpenMP thread (unless ``OMP_NUM_THREADS`` is set), so W workers use W cores and
the same run gives the same figures on either engine.

A local Ray is started with its node address pinned to 127.0.0.1 and no dashboard, and its
processes talk over 127.0.0.1; Ray 2.61's own gRPC servers (GCS, raylet, workers) still listen
on every interface, which ``ray.init`` has no option against (Ray's token authentication is
what guards them).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from mjdmpc import loop
from mjdmpc.experiments.campaign import task as task_module
from mjdmpc.experiments.campaign.spec import CampaignError
from mjdmpc.experiments.campaign.task import Task

log = logging.getLogger(__name__)

ENGINES = ("local", "ray")
RowSink = Callable[[dict[str, Any]], None]
POLL_S = 0.2
"""How often an engine looks at the stop flag while it waits for rows [s]."""
ATTEMPTS = 2
"""A run whose worker process dies is tried this many times before it counts as failed."""
PARENT_POLL_S = 0.5
"""How often a local worker checks that the campaign's process is still there [s]."""


class Engine(Protocol):
    workers: int
    name: str

    def start(self) -> None:
        """Everything that can fail before any run (raises CampaignError)."""

    def run(self, tasks: Sequence[Task], on_row: RowSink, stop: loop.StopSignal) -> None:
        """Flies the tasks; ``on_row`` gets each finished row."""

    def close(self) -> None: ...


THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Thread counts of OpenMP and the BLAS libraries: 1 in every worker unless the user set them.
numpy's BLAS reads them once, when numpy is imported, so a pool's workers get them in their
environment at start (Ray sets OMP_NUM_THREADS=1 in its workers itself): BLAS threads that
spin beside W workers on W cores made each run 2 to 3 times slower."""


@contextlib.contextmanager
def _one_thread_per_worker() -> Iterator[None]:
    """:data:`THREAD_VARIABLES` set to 1 where unset, for processes started in the block."""
    added = [v for v in THREAD_VARIABLES if v not in os.environ]
    os.environ.update(dict.fromkeys(added, "1"))
    try:
        yield
    finally:
        for v in added:
            os.environ.pop(v, None)


def run_task(task: Task, stop: loop.StopSignal | None = None) -> dict[str, Any]:
    """What a worker calls: one run (the engine gives the parallelism)."""
    return task_module.execute(task, stop)


_WORKER_STOP: Any = None


def _init_local_worker(stop_event: Any) -> None:
    global _WORKER_STOP
    _WORKER_STOP = stop_event
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the campaign's process decides (Ctrl-C)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    """Ends this worker once the campaign's process is gone (killed with SIGKILL, it cannot
    say so): a pool worker would otherwise wait for work for ever, holding its terminal."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def _run_local(task: Task) -> dict[str, Any]:
    return run_task(task, _WORKER_STOP)


def died_row(task: Task, why: str) -> dict[str, Any]:
    """The row of a run whose worker died."""
    return task_module.row(task, task_module.failed_summary(task, why), [], None)


class LocalEngine:
    """A pool of spawned processes (fresh interpreters: no inherited state)."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1

    def start(self) -> None:
        pass

    def close(self) -> None:
        pass

    def run(self, tasks: Sequence[Task], on_row: RowSink, stop: loop.StopSignal) -> None:
        spawn = multiprocessing.get_context("spawn")
        event = spawn.Event()
        queue = list(reversed(tasks))
        lost_count: dict[str, int] = {}
        while queue and not stop.is_set():
            with _one_thread_per_worker():  # the workers' environment, read as they start
                pool = ProcessPoolExecutor(
                    self.workers,
                    mp_context=spawn,
                    initializer=_init_local_worker,
                    initargs=(event,),
                )
                try:
                    lost = self._drain(pool, queue, on_row, stop, event)
                finally:
                    pool.shutdown(wait=True, cancel_futures=True)
            for t in lost:  # in flight when a process died: tried again in a new pool
                lost_count[t.key] = lost_count.get(t.key, 0) + 1
                if lost_count[t.key] >= ATTEMPTS:
                    on_row(died_row(t, f"the run's process died ({ATTEMPTS} times)"))
                elif not stop.is_set():
                    queue.append(t)

    def _drain(
        self,
        pool: ProcessPoolExecutor,
        queue: list[Task],
        on_row: RowSink,
        stop: loop.StopSignal,
        event: Any,
    ) -> list[Task]:
        """Runs from ``queue`` until it is empty or the pool breaks; the runs lost if it broke."""
        in_flight: dict[Future, Task] = {}
        while True:
            while queue and not stop.is_set() and len(in_flight) < 2 * self.workers:
                t = queue.pop()
                in_flight[pool.submit(_run_local, t)] = t
            if not in_flight:
                return []
            done, _ = wait(in_flight, timeout=POLL_S, return_when=FIRST_COMPLETED)
            if stop.is_set():
                event.set()
            broken = []
            for future in done:
                t = in_flight.pop(future)
                try:
                    on_row(future.result())
                except BrokenProcessPool:
                    broken.append(t)
            if broken:
                lost = broken + list(in_flight.values())
                log.warning(
                    "a worker process died: the %d runs in flight are tried again", len(lost)
                )
                return lost


class RayEngine:
    """Each run a Ray task: on a local Ray started for the campaign (127.0.0.1, no dashboard),
    or on the cluster at ``address``."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None):
        self.workers = workers or 0
        self.address = address
        self._ray: Any = None

    def start(self) -> None:
        if self.address is not None and self.address != "auto":
            _check_reachable(self.address)
        try:
            import ray
        except ImportError as e:
            raise CampaignError(
                f"--engine ray: ray is not installed ({e}): pip install -e '.[ray]'"
            ) from e
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        options: dict[str, Any] = {
            "logging_level": logging.WARNING,
            "log_to_driver": False,
            "include_dashboard": False,
        }
        try:
            if self.address is None:
                ray.init(num_cpus=self.workers or None, _node_ip_address="127.0.0.1", **options)
            else:
                ray.init(address=self.address, **options)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise CampaignError(f"--address: cannot join Ray at {self.address!r}: {e}") from e
        self._ray = ray
        if not self.workers:
            self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def close(self) -> None:
        if self._ray is not None:
            self._ray.shutdown()
            self._ray = None

    def run(self, tasks: Sequence[Task], on_row: RowSink, stop: loop.StopSignal) -> None:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=ATTEMPTS - 1)(run_task)
        queue = list(reversed(tasks))
        in_flight: dict[Any, Task] = {}
        while True:
            while queue and not stop.is_set() and len(in_flight) < 2 * self.workers:
                t = queue.pop()
                in_flight[remote.remote(t)] = t
            if stop.is_set():
                for ref in in_flight:
                    ray.cancel(ref, force=True)
                return
            if not in_flight:
                return
            done, _ = ray.wait(list(in_flight), num_returns=1, timeout=POLL_S)
            for ref in done:
                t = in_flight.pop(ref)
                try:
                    on_row(ray.get(ref))
                except ray.exceptions.RayError as e:
                    on_row(died_row(t, f"the run's Ray task failed: {type(e).__name__}: {e}"))


def _check_reachable(address: str, timeout_s: float = 3.0) -> None:
    """Raises CampaignError unless ``[ray://]host:port`` accepts a TCP connection."""
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise CampaignError(f"--address: expected HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as e:
        raise CampaignError(f"--address: cannot reach {address!r}: {e}") from e


def make(name: str, workers: int | None, address: str | None) -> Engine:
    if name not in ENGINES:
        raise CampaignError(
            f"--engine: unknown value {name!r} (expected one of {', '.join(ENGINES)})"
        )
    if name == "local":
        if address is not None:
            raise CampaignError(f"--address: only with --engine ray, got {address!r}")
        return LocalEngine(workers)
    return RayEngine(workers, address)
