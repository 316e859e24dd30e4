"""What one inner-loop period of ``mjdmpc sitl`` costs for a fleet (prints figures).

``mjdmpc sitl`` keeps real time while a 10 ms period (physics, the velocity loops, the PX4
face's rules and its telemetry) costs less than 10 ms of one core. For each scenario and
telemetry rate this steps the SITL in lockstep (:meth:`SitlVehicles.step`, telemetry sent to a
UDP socket that nobody reads but the kernel) and, beside it, the same MuJoCo vehicles alone; the
cases are interleaved over ``--repeats`` rounds and the medians printed, so that a busy machine
loads them alike. The CPU time per period is what a core of its own would need (on a busy
machine the wall time is longer by the time the process waits for a core).

Usage: ``.venv/bin/python benchmarks/mavlink_sitl_load.py [--cases swap-50,swap-100]
[--rates 50,10] [--periods 100] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import socket
import statistics
import time

import numpy as np

from controllers.vehicle.velocity_loops import LoopRates
from mjdmpc import scenario
from mjdmpc.mavlink.sitl import SitlSettings, SitlVehicles
from mjdmpc.sim.mujoco_plant import MujocoVehicles


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default="swap-50,swap-100")
    parser.add_argument("--rates", default="50,10", help="telemetry rates [Hz]")
    parser.add_argument("--periods", type=int, default=100, help="periods per sample")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rates = [float(r) for r in args.rates.split(",")]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    peer = ("127.0.0.1", sink.getsockname()[1])
    runners = {}
    for case in args.cases.split(","):
        scn = scenario.load(case)
        settings = SitlSettings()
        physics = MujocoVehicles(
            scn.starts,
            scn.attitudes[:, 2],
            LoopRates(dt=settings.dt, f_inner=settings.f_inner, T_c=1.0 / settings.f_inner),
        )
        physics.reset()
        zeros_v, zeros_r = np.zeros((scn.n, 3)), np.zeros(scn.n)
        runners[(case, "physics")] = lambda p=physics, v=zeros_v, r=zeros_r: p.step(v, r)
        for rate in rates:
            sitl = SitlVehicles(
                "udpin:127.0.0.1:0",
                scn.starts,
                scn.attitudes[:, 2],
                SitlSettings(telemetry_hz=rate),
                send_to=(peer,),
            )
            sitl.open()
            runners[(case, f"{rate:g} Hz")] = sitl.step
    samples: dict[tuple[str, str], list[float]] = {key: [] for key in runners}
    cpu: dict[tuple[str, str], list[float]] = {key: [] for key in runners}
    for run in runners.values():  # warm up
        for _ in range(10):
            run()
    for _ in range(args.repeats):
        for key, run in runners.items():
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(args.periods):
                run()
            samples[key].append(1e3 * (time.perf_counter() - t0) / args.periods)
            cpu[key].append(1e3 * (time.process_time() - c0) / args.periods)
            while True:  # empty the sink so that sends never meet a full buffer
                sink.setblocking(False)
                try:
                    sink.recv(65536)
                except BlockingIOError:
                    break
    print(
        "| scenario | what is stepped | wall per 10 ms period | CPU per period "
        "| real time on a free core |"
    )
    print("|---|---|---|---|---|")
    for key, values in samples.items():
        case, what = key
        wall, used = statistics.median(values), statistics.median(cpu[key])
        label = "MuJoCo vehicles alone" if what == "physics" else f"the SITL, telemetry {what}"
        print(f"| {case} | {label} | {wall:.2f} ms | {used:.2f} ms | {10.0 / used:.2f}x |")


if __name__ == "__main__":
    main()
