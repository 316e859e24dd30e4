"""Starting and ending agent processes on this machine.

Each agent runs as ``python -m mjdmpc.agents SCENARIO --id I ...`` (the ``mjdmpc agent``
command), its output in a log file of its own. On Linux a child is killed with its parent
(``PR_SET_PDEATHSIG``), so a plant that dies leaves no agent behind, and a child ignores
SIGINT (a Ctrl-C reaches the whole process group; the plant finishes its step and ends them).
:meth:`AgentProcesses.stop` ends them in order: asked to stop over Zenoh, then SIGTERM, then
SIGKILL.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mjdmpc.agents.settings import TeamSettings

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    # Ctrl-C in the terminal reaches the whole process group: the plant ends its run after
    # the step in progress and then stops the agents, which must not die first.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass  # not Linux: stop() still ends the children


def agent_command(settings: TeamSettings, index: int) -> list[str]:
    """The command line of agent ``index`` (the flags of ``mjdmpc agent``)."""
    f = settings.faults
    cmd = [
        sys.executable,
        "-m",
        "mjdmpc.agents",
        settings.scenario,
        "--id",
        str(index + 1),
        "--preset",
        settings.preset,
        "--solver",
        settings.solver,
        "--run-name",
        settings.run,
        "--clock",
        settings.clock.value,
        "--zenoh-host",
        settings.host,
        "--zenoh-port",
        str(settings.port),
        "--loss",
        repr(f.loss),
        "--delay-ms",
        repr(f.delay_s * 1e3),
        "--jitter-ms",
        repr(f.jitter_s * 1e3),
        "--seed",
        str(f.seed),
        "--startup-timeout",
        repr(settings.startup_timeout_s),
        "--step-timeout",
        repr(settings.step_timeout_s),
        "--plant-timeout",
        repr(settings.plant_timeout_s),
    ]
    if settings.round_s is not None:
        cmd += ["--round-ms", repr(settings.round_s * 1e3)]
    if settings.v_stale is not None:
        cmd += ["--v-stale", repr(settings.v_stale)]
    return cmd


class AgentProcesses:
    """The agent processes of one run.

    Args:
        settings: the team's settings.
        n: the number of agents.
        log_dir: where each agent's output goes (``agent-<i>.log``; default: a new temporary
            folder, kept after the run).
    """

    def __init__(self, settings: TeamSettings, n: int, log_dir: Path | None = None):
        self.settings, self.n = settings, n
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix=f"mjdmpc-{settings.run}-"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[int, subprocess.Popen] = {}
        self.killed: set[int] = set()

    def start(self) -> None:
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        for i in range(self.n):
            with open(self.log_path(i), "wb") as out:
                self.procs[i] = subprocess.Popen(
                    agent_command(self.settings, i),
                    stdin=subprocess.DEVNULL,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    env=env,
                    preexec_fn=_die_with_parent if sys.platform == "linux" else None,
                )
        log.info("started %d agent processes, logs in %s", self.n, self.log_dir)

    def log_path(self, i: int) -> Path:
        return self.log_dir / f"agent-{i}.log"

    def log_tail(self, i: int, lines: int = 5) -> str:
        try:
            text = self.log_path(i).read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(text[-lines:])

    def exited(self) -> dict[int, int]:
        """Agents whose process has ended unasked, with their exit status."""
        out = {}
        for i, p in self.procs.items():
            rc = p.poll()
            if rc is not None and i not in self.killed:
                out[i] = rc
        return out

    def kill(self, i: int) -> None:
        """Kills agent ``i``'s process at once (a dropped agent)."""
        p = self.procs[i]
        self.killed.add(i)
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10.0)

    def stop(self, grace_s: float = 5.0) -> None:
        """Waits up to ``grace_s`` for the processes to end (they were asked to), then sends
        SIGTERM, then SIGKILL; every process has ended when it returns."""
        deadline = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5.0)
