"""MAVLink setpoint latency and streamer capacity over loopback UDP (prints figures).

1. Latency from the MPC's decision (``SetpointStreamer.update``) to the vehicle's receipt of
   a setpoint carrying it, with decisions every T_c = 0.2 s at a random phase against the 20 Hz
   stream: median and 99th percentile. Also the transport alone (``MavLink.send`` to receipt).
2. Capacity: the largest number of UAVs one streamer serves at 20 Hz each (n raised until the
   achieved per-UAV rate at the receiver drops below 19 Hz; MAVLink system ids stop at 255).

The receiver is a separate process (a bare socket and pymavlink's parser, standing in for the
vehicle) that timestamps with CLOCK_MONOTONIC, which both processes share on Linux.

Usage: ``.venv/bin/python benchmarks/mavlink_latency.py [--latency-s 20] [--capacity-s 3]``
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import subprocess
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    MavIdentity,
    MavLink,
    Setpoint,
    SetpointStreamer,
    StreamerSettings,
    encode_setpoint,
)

SETPOINT_ID = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
RATE_HZ = 20.0
T_C = 0.2


def receive(seconds: float, parse: bool) -> None:
    """Receiver process: print the port, collect for ``seconds``, print JSON results."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    print(sock.getsockname()[1], flush=True)
    parser = mavlink2.MAVLink(None)
    first: dict[str, float] = {}  # "sysid:tag" -> first receipt
    counts: dict[int, list[float]] = {}  # sysid -> [count, first, last]
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            continue
        now = time.monotonic()
        if parse:
            for msg in parser.parse_buffer(data) or []:
                if msg.get_msgId() == SETPOINT_ID:
                    first.setdefault(f"{msg.get_srcSystem()}:{int(msg.vx)}", now)
        elif data[:1] == b"\xfd" and int.from_bytes(data[7:10], "little") == SETPOINT_ID:
            entry = counts.setdefault(data[5], [0, now, now])
            entry[0] += 1
            entry[2] = now
    print(json.dumps({"first": first, "counts": counts}), flush=True)


def _receiver(seconds: float, parse: bool) -> tuple[subprocess.Popen, int]:
    args = [sys.executable, __file__, "--receive", str(seconds)] + (["--parse"] if parse else [])
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    return proc, int(proc.stdout.readline())


def _results(proc: subprocess.Popen) -> dict:
    out, _ = proc.communicate(timeout=30)
    return json.loads(out)


def latency(seconds: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Decision-to-receipt latencies (s) of n UAVs' setpoints over ``seconds``."""
    proc, port = _receiver(seconds + 1.0, parse=True)
    identities = [MavIdentity(i + 1) for i in range(n)]
    decided: dict[str, float] = {}
    with MavLink(f"udpout:127.0.0.1:{port}", identities[0]) as link:
        streamer = SetpointStreamer(link, identities, StreamerSettings(rate_hz=RATE_HZ))
        with streamer:
            time.sleep(rng.uniform(0.0, 1.0 / RATE_HZ))
            start = time.monotonic()
            k = 0
            while (now := time.monotonic()) < start + seconds - 0.5:
                for identity in identities:
                    decided[f"{identity.system_id}:{k}"] = time.monotonic()
                    streamer.update(identity.system_id, Setpoint((float(k), 0.0, 0.0), 0.0))
                k += 1
                # T_c plus a random phase, so decisions fall anywhere between stream ticks
                time.sleep(max(0.0, start + k * T_C + rng.uniform(0.0, 0.05) - now))
            time.sleep(0.2)
    first = _results(proc)["first"]
    return np.array([first[key] - t for key, t in decided.items() if key in first])


def transport(count: int) -> np.ndarray:
    """``MavLink.send`` to receipt latencies (s) of ``count`` frames sent at 200 Hz."""
    proc, port = _receiver(count / 200.0 + 1.5, parse=True)
    sent = {}
    with MavLink(f"udpout:127.0.0.1:{port}", MavIdentity(1)) as link:
        time.sleep(0.3)
        for k in range(count):
            msg = encode_setpoint(
                Setpoint((float(k), 0.0, 0.0), 0.0), target_system=1, time_boot_ms=k
            )
            sent[f"1:{k}"] = time.monotonic()
            link.send(msg)
            time.sleep(1.0 / 200.0)
    first = _results(proc)["first"]
    return np.array([first[key] - t for key, t in sent.items() if key in first])


def capacity(seconds: float, n: int) -> tuple[float, float, int]:
    """(lowest, mean) per-UAV setpoint rate at the receiver (Hz) and streamer overruns."""
    proc, port = _receiver(seconds + 1.5, parse=False)
    identities = [MavIdentity(i + 1) for i in range(n)]
    with MavLink(f"udpout:127.0.0.1:{port}", identities[0]) as link:
        streamer = SetpointStreamer(link, identities, StreamerSettings(rate_hz=RATE_HZ))
        for identity in identities:
            streamer.update(identity.system_id, Setpoint((1.0, 0.0, 0.0), 0.0))
        time.sleep(0.3)
        with streamer:
            time.sleep(seconds)
        overruns = streamer.stats().overruns
    counts = _results(proc)["counts"]
    rates = [
        (c - 1) / (last - t0) if c > 1 else 0.0
        for c, t0, last in (counts.get(str(i.system_id), (0, 0.0, 0.0)) for i in identities)
    ]
    return min(rates), float(np.mean(rates)), overruns


def tick_cost(n: int = 255, ticks: int = 20) -> float:
    """Time (s) to encode and send one setpoint, as a streamer tick does for each UAV."""
    proc, port = _receiver(3.0, parse=False)
    identities = [MavIdentity(i + 1) for i in range(n)]
    setpoint = Setpoint((1.0, 0.0, 0.0), 0.0)
    with MavLink(f"udpout:127.0.0.1:{port}", identities[0]) as link:
        t0 = time.perf_counter()
        for k in range(ticks):
            for identity in identities:
                msg = encode_setpoint(setpoint, target_system=identity.system_id, time_boot_ms=k)
                link.send(msg, identity)
        cost = (time.perf_counter() - t0) / (n * ticks)
    _results(proc)
    return cost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency-s", type=float, default=20.0, help="latency run length [s]")
    parser.add_argument("--capacity-s", type=float, default=3.0, help="seconds per capacity n")
    parser.add_argument("--receive", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--parse", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.receive is not None:
        receive(args.receive, args.parse)
        return
    logging.basicConfig(level=logging.ERROR)
    rng = np.random.default_rng(0)

    ms = 1e3
    wire = transport(1000)
    print(
        f"transport (MavLink.send -> receipt), {len(wire)} frames: median "
        f"{np.median(wire) * ms:.3f} ms, p99 {np.percentile(wire, 99) * ms:.3f} ms"
    )
    lat = latency(args.latency_s, 5, rng)
    print(
        f"decision -> receipt at {RATE_HZ:.0f} Hz, 5 UAVs, {len(lat)} decisions: median "
        f"{np.median(lat) * ms:.1f} ms, p99 {np.percentile(lat, 99) * ms:.1f} ms, max "
        f"{lat.max() * ms:.1f} ms"
    )
    best = 0
    for n in (1, 10, 25, 50, 100, 150, 200, 255):
        low, mean, overruns = capacity(args.capacity_s, n)
        print(
            f"n = {n:3d}: per-UAV rate lowest {low:.2f} Hz, mean {mean:.2f} Hz, overruns {overruns}"
        )
        if low < 19.0:
            break
        best = n
    limit = " (every MAVLink system id)" if best == 255 else ""
    print(f"largest n served at >= 19 Hz each by one streamer: {best}{limit}")
    cost = tick_cost()
    print(
        f"encode + send per setpoint: {cost * 1e6:.1f} us, so a {1e3 / RATE_HZ:.0f} ms tick "
        f"has room for ~{int(1.0 / (RATE_HZ * cost))} UAVs (beyond the 255 system ids)"
    )


if __name__ == "__main__":
    main()
