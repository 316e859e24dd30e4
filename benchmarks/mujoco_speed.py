"""Real-time factor of the closed loop on MuJoCo, and where the time goes (prints figures).

Flies a paper case (default: paper-5, distributed MPC, safe preset) or any scenario
(``--scenario swap-100``) on the MuJoCo plant without rendering and splits the wall time into
the MPC (controller steps), the physics (``mj_step1``/``mj_step2``) and the rest of the plant
(velocity loops, allocation, measurements, checks).

    python benchmarks/mujoco_speed.py [--n 5 | --scenario NAME] [--t-max 40]
        [--controller distributed] [--preset safe] [--vehicle NAME_OR_PATH] [--classes]
        [--numpy-loops]

``--classes`` flies the case once per built-in vehicle (and once as a mixed fleet of them, in
turn) and prints the real-time factor of each, so that a heavier model's cost shows: the whole
run, the plant alone (physics, loops, allocation, checks) and the physics alone.
``--numpy-loops`` flies the plant's numpy loops and command (the reference of the compiled ones,
:mod:`mjdmpc.sim.compiled_loops`), as a machine without a C compiler flies them.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import mujoco
import numpy as np

from mjdmpc import runner, scenario
from mjdmpc.runner import ControllerKind, RunRequest
from mjdmpc.sim import compiled_loops, vehicles


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--scenario", default=None, help="a scenario name or file (default paper-N)")
    ap.add_argument("--t-max", type=float, default=40.0, help="simulated seconds at most")
    ap.add_argument("--controller", default="distributed")
    ap.add_argument("--preset", default="safe")
    ap.add_argument("--vehicle", default=None, help="a built-in name or an MJCF (default: quad)")
    ap.add_argument("--classes", action="store_true", help="one row per vehicle class")
    ap.add_argument(
        "--numpy-loops", action="store_true", help="the plant's numpy loops, not the compiled"
    )
    args = ap.parse_args()
    if args.numpy_loops:
        compiled_loops.available = lambda: False  # what the plant asks before it compiles
    if args.classes:
        classes(args)
        return

    closed_loop = [0.0]
    run_closed_loop = runner.loop.run_closed_loop

    def timed_loop(*a, **k):
        t0 = time.perf_counter()
        out = run_closed_loop(*a, **k)
        closed_loop[0] = time.perf_counter() - t0
        return out

    runner.loop.run_closed_loop = timed_loop
    case = scenario.load(args.scenario) if args.scenario else scenario.paper_scenario(args.n)
    req = RunRequest(
        case,
        ControllerKind(args.controller),
        args.preset,
        "mujoco",
        t_max=args.t_max,
        vehicle=args.vehicle,
    )
    with physics_timer() as physics:
        t0 = time.perf_counter()
        run = runner.execute(req, progress=False)
        wall = time.perf_counter() - t0
    runner.loop.run_closed_loop = run_closed_loop
    s = run.summary()
    mpc = float(np.sum(run.recorder.arrays()["step_time_s"]))
    plant = s["plant_summary"]["wall_time_s"]
    sim = s["duration_s"]
    loops = "numpy" if args.numpy_loops else "compiled"
    print(
        f"{case.name} {args.controller} ({args.preset}) on MuJoCo: physics dt "
        f"{s['plant_summary']['physics_dt_s'] * 1e3:g} ms, loops "
        f"{s['plant_summary']['inner_loop_hz']:g} Hz ({loops}), MPC every {run.params.T_c} s"
    )
    print(
        f"simulated {sim:.1f} s in {wall:.2f} s wall: {sim / wall:.1f}x real time "
        f"(set-up included; the closed loop alone {sim / closed_loop[0]:.1f}x, plant alone "
        f"{sim / plant:.0f}x, MPC alone {sim / mpc:.1f}x)"
    )
    print(
        f"split: MPC {mpc / wall:.0%}, physics {physics[0] / wall:.0%}, loops and the rest of "
        f"the plant {(plant - physics[0]) / wall:.0%}, set-up (scene, solvers), recording and "
        f"metrics {(wall - mpc - plant) / wall:.0%}"
    )
    periods = sim * s["plant_summary"]["inner_loop_hz"]
    print(
        f"plant per loop period: {plant / periods * 1e3:.3f} ms, of it the physics "
        f"{physics[0] / periods * 1e3:.3f} ms"
    )
    st = s["step_time_s"]
    flight = "-" if s["flight_time_s"] is None else f"{s['flight_time_s']:.2f} s"
    print(
        f"MPC step: median {st['median'] * 1e3:.1f} ms, mean {st['mean'] * 1e3:.1f} ms, max "
        f"{st['max'] * 1e3:.0f} ms; reached {s['reached']}, flight {flight}, "
        f"min separation {s['min_separation_m']:.3f} m"
    )


@contextlib.contextmanager
def physics_timer():
    """Times MuJoCo's ``mj_step1``/``mj_step2`` while the block runs; yields a one-element list
    holding the seconds spent in them (reset it to start again)."""
    physics = [0.0]
    steps = (mujoco.mj_step1, mujoco.mj_step2)

    def timed(step):
        def run(*a):
            t0 = time.perf_counter()
            step(*a)
            physics[0] += time.perf_counter() - t0

        return run

    mujoco.mj_step1, mujoco.mj_step2 = (timed(s) for s in steps)
    try:
        yield physics
    finally:
        mujoco.mj_step1, mujoco.mj_step2 = steps


def classes(args: argparse.Namespace) -> None:
    """Print one row per vehicle class: real-time factors of the run, plant and physics."""
    names = list(vehicles.BUILTIN)
    fleets = {name: name for name in names}
    fleets["mixed"] = tuple(names[i % len(names)] for i in range(args.n))
    print(f"paper-{args.n} {args.controller} ({args.preset}) on MuJoCo, one row per vehicle class")
    print(
        f"{'vehicle':10} {'act.':>4} {'dt [ms]':>7} {'sim [s]':>7} {'wall [s]':>8} "
        f"{'run':>6} {'plant':>6} {'physics':>7}  flight, separation"
    )
    with physics_timer() as physics:
        for label, fleet in fleets.items():
            physics[0] = 0.0
            req = RunRequest(
                scenario.paper_scenario(args.n),
                ControllerKind(args.controller),
                args.preset,
                "mujoco",
                t_max=40.0,
                vehicle=fleet,
            )
            t0 = time.perf_counter()
            run = runner.execute(req, progress=False)
            wall = time.perf_counter() - t0
            s = run.summary()
            p = s["plant_summary"]
            sim = s["duration_s"]
            acts = sorted({vehicles.tuning_of(e)[0].n_act for e in req.fleet()})
            flight = "-" if s["flight_time_s"] is None else f"{s['flight_time_s']:.2f} s"
            sep = "-" if s["min_separation_m"] is None else f"{s['min_separation_m']:.3f} m"
            print(
                f"{label:10} {'/'.join(map(str, acts)):>4} {p['physics_dt_s'] * 1e3:7.2f} "
                f"{sim:7.1f} {wall:8.2f} {sim / wall:5.1f}x {sim / p['wall_time_s']:5.0f}x "
                f"{sim / physics[0]:6.0f}x  {flight}, {sep}"
                + (f" ({s['error']})" if s["error"] else "")
            )


if __name__ == "__main__":
    main()
