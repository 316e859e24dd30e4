"""``mjdmpc bench``: per-step compute time of the centralized and distributed MPC, by size.

Two sets: the paper's cases n = 2..5 (printed beside Table II) and ``swap-N`` for growing N
(every path crosses the centre). Each run is a whole closed loop on the kinematic plant, so the
outcome (share of UAVs reaching their goals, minimum separation, flight time) is reported beside
the speed: speed is never bought with safety here. A run stops after ``wall_limit_s`` of wall
time; once a size hits that limit the larger sizes of that controller are not run.

Each run has a process of its own (``BenchSettings.isolate``), so its time and peak memory are
its own: not slowed by the heap an earlier, larger run left behind (the distributed swap-500
ran 1.6x slower after a centralized swap-50 run that had peaked at 6.7 GiB), and a run that
dies or raises is logged, not the end of the benchmark.

With ``BenchSettings.load`` K > 0 every run is made twice in turn, quiet and then beside K
CPU-bound processes (:func:`busy_processes`: plain busy loops, always stopped, on an error or
Ctrl-C too, and each stops by itself should this process die), and the report gives each
loaded row's median step as a ratio to its quiet run's.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import resource
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mjdmpc import plots, runner, scenario
from mjdmpc.experiments import paper
from mjdmpc.runner import ControllerKind, RunRequest

SWAP_SIZES = {"centralized": (2, 5, 10, 20, 50, 100),
              "distributed": (2, 5, 10, 20, 50, 100, 200, 500, 1000)}  # fmt: skip
"""The sizes of swap-N the bench flies, per controller."""
WALL_SCALE_N = 100
"""A swap-N run with N above this gets N / WALL_SCALE_N times the wall limit: at the
distributed step's near-linear growth, the same share of its flight."""
T_MAX_SCALE_N = 500
"""A swap-N run with N above this gets sqrt(N / T_MAX_SCALE_N) times the simulated time limit:
the flight grows with the sphere's radius, which grows as sqrt(N) (swap-500 flies about 34 s,
swap-1000 about 42 s)."""


@dataclass(frozen=True)
class BenchSettings:
    """What ``mjdmpc bench`` runs."""

    preset: str = "safe"
    """Parameter preset."""
    wall_limit_s: float = 60.0
    """Wall time allowed to one run [s]."""
    t_max: float = 40.0
    """Simulated time limit of one run [s]."""
    swap_sizes: tuple[tuple[str, tuple[int, ...]], ...] = tuple(SWAP_SIZES.items())
    """swap-N sizes per controller."""
    isolate: bool = True
    """Each run in a fresh process (its peak RSS its own); False: all in this process (the
    peak RSS is then this process's peak so far)."""
    load: int = 0
    """CPU-bound processes beside a second, loaded run of every case (0: quiet runs only)."""
    paper_sizes: tuple[int, ...] = (2, 3, 4, 5)
    """The paper's cases to run (Table II's sizes)."""

    def __post_init__(self) -> None:
        for name in ("wall_limit_s", "t_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"BenchSettings.{name} must be > 0 and finite, got {value!r}")
        if not isinstance(self.isolate, bool):
            raise ValueError(f"BenchSettings.isolate must be True or False, got {self.isolate!r}")
        if isinstance(self.load, bool) or not isinstance(self.load, int) or self.load < 0:
            raise ValueError(f"BenchSettings.load must be an integer >= 0, got {self.load!r}")

    def limits(self, family: str, n: int) -> tuple[float, float]:
        """(wall limit [s], simulated time limit [s]) of a run of ``family``-``n``: raised for
        large swap-N (WALL_SCALE_N, T_MAX_SCALE_N)."""
        if family != "swap":
            return self.wall_limit_s, self.t_max
        wall = self.wall_limit_s * max(1.0, n / WALL_SCALE_N)
        return wall, self.t_max * max(1.0, math.sqrt(n / T_MAX_SCALE_N))


_BURN = """
import os, sys
parent = int(sys.argv[1])
while os.getppid() == parent:  # ends by itself once its parent is gone
    for _ in range(2_000_000):
        pass
"""
"""A busy loop, run by a bare interpreter (no imports: it starts in milliseconds)."""


@contextlib.contextmanager
def busy_processes(k: int) -> Iterator[list[subprocess.Popen]]:
    """K CPU-bound processes for the block, stopped (terminated, then killed) when it ends,
    however it ends."""
    procs: list[subprocess.Popen] = []
    try:
        for _ in range(k):
            procs.append(subprocess.Popen([sys.executable, "-c", _BURN, str(os.getpid())]))
        time.sleep(0.1 if k else 0.0)  # the loops are up and busy before the run
        yield procs
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def peak_rss_mib() -> float:
    """The peak resident memory of this process [MiB]: Linux's VmHWM, which a fresh process
    starts anew (``ru_maxrss`` survives exec: a spawned child would report at least its
    parent's peak); ``ru_maxrss`` where there is no /proc."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _execute(request: RunRequest, wall_limit_s: float, progress: bool) -> tuple[dict, float]:
    """One run: its summary, and the peak resident memory of the process that ran it [MiB]."""
    run = runner.execute(request, progress=progress, wall_limit_s=wall_limit_s)
    return run.summary(), peak_rss_mib()


class RunDied(RuntimeError):
    """A run ended without a result: its process died (e.g. killed out of memory), or it
    raised (the message says what)."""


def _run_isolated(request: RunRequest, wall_limit_s: float, progress: bool) -> tuple[dict, float]:
    spawn = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited heap
    with ProcessPoolExecutor(1, mp_context=spawn) as pool:
        try:
            return pool.submit(_execute, request, wall_limit_s, progress).result()
        except BrokenProcessPool as e:
            raise RunDied(f"{request.stem}: the run's process died ({e})") from e


def _attempt(execute, request: RunRequest, wall_limit_s: float, progress: bool):
    """(summary, peak RSS) of one run, or RunDied: a run that fails is reported, and the rows
    already measured are kept."""
    try:
        return execute(request, wall_limit_s, progress)
    except RunDied:
        raise
    except Exception as e:  # any failure of one run: logged by the caller, the bench goes on
        raise RunDied(f"{request.stem}: {type(e).__name__}: {e}") from e


def _row(
    run_summary: dict, n: int, family: str, controller: str, rss_mib: float, load: int = 0
) -> dict:
    arrivals = run_summary["arrival_times_s"]
    st = run_summary["step_time_s"]
    return {
        "family": family,
        "n": n,
        "controller": controller,
        "load": load,
        "outcome": run_summary["outcome"],
        "steps": run_summary["steps"],
        "step_time_s": st,
        "agent_time_max_median_s": run_summary["agent_time_max_s"]["median"],
        "agent_solve_median_s": run_summary["agent_solve_median_s"],
        "iterations_mean": run_summary["iterations_mean"],
        "reached_share": sum(a is not None for a in arrivals) / n,
        "min_separation_m": run_summary["min_separation_m"],
        "flight_time_s": run_summary["flight_time_s"],
        "peak_rss_mib": rss_mib,
    }


def _case(execute, req, settings: BenchSettings, family: str, n: int, progress: bool, log):
    """The rows of one case: its quiet run and, with ``settings.load``, its loaded one.
    Raises RunDied where the quiet run fails; a loaded run that fails is logged."""
    wall, _ = settings.limits(family, n)
    rows = []
    for load in (0, settings.load) if settings.load else (0,):
        try:
            with busy_processes(load):
                summary, rss = _attempt(execute, req, wall, progress)
        except RunDied as e:
            if not load:
                raise
            log(f"{e} (beside {load} busy loops); no loaded row for it")
            continue
        rows.append(_row(summary, n, family, req.controller.value, rss, load))
        log(_line(rows[-1]))
    return rows


def run(settings: BenchSettings, progress: bool = True, log=print) -> list[dict]:
    """Runs the benchmark; ``log`` gets a line per finished run."""
    rows = []
    execute = _run_isolated if settings.isolate else _execute
    for n in settings.paper_sizes:
        for kind in paper.CONTROLLERS:
            req = RunRequest(
                scenario.paper_scenario(n), kind, settings.preset, t_max=settings.t_max
            )
            try:
                rows += _case(execute, req, settings, "paper", n, progress, log)
            except RunDied as e:
                log(f"{e}; no row for it")
    for controller, sizes in settings.swap_sizes:
        for n in sizes:
            quiet = [r for r in rows if r["family"] == "swap" and r["load"] == 0]
            if (
                quiet
                and quiet[-1]["controller"] == controller
                and (quiet[-1]["outcome"] == "wall-limit")
            ):
                log(
                    f"swap-{n} {controller}: not run (swap-{quiet[-1]['n']} hit its "
                    f"{settings.limits('swap', quiet[-1]['n'])[0]:g} s limit)"
                )
                break
            req = RunRequest(
                scenario.load(f"swap-{n}"),
                ControllerKind(controller),
                settings.preset,
                t_max=settings.limits("swap", n)[1],
            )
            try:
                rows += _case(execute, req, settings, "swap", n, progress, log)
            except RunDied as e:
                log(f"{e}; larger sizes of swap-N {controller} not run")
                break
    return rows


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.2f}"


def _us(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e6:.1f}"


def _line(r: dict) -> str:
    st = r["step_time_s"]
    load = r.get("load", 0)
    beside = f" beside {load} busy process{'es' if load > 1 else ''}" if load else ""
    return (
        f"{r['family']}-{r['n']} {r['controller']}{beside}: step min/median/mean/max/std "
        f"{'/'.join(_ms(st[k]) for k in ('min', 'median', 'mean', 'max', 'std'))} ms over "
        f"{r['steps']} steps ({r['outcome']}); reached {r['reached_share']:.0%}, "
        f"min separation {r['min_separation_m']:.2f} m, flight "
        f"{'-' if r['flight_time_s'] is None else format(r['flight_time_s'], '.2f')} s"
    )


def growth_exponent(ns: Sequence[int], times: Sequence[float]) -> float | None:
    """Slope of log(time) against log(n) (least squares), None with fewer than 3 sizes."""
    if len(ns) < 3:
        return None
    return float(np.polyfit(np.log(ns), np.log(times), 1)[0])


def _loaded(r: dict, rows: list[dict]) -> str:
    """For a loaded row: its load and its median step over its quiet run's; '' for a quiet row."""
    if not r.get("load"):
        return ""
    quiet = [
        q["step_time_s"]["median"]
        for q in rows
        if not q.get("load")
        and (q["family"], q["n"], q["controller"])
        == (r["family"], r["n"], r["controller"])  # fmt: skip
    ]
    median = r["step_time_s"]["median"]
    ratio = f"{median / quiet[0]:.2f}x quiet" if quiet and quiet[0] and median else "no quiet run"
    return f"  [load {r['load']}: {ratio}]"


def format_report(rows: list[dict]) -> str:
    """Table II beside the paper, the swap-N table, growth exponents (of the quiet runs); each
    loaded row follows its quiet one, with its median step as a ratio to the quiet run's."""
    out = [
        "Table II form, paper cases [ms]: min / median / mean / max / std | paper's "
        "min / mean / max / std"
    ]
    for r in (r for r in rows if r["family"] == "paper"):
        st = r["step_time_s"]
        mine = " / ".join(_ms(st[k]) for k in ("min", "median", "mean", "max", "std"))
        theirs = " / ".join(f"{v * 1e3:.0f}" for v in paper.TABLE_II[r["controller"]][r["n"]])
        out.append(f"  n = {r['n']} {r['controller']:12} {mine} | {theirs}{_loaded(r, rows)}")
    out.append(
        "\nswap-N [ms]: median step | largest agent's median"
        " | agent solve [us] | reached | min sep [m] | flight [s] | peak RSS [MiB]"
    )
    for r in (r for r in rows if r["family"] == "swap"):
        out.append(
            f"  n = {r['n']:4} {r['controller']:12} {_ms(r['step_time_s']['median']):>9} | "
            f"{_ms(r['agent_time_max_median_s']):>8} | {_us(r['agent_solve_median_s']):>6} | "
            f"{r['reached_share']:4.0%} | {r['min_separation_m']:5.2f} | "
            f"{'-' if r['flight_time_s'] is None else format(r['flight_time_s'], '.1f'):>5} | "
            f"{r['peak_rss_mib']:.0f}  ({r['outcome']}){_loaded(r, rows)}"
        )
    for controller in ("centralized", "distributed"):
        sel = [
            r
            for r in rows
            if r["controller"] == controller
            and not r.get("load")
            and r["steps"] >= 10
            and r["step_time_s"]["median"]
        ]
        for family in ("paper", "swap"):
            part = [r for r in sel if r["family"] == family]
            k = growth_exponent([r["n"] for r in part], [r["step_time_s"]["median"] for r in part])
            if k is not None:
                out.append(f"growth exponent, {controller} on {family}: median step ~ n^{k:.2f}")
    return "\n".join(out)


def plot(rows: list[dict], path: Path) -> Path:
    """Mean step time against n for both controllers (the paper's Fig. 19, extended)."""
    series = {}
    for controller in ("centralized", "distributed"):
        part = sorted(
            (r for r in rows if r["controller"] == controller and r["steps"] and not r.get("load")),
            key=lambda r: r["n"],
        )
        ns = sorted({r["n"] for r in part})
        series[f"{controller} (this machine)"] = (
            ns,
            [min(r["step_time_s"]["mean"] for r in part if r["n"] == n) for n in ns],
        )
        series[f"{controller} (paper)"] = (
            (2, 3, 4, 5),
            [paper.TABLE_II[controller][n][1] for n in (2, 3, 4, 5)],
        )
    return plots.compute_time(series, path)
