"""``mjdmpc paper``: the paper's 2- to 5-UAV cases with both controllers and both presets,
printed beside Tables II and III."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mjdmpc import plots, runner, scenario
from mjdmpc.runner import ControllerKind, RunRequest

TABLE_III = {2: (8.8, 8.8), 3: (8.8, 9.0), 4: (9.0, 9.6), 5: (9.2, 9.8)}
"""Flight time [s], (centralized, distributed), Table III."""

TABLE_II = {
    "centralized": {
        2: (0.42, 6.8, 12.42, 3.53),
        3: (0.89, 18.09, 47.6, 15.2),
        4: (1.51, 34.54, 88.76, 23.03),
        5: (2.32, 64.29, 349.12, 54.44),
    },
    "distributed": {
        2: (0.54, 3.47, 9.48, 1.82),
        3: (1.75, 6.25, 16.54, 3.77),
        4: (1.54, 7.9, 21.51, 4.71),
        5: (2.23, 9.7, 35.5, 7.9),
    },
}
"""Computation time per step [s], (min, mean, max, std), Table II (core i5-3210M, 2012)."""

CONTROLLERS = (ControllerKind.CENTRALIZED, ControllerKind.DISTRIBUTED)


def paper_flight_time(n: int, controller: str) -> float:
    return TABLE_III[n][0 if controller == "centralized" else 1]


def run_all(
    preset_names: Sequence[str],
    out_dir: Path,
    plant: str = "kinematic",
    ns: Sequence[int] = (2, 3, 4, 5),
    progress: bool = True,
) -> list[dict]:
    """Runs every case, saves each run and its plots under out_dir; returns the summaries."""
    rows = []
    for preset in preset_names:
        for n in ns:
            for kind in CONTROLLERS:
                req = RunRequest(scenario.paper_scenario(n), kind, preset, plant)
                run = runner.execute(req, progress=progress)
                runner.save_run(run, out_dir, req.stem)
                arrays = run.recorder.arrays()
                title = f"{n} UAVs, {kind.value} MPC ({preset})"
                plots.trajectories(arrays, out_dir / f"{req.stem}-trajectories.png", title)
                plots.distances(arrays, run.params.D, out_dir / f"{req.stem}-distances.png", title)
                row = run.summary()
                row["paper_flight_time_s"] = paper_flight_time(n, kind.value)
                row["paper_step_time_s"] = dict(
                    zip(("min", "mean", "max", "std"), TABLE_II[kind.value][n], strict=True)
                )
                rows.append(row)
    for preset in preset_names:
        sel = [r for r in rows if r["preset"] == preset]
        if not sel:
            continue
        ns_run = sorted({r["n"] for r in sel})
        series = {}
        for kind in CONTROLLERS:
            series[f"{kind.value} (this machine)"] = (
                ns_run,
                [
                    next(
                        r["step_time_s"]["mean"]
                        for r in sel
                        if r["n"] == n and r["controller"] == kind.value
                    )
                    for n in ns_run
                ],
            )
            series[f"{kind.value} (paper)"] = (ns_run, [TABLE_II[kind.value][n][1] for n in ns_run])
        plots.compute_time(
            series,
            out_dir / f"compute-time-{preset}.png",
            f"Mean computation time per step ({preset} preset)",
        )
    return rows


def _f(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def format_tables(rows: list[dict]) -> str:
    """Tables III and II, measured beside the paper's, as text."""
    out = [
        "Table III: flight time [s] (first time every UAV is within r_goal = 0.5 m)",
        f"{'preset':7} {'n':>2} {'controller':12} {'measured':>9} {'paper':>6} {'ratio':>6}"
        f" {'settle':>7} {'overshoot':>9} {'min sep':>8} {'relaxed':>7} {'failures':>8}",
    ]
    for r in rows:
        ft, pft = r["flight_time_s"], r["paper_flight_time_s"]
        out.append(
            f"{r['preset']:7} {r['n']:>2} {r['controller']:12} {_f(ft, '9.2f')} {pft:6.1f} "
            f"{_f(None if ft is None else ft / pft, '6.2f')} {_f(r['settle_time_s'], '7.2f')} "
            f"{_f(r['overshoot_m'], '9.2f')} {_f(r['min_separation_m'], '8.3f')} "
            f"{r['relaxed_steps']:7d} {r['solver_failures']:8d}"
        )
    out += [
        "",
        "Table II: computation time per control step [ms]: this machine "
        "(min / median / mean / max / std) | paper (min / mean / max / std)",
    ]
    for r in rows:
        st = r["step_time_s"]
        mine = " / ".join(
            _f(None if st[k] is None else st[k] * 1e3, ".1f")
            for k in ("min", "median", "mean", "max", "std")
        )
        paper = " / ".join(
            f"{r['paper_step_time_s'][k] * 1e3:.0f}" for k in ("min", "mean", "max", "std")
        )
        it = "" if r["iterations_mean"] is None else f"  iterations {r['iterations_mean']:.2f}"
        out.append(f"{r['preset']:7} {r['n']:>2} {r['controller']:12} {mine} | {paper}{it}")
    return "\n".join(out)
