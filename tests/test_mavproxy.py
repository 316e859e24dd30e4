"""MAVProxy between the two processes: `mjdmpc sitl` and the MAVLink plant, routed through a
real MAVProxy, fly as they do connected directly."""

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bridge import EndAction, TakeoverSettings
from controllers.mpc.distributed import DistributedMPC
from mjdmpc import loop, metrics, presets, scenario
from mjdmpc.mavlink.plant import MavlinkPlant, MavlinkPlantSettings

PASS = """
name = "pass"
[[agents]]
start = [0.0, 0.0, 0.0]
goal = [6.0, 0.0, 2.0]
[[agents]]
start = [6.0, 1.0, 0.0]
goal = [0.0, 1.0, 2.0]
"""
"""Two UAVs climbing past each other on lines 1 m apart: both swerve to keep D (the offset
says which way), then arrive moving, so their arrival times do not hinge on a slow creep."""

TAKEOVER = TakeoverSettings(
    stream_first_s=0.1, command_timeout_s=2.0, retry_s=0.2, at_end=EndAction.HOLD
)

NEAR_M = 1.0
"""Distance to the goal at which the flights are timed (m). The vehicles pass their goals by
up to 1.5 m and come back (the MuJoCo quadrotors' velocity loops, at the MPC's speed), and on
the way in they come within 0.3 to 0.6 m of it: whether a flight counts as arrived at 0.5 m
on the first pass or only after the return (3 s later) hinges on centimetres. At 1 m they are
still closing at about 2 m/s."""

NEAR_TOLERANCE_S = 0.3
"""Largest difference of the times to come within ``NEAR_M`` of the goals, routed and direct
(s). The flights run the same controller on the same vehicles and differ only in timing: each
setpoint reaches its vehicle at the next 20 Hz streamer tick and the next 10 ms SITL period,
and a control step late on the shared machine shifts the rest. Pairs of direct flights flown at
the same time differed by up to 0.15 s (the 2-core machine shared with a load of 16); the
bound is twice that, one and a half control steps."""

SEPARATION_TOLERANCE_M = 0.05
"""Largest difference of the closest approaches, routed and direct (m): pairs of direct
flights differed by up to 0.012 m, their closest approaches over runs by 0.026 m (2.057 to
2.083 m); the bound is twice the larger."""


def _mavproxy() -> str:
    """mavproxy.py on PATH, else beside this interpreter (a virtual environment not activated)."""
    found = shutil.which("mavproxy.py")
    if found is None:
        beside = Path(sys.executable).parent / "mavproxy.py"
        found = str(beside) if os.access(beside, os.X_OK) else None
    if found is None:
        pytest.skip("mavproxy.py is not on PATH: pip install MAVProxy (the test extras have it)")
    return found


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sitl(path: Path, *options: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mjdmpc.mavlink.sitl_cli", str(path)]
        + ["--listen", "udpin:127.0.0.1:0", "--duration", "40", *options],
        stdout=subprocess.PIPE,
        text=True,
    )


def _port(proc: subprocess.Popen) -> int:
    """The port the SITL listens on, once it says it is ready."""
    ready = proc.stdout.readline()
    assert "system ids 1..2" in ready, ready
    return int(ready.rsplit(":", 1)[1])


def _stop(proc: subprocess.Popen) -> dict:
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    return json.loads(out[out.index("{") :])


def _fly(scn, url: str, result: dict) -> None:
    preset = presets.get("safe")
    params, limits = scn.apply(preset.params_for("distributed"), preset.limits)
    settings = MavlinkPlantSettings(connect_timeout_s=15.0, takeover=TAKEOVER)
    controller = DistributedMPC(scn.goals, params, limits)
    with MavlinkPlant(url, scn.n, params.T_c, settings, starts=scn.starts) as plant:
        rec, outcome, error = loop.run_closed_loop(controller, plant, scn.goals, t_max=14.0)
        plant.finish()
        summary = plant.summary()
    a = rec.arrays()
    dist = metrics.goal_distances(a["fine_positions"], a["goals"])
    result.update(
        outcome=outcome,
        error=error,
        final=dist[-1],
        flight_s=float(metrics.arrival_times(a["fine_t"], dist, 0.5).max()),
        near_s=float(metrics.arrival_times(a["fine_t"], dist, NEAR_M).max()),
        separation_m=metrics.min_separation(a["fine_t"], a["fine_positions"]).distance_m,
        D=params.D,
        rtt_ms=summary["rtt_median_ms"],
        handshakes=[h["mode_after"] for h in summary["handshakes"]],
        late=(summary["overruns"], max(summary["stale_intervals"].values())),
    )


def test_a_flight_routed_through_mavproxy_finishes_like_the_direct_one(tmp_path, realtime):
    """Two SITLs of the same scene, one reached directly, one through MAVProxy (PX4's
    topology: the SITL sends to MAVProxy's master port, MAVProxy to the plant's), flown at the
    same time so that both see the same load: both arrive and keep D, and their flight times
    and closest approaches agree within what two direct flights differ by."""
    mavproxy = _mavproxy()
    t_start = time.perf_counter()
    (tmp_path / "pass.toml").write_text(PASS)
    scn = scenario.load(tmp_path / "pass.toml")
    master, out = _free_udp_port(), _free_udp_port()
    procs = []
    try:
        direct = _sitl(tmp_path / "pass.toml")  # the three start side by side
        procs.append(direct)
        routed = _sitl(tmp_path / "pass.toml", "--send-to", f"127.0.0.1:{master}")
        procs.append(routed)
        router = subprocess.Popen(
            [mavproxy, f"--master=udpin:127.0.0.1:{master}", f"--out=udpout:127.0.0.1:{out}"]
            + ["--daemon", "--non-interactive", "--no-state"],
            cwd=tmp_path,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        procs.append(router)
        direct_port = _port(direct)
        _port(routed)
        flights = {"direct": {}, "routed": {}}
        threads = [
            threading.Thread(target=_fly, args=(scn, url, flights[name]))
            for name, url in (
                ("direct", f"udpout:127.0.0.1:{direct_port}"),
                ("routed", f"udpin:127.0.0.1:{out}"),
            )
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(60.0)
        vehicles = {"direct": _stop(direct), "routed": _stop(routed)}
        router.terminate()
        router_log, _ = router.communicate(timeout=10)
    finally:
        for proc in procs:
            proc.kill()
            proc.wait(timeout=10)
    for name, flight in flights.items():
        print(
            f"{name}: {flight['outcome'].value}, within {NEAR_M:g} m at {flight['near_s']:.2f} s, "
            f"flight {flight['flight_s']:.2f} s, min "
            f"separation {flight['separation_m']:.3f} m, TIMESYNC round trip "
            f"{flight['rtt_ms']:.2f} ms, final distances {np.round(flight['final'], 3)} m"
        )
    print(f"test {time.perf_counter() - t_start:.1f} s")
    for name, flight in flights.items():
        assert flight["error"] is None and flight["outcome"] is loop.Outcome.SETTLED, name
        assert np.all(flight["final"] <= 0.5) and flight["separation_m"] >= flight["D"], name
        assert flight["handshakes"] == ["OFFBOARD", "OFFBOARD"], name
    # the routed SITL heard MAVProxy itself (system 255, a ground station): the route was real
    assert "255" in vehicles["routed"]["link"]["received"], router_log
    assert "255" not in vehicles["direct"]["link"]["received"]
    direct, routed = flights["direct"], flights["routed"]
    # The comparison holds flights that kept real time, as test_plant_mavlink asks of them:
    # no late control step, at most two intervals without a fresh position, and a SITL that
    # fell behind at most three times. A machine too busy for that spreads flights by seconds,
    # direct or routed alike (docs/mavlink.md); the figures are then reported, not compared.
    timing = {
        name: {"late_steps": f["late"][0], "stale": f["late"][1], "sitl": v["overruns"]}
        for (name, f), v in zip(flights.items(), vehicles.values(), strict=True)
    }
    if any(t["late_steps"] or t["stale"] > 2 or t["sitl"] > 3 for t in timing.values()):
        pytest.xfail(f"the machine did not keep the flights in real time: {timing}")
    assert abs(routed["near_s"] - direct["near_s"]) <= NEAR_TOLERANCE_S, timing
    assert abs(routed["separation_m"] - direct["separation_m"]) <= SEPARATION_TOLERANCE_M, timing
