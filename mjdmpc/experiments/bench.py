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
"""

from __future__ import annotations

import math
import multiprocessing
import resource
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mjdmpc import plots, runner, scenario
from mjdmpc.experiments import paper
from mjdmpc.runner import ControllerKind, RunRequest

SWAP_SIZES = {"centralized": (2, 5, 10, 20, 50, 100),
              "distributed": (2, 5, 10, 20, 50, 100, 200, 500)}  # fmt: skip
"""The issue's sizes of swap-N per controller."""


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

    def __post_init__(self) -> None:
        for name in ("wall_limit_s", "t_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"BenchSettings.{name} must be > 0 and finite, got {value!r}")
        if not isinstance(self.isolate, bool):
            raise ValueError(f"BenchSettings.isolate must be True or False, got {self.isolate!r}")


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


def _attempt(execute, request: RunRequest, settings: BenchSettings, progress: bool):
    """(summary, peak RSS) of one run, or RunDied: a run that fails is reported, and the rows
    already measured are kept."""
    try:
        return execute(request, settings.wall_limit_s, progress)
    except RunDied:
        raise
    except Exception as e:  # any failure of one run: logged by the caller, the bench goes on
        raise RunDied(f"{request.stem}: {type(e).__name__}: {e}") from e


def _row(run_summary: dict, n: int, family: str, controller: str, rss_mib: float) -> dict:
    arrivals = run_summary["arrival_times_s"]
    st = run_summary["step_time_s"]
    return {
        "family": family,
        "n": n,
        "controller": controller,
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


def run(settings: BenchSettings, progress: bool = True, log=print) -> list[dict]:
    """Runs the benchmark; ``log`` gets a line per finished run."""
    rows = []
    execute = _run_isolated if settings.isolate else _execute
    for n in (2, 3, 4, 5):
        for kind in paper.CONTROLLERS:
            req = RunRequest(
                scenario.paper_scenario(n), kind, settings.preset, t_max=settings.t_max
            )
            try:
                summary, rss = _attempt(execute, req, settings, progress)
            except RunDied as e:
                log(f"{e}; no row for it")
                continue
            rows.append(_row(summary, n, "paper", kind.value, rss))
            log(_line(rows[-1]))
    for controller, sizes in settings.swap_sizes:
        for n in sizes:
            if (
                rows
                and rows[-1]["family"] == "swap"
                and rows[-1]["controller"] == controller
                and rows[-1]["outcome"] == "wall-limit"
            ):
                log(
                    f"swap-{n} {controller}: not run (swap-{rows[-1]['n']} hit the "
                    f"{settings.wall_limit_s:g} s limit)"
                )
                break
            req = RunRequest(
                scenario.load(f"swap-{n}"),
                ControllerKind(controller),
                settings.preset,
                t_max=settings.t_max,
            )
            try:
                summary, rss = _attempt(execute, req, settings, progress)
            except RunDied as e:
                log(f"{e}; larger sizes of swap-N {controller} not run")
                break
            rows.append(_row(summary, n, "swap", controller, rss))
            log(_line(rows[-1]))
    return rows


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.2f}"


def _us(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e6:.1f}"


def _line(r: dict) -> str:
    st = r["step_time_s"]
    return (
        f"{r['family']}-{r['n']} {r['controller']}: step min/median/mean/max/std "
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


def format_report(rows: list[dict]) -> str:
    """Table II beside the paper, the swap-N table, growth exponents."""
    out = [
        "Table II form, paper cases [ms]: min / median / mean / max / std | paper's "
        "min / mean / max / std"
    ]
    for r in (r for r in rows if r["family"] == "paper"):
        st = r["step_time_s"]
        mine = " / ".join(_ms(st[k]) for k in ("min", "median", "mean", "max", "std"))
        theirs = " / ".join(f"{v * 1e3:.0f}" for v in paper.TABLE_II[r["controller"]][r["n"]])
        out.append(f"  n = {r['n']} {r['controller']:12} {mine} | {theirs}")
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
            f"{r['peak_rss_mib']:.0f}  ({r['outcome']})"
        )
    for controller in ("centralized", "distributed"):
        sel = [
            r
            for r in rows
            if r["controller"] == controller and r["steps"] >= 10 and r["step_time_s"]["median"]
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
            (r for r in rows if r["controller"] == controller and r["steps"]), key=lambda r: r["n"]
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
