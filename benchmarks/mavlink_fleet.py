"""A scenario flown over the wire against the same scenario on the in-process MuJoCo plant.

The over-the-wire flight is ``mjdmpc sitl CASE`` (the PX4 stand-in, a process of its own)
flown by ``mjdmpc run CASE --plant mavlink:`` (this process, through the offboard handshake);
the reference is ``mjdmpc run CASE --plant mujoco``, the same vehicles stepped in lockstep.
Prints both outcomes (flight time, closest approach, arrival), the handshake time of every
vehicle and the time from a setpoint's send to the SITL's reaction: the one-way transport
(half the TIMESYNC round trip) plus the wait for the SITL's next 10 ms period
(``setpoint_latency_ms`` of its counters), both measured, not modelled.

Usage: ``.venv/bin/python benchmarks/mavlink_fleet.py [--case swap-50] [--t-max 90] [--rate-hz 50]``
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import subprocess
import sys
import time

from bridge import EndAction, TakeoverSettings
from mjdmpc import runner, scenario
from mjdmpc.mavlink.plant import MavlinkPlantSettings


def _row(label: str, summary: dict, wall_s: float) -> str:
    flight = summary["flight_time_s"]
    flight_text = "-" if flight is None else f"{flight:.2f} s"
    reached = "all" if summary["reached"] else "NOT all"
    e = summary["prediction_error_m"]
    return (
        f"| {label} | {summary['outcome']} | {reached} | {flight_text} | "
        f"{summary['min_separation_m']:.3f} m | {e['p95']:.3f} / {e['max']:.3f} m | "
        f"{wall_s:.1f} s |"
    )


def _sitl(case: str, seconds: float, rate_hz: float) -> tuple[subprocess.Popen, int, float]:
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "mjdmpc.mavlink.sitl_cli", case, "--listen", "udpin:127.0.0.1:0"]
        + ["--duration", f"{seconds:g}", "--rate-hz", f"{rate_hz:g}"],
        stdout=subprocess.PIPE,
        text=True,
    )
    ready = proc.stdout.readline()
    if "system ids" not in ready:
        proc.kill()
        raise RuntimeError(f"mjdmpc sitl did not start: {ready!r}")
    return proc, int(ready.rsplit(":", 1)[1]), time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", default="swap-50", help="scenario (default: swap-50)")
    parser.add_argument("--t-max", type=float, default=90.0, help="run time limit [s]")
    parser.add_argument(
        "--rate-hz",
        type=float,
        default=50.0,
        help="the SITL's LOCAL_POSITION_NED and ATTITUDE rate per vehicle (default: 50)",
    )
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    scn = scenario.load(args.case)

    t0 = time.perf_counter()
    reference = runner.execute(
        runner.RunRequest(scn, plant="mujoco", t_max=args.t_max), progress=False
    )
    mujoco_wall = time.perf_counter() - t0
    mujoco = reference.summary()

    sitl, port, start_s = _sitl(args.case, args.t_max + 60.0, args.rate_hz)
    try:
        settings = MavlinkPlantSettings(
            connect_timeout_s=30.0, takeover=TakeoverSettings(at_end=EndAction.HOLD)
        )
        request = runner.RunRequest(
            scn, plant=f"mavlink:udpout:127.0.0.1:{port}", t_max=args.t_max, plant_settings=settings
        )
        t0 = time.perf_counter()
        wire_run = runner.execute(request, progress=False)
        wire_wall = time.perf_counter() - t0
        wire = wire_run.summary()
        sitl.terminate()
        out, _ = sitl.communicate(timeout=30)
    finally:
        sitl.kill()
    vehicle = json.loads(out[out.index("{") :])

    plant = wire["plant_summary"]
    handshakes = plant["handshakes"]
    seconds = [h["seconds"] for h in handshakes]
    rtt_ms = plant["rtt_median_ms"]
    wait = vehicle["setpoint_latency_ms"]
    print(
        f"{args.case}: {scn.n} UAVs, distributed MPC, safe preset, telemetry "
        f"{args.rate_hz:g} Hz (2-core shared machine)"
    )
    print(
        "| plant | outcome | arrived | flight | min separation | prediction error p95 / max "
        "| wall |"
    )
    print("|---|---|---|---|---|---|---|")
    print(_row("MuJoCo, in process", mujoco, mujoco_wall))
    print(_row("MuJoCo behind MAVLink (`mjdmpc sitl`, px4)", wire, wire_wall))
    print(f"sitl start (process to first telemetry): {start_s:.1f} s")
    print(
        f"handshake per vehicle (first setpoint to OFFBOARD and armed): median "
        f"{statistics.median(seconds):.2f} s, min {min(seconds):.2f} s, max {max(seconds):.2f} s"
        f" over {len(seconds)} vehicles; commands resent "
        f"{sum(c['attempts'] - 1 for h in handshakes for c in h['commands'])} times"
    )
    if len(seconds) <= 10:
        print(
            "  " + ", ".join(f"system {h['system_id']}: {h['seconds']:.2f} s" for h in handshakes)
        )
    print(
        f"setpoint send -> SITL reaction: transport {rtt_ms / 2:.2f} ms (half the TIMESYNC round "
        f"trip, median) + wait for the next period median {wait['median']:.2f} ms, p99 "
        f"{wait['p99']:.2f} ms, max {wait['max']:.2f} ms ({wait['count']} setpoints)"
    )
    print(
        f"SITL overruns {vehicle['overruns']}, plant overruns {plant['overruns']}, stale "
        f"intervals max {max(plant['stale_intervals'].values())}, step median "
        f"{1e3 * wire['step_time_s']['median']:.1f} ms"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"mujoco": mujoco, "mavlink": wire, "sitl": vehicle}, f, indent=2)


if __name__ == "__main__":
    main()
