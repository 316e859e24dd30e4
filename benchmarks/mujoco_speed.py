"""Real-time factor of the closed loop on MuJoCo, and where the time goes (prints figures).

Flies a paper case (default: paper-5, distributed MPC, safe preset) on the MuJoCo plant without
rendering and splits the wall time into the MPC (controller steps), the physics (``mj_step``)
and the rest of the plant (velocity loops, allocation, measurements, checks).

    python benchmarks/mujoco_speed.py [--n 5] [--controller distributed] [--preset safe]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from mjdmpc import runner, scenario
from mjdmpc.runner import ControllerKind, RunRequest


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--controller", default="distributed")
    ap.add_argument("--preset", default="safe")
    args = ap.parse_args()

    physics = [0.0]
    mj_step = mujoco.mj_step

    def timed_step(*a):
        t0 = time.perf_counter()
        mj_step(*a)
        physics[0] += time.perf_counter() - t0

    mujoco.mj_step = timed_step
    closed_loop = [0.0]
    run_closed_loop = runner.loop.run_closed_loop

    def timed_loop(*a, **k):
        t0 = time.perf_counter()
        out = run_closed_loop(*a, **k)
        closed_loop[0] = time.perf_counter() - t0
        return out

    runner.loop.run_closed_loop = timed_loop
    req = RunRequest(
        scenario.paper_scenario(args.n),
        ControllerKind(args.controller),
        args.preset,
        "mujoco",
        t_max=40.0,
    )
    t0 = time.perf_counter()
    run = runner.execute(req, progress=False)
    wall = time.perf_counter() - t0
    mujoco.mj_step = mj_step
    runner.loop.run_closed_loop = run_closed_loop
    s = run.summary()
    mpc = float(np.sum(run.recorder.arrays()["step_time_s"]))
    plant = s["plant_summary"]["wall_time_s"]
    sim = s["duration_s"]
    print(
        f"paper-{args.n} {args.controller} ({args.preset}) on MuJoCo: physics dt "
        f"{s['plant_summary']['physics_dt_s'] * 1e3:g} ms, loops "
        f"{s['plant_summary']['inner_loop_hz']:g} Hz, MPC every {run.params.T_c} s"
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
    st = s["step_time_s"]
    print(
        f"MPC step: median {st['median'] * 1e3:.1f} ms, mean {st['mean'] * 1e3:.1f} ms, max "
        f"{st['max'] * 1e3:.0f} ms; reached {s['reached']}, flight {s['flight_time_s']:.2f} s, "
        f"min separation {s['min_separation_m']:.3f} m"
    )


if __name__ == "__main__":
    main()
