"""Agent processes over Zenoh: speed, latency, the largest realtime team, faults (docs/agents.md).

    python benchmarks/agents.py [--quick]

Prints four tables: per-step wall time with processes against in-process (paper-5, swap-20);
Zenoh message latency on loopback (median, p99); the largest swap-N team that holds
``--clock realtime`` without late rounds or inputs; and the outcome of paper-5 against loss
and delay (lockstep, seed 1). Everything on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import os
import random
import socket
import statistics
import threading
import time

import numpy as np

from mjdmpc import runner, scenario
from mjdmpc.agents import codec, transport
from mjdmpc.agents.faults import FaultSettings
from mjdmpc.agents.proxy import ProcessAgents
from mjdmpc.agents.settings import Clock, TeamSettings


def free_port_block(size: int) -> int:
    """A base port with ``size`` free TCP ports above it on 127.0.0.1, below the ephemeral
    range (where the mesh's own outgoing connections take their ports)."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        base = rng.randrange(20000, 32000 - size)
        socks = []
        try:
            for p in range(base, base + size):
                t = socket.socket()
                socks.append(t)
                t.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise RuntimeError("no free block of ports")


def fly(name: str, t_max: float, **team) -> tuple[dict, dict | None, float]:
    scn = scenario.load(name)
    launcher = None
    if team:
        settings = TeamSettings(name, "safe", port=free_port_block(scn.n + 2), **team)
        launcher = ProcessAgents(settings)
    t0 = time.perf_counter()
    run = runner.execute(runner.RunRequest(scn, t_max=t_max, agents=launcher), progress=False)
    wall = time.perf_counter() - t0
    agents = launcher.controller.summary() if launcher is not None else None
    return run.summary(), agents, wall


def step_times(quick: bool) -> None:
    print("per-step wall time [ms], lockstep (median / mean / max):")
    for name, t_max in (("paper-5", 20.0), ("swap-20", 8.0 if quick else 30.0)):
        for label, team in (("in-process", {}), ("processes", {"clock": Clock.LOCKSTEP})):
            s, _, wall = fly(name, t_max, **team)
            st = s["step_time_s"]
            print(
                f"  {name:8} {label:10} {st['median'] * 1e3:7.1f} / "
                f"{st['mean'] * 1e3:7.1f} / "
                f"{st['max'] * 1e3:7.1f}   {s['steps']} steps, outcome {s['outcome']}, "
                f"flight {_f(s['flight_time_s'])} s, min sep {s['min_separation_m']:.3f} m"
            )


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def latency(count: int) -> None:
    port = free_port_block(3)
    a = transport.open_session(transport.Endpoints((f"tcp/127.0.0.1:{port}",), ()))
    b = transport.open_session(
        transport.Endpoints((f"tcp/127.0.0.1:{port + 1}",), (f"tcp/127.0.0.1:{port}",))
    )
    got = threading.Event()
    seen: list[float] = []

    def on(sample) -> None:
        seen.append(time.perf_counter())
        got.set()

    sub = a.declare_subscriber("mjdmpc/bench/**", on)
    payload = codec.Prediction(0, 0, 0, np.zeros((8, 3)), 0.1, False).to_bytes()
    time.sleep(1.0)
    lat = []
    for i in range(count):
        got.clear()
        t = time.perf_counter()
        b.put(f"mjdmpc/bench/{i}", payload)
        if got.wait(timeout=1.0):
            lat.append(seen[-1] - t)
    del sub
    b.close()
    a.close()
    lat.sort()
    p99 = lat[int(0.99 * (len(lat) - 1))]
    print(
        f"Zenoh loopback, one {len(payload)}-byte prediction, put to callback: median "
        f"{statistics.median(lat) * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us ({len(lat)} of {count})"
    )


def realtime_team(sizes: list[int]) -> None:
    print("realtime (T_c = 0.2 s of wall clock), swap-N for 8 s:")
    best = None
    for n in sizes:
        s, a, wall = fly(f"swap-{n}", 8.0, clock=Clock.REALTIME)
        ok = a["late_rounds"] == 0 and a["late_inputs"] == 0 and s["error"] is None
        print(
            f"  swap-{n:<3} late rounds {a['late_rounds']:5d}, late inputs {a['late_inputs']:4d}, "
            f"messages late {a['messages']['late']:6d} of {a['messages']['sent']:7d}, "
            f"wall {wall:5.1f} s for {s['duration_s']:.1f} s, outcome {s['outcome']}: "
            f"{'holds' if ok else 'does not hold'}" + (f" ({s['error']})" if s["error"] else "")
        )
        if ok:
            best = n
    print(f"  largest team without late rounds: {best}")


def fault_table(losses: list[float], delays_ms: list[float]) -> None:
    print("paper-5, lockstep, seed 1: reached / min separation [m] / flight time [s]")
    print("  loss \\ delay " + "".join(f"{d:>22.0f} ms" for d in delays_ms))
    for loss in losses:
        cells = []
        for d in delays_ms:
            s, _, _ = fly(
                "paper-5",
                40.0,
                faults=FaultSettings(loss=loss, delay_s=d * 1e-3, seed=1),
            )
            ft = _f(s["flight_time_s"])
            yes = "yes" if s["reached"] else "NO"
            cells.append(f"{yes:>4} {s['min_separation_m']:6.3f} {ft:>6}")
        print(f"  {loss * 100:4.0f} %      " + "".join(f"{c:>25}" for c in cells))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer runs (a smoke test)")
    ap.add_argument(
        "--only",
        action="append",
        choices=["steps", "latency", "realtime", "faults"],
        help="only this table (repeatable)",
    )
    args = ap.parse_args()
    parts = args.only or ["steps", "latency", "realtime", "faults"]
    if "steps" in parts:
        step_times(args.quick)
    if "latency" in parts:
        latency(200 if args.quick else 2000)
    if "realtime" in parts:
        realtime_team([2, 3, 5] if args.quick else [2, 3, 4, 5, 8, 10, 15, 20])
    if "faults" not in parts:
        return
    if args.quick:
        fault_table([0.0, 0.2], [0.0, 50.0])
    else:
        fault_table([0.0, 0.1, 0.2, 0.3, 0.5], [0.0, 50.0, 100.0, 200.0])


if __name__ == "__main__":
    main()
