"""Real PX4 SITL instances for the tests and benchmarks that fly them, and the streamed flight.

Needs ``../shared/px4-sitl/px4-sitl`` (PX4 itself with its simulation-in-hardware quadrotor,
headless, loopback only; see its README). Instance i is system i + 1, receives on UDP 14580 + i
and sends to 14540 + i, and has its own local frame at its home.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from bridge.frames import WGS84_A, WGS84_F
from mjdmpc import runner, scenario
from mjdmpc.mavlink.stream import MavlinkStreamObserver, StreamSettings

PX4_SITL = Path(__file__).resolve().parents[1].parent / "shared" / "px4-sitl" / "px4-sitl"
HOME = (47.397742, 8.545594)  # PX4's default SITL home
INSTANCES = (0, 1)  # systems 1 and 2
URLS = [f"udpin:127.0.0.1:{14540 + i}" for i in INSTANCES]


class PortsBusy(RuntimeError):
    """The UDP ports of an instance are taken (another PX4 SITL?)."""


def home_of(start_enu: Sequence[float]) -> tuple[float, float]:
    """Geodetic home (deg) of a scenario start: east/north offsets from HOME on WGS-84."""
    lat0 = math.radians(HOME[0])
    e2 = WGS84_F * (2.0 - WGS84_F)
    n = WGS84_A / math.sqrt(1.0 - e2 * math.sin(lat0) ** 2)  # prime vertical radius
    m = WGS84_A * (1.0 - e2) / (1.0 - e2 * math.sin(lat0) ** 2) ** 1.5  # meridian radius
    east, north = start_enu[0], start_enu[1]
    return HOME[0] + math.degrees(north / m), HOME[1] + math.degrees(east / (n * math.cos(lat0)))


def launcher(tmp: Path) -> Path:
    """The px4-sitl script, run from a copy whose bin/ holds PX4's command aliases as links.

    PX4's ``px4-<module>`` aliases must be symlinks to ``px4``; where the shared install holds
    them as plain non-executable files (their link target as text), PX4's start script cannot
    run them, so the copy links them. The shared install is never changed.
    """
    shared_bin = PX4_SITL.parent / "bin"
    if os.access(shared_bin / "px4-param", os.X_OK):
        return PX4_SITL
    root = tmp / "px4-root"
    (root / "bin").mkdir(parents=True)
    for entry in shared_bin.iterdir():
        target = root / "bin" / entry.name
        if entry.name == "px4":
            target.symlink_to(entry)
        elif entry.stat().st_size < 64 and entry.read_text().strip() == "px4":
            target.symlink_to("px4")
        else:
            shutil.copy(entry, target)
    (root / "etc").symlink_to(PX4_SITL.parent / "etc")
    shutil.copy(PX4_SITL, root / "px4-sitl")
    return root / "px4-sitl"


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@contextlib.contextmanager
def px4_instances(tmp: Path, starts: np.ndarray) -> Iterator[None]:
    """Fresh PX4 instances 0, 1, ... with homes at ``starts`` (world ENU m, from HOME); every
    instance is stopped at the end.

    Raises:
        PortsBusy: An instance's ports on 127.0.0.1 are in use.
    """
    instances = range(len(starts))
    busy = [p for i in instances for p in (14540 + i, 14580 + i) if not _port_free(p)]
    if busy:
        raise PortsBusy(f"UDP ports {busy} on 127.0.0.1 are in use (another PX4 SITL?)")
    script = launcher(tmp)
    env = dict(os.environ, PX4_SITL_WORK=str(tmp / "work"))
    started = []
    try:
        for i, start in zip(instances, starts, strict=True):
            lat, lon = home_of(start)
            done = subprocess.run(
                [str(script), "start", str(i), f"{lat:.9f}", f"{lon:.9f}"],
                env=env,
                capture_output=True,
                text=True,
                timeout=60,
            )
            started.append(i)
            if done.returncode != 0:
                raise RuntimeError(f"px4-sitl start {i} failed: {done.stdout}{done.stderr}")
        yield
    finally:
        for i in started:
            stop_instance(script, env, i)


def stop_instance(script: Path, env: dict[str, str], instance: int) -> None:
    """``px4-sitl stop``, then wait up to 5 s for the instance's process to end (SIGKILL after)."""
    pid_file = Path(env["PX4_SITL_WORK"]) / str(instance) / "px4.pid"
    pid = int(pid_file.read_text()) if pid_file.exists() else None
    subprocess.run([str(script), "stop", str(instance)], env=env, capture_output=True)
    deadline = time.monotonic() + 5.0
    while pid is not None and time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    if pid is not None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def min_track_separation(tracks) -> float:
    """Closest approach of two vehicles' reported tracks ((times, positions) each), m."""
    (t0, p0), (t1, p1) = tracks
    grid = np.arange(max(t0[0], t1[0]), min(t0[-1], t1[-1]), 0.02)
    a = np.column_stack([np.interp(grid, t0, p0[:, k]) for k in range(3)])
    b = np.column_stack([np.interp(grid, t1, p1[:, k]) for k in range(3)])
    return float(np.min(np.linalg.norm(a - b, axis=1)))


def time_lags(run, step_times: np.ndarray, tracks, window_s: float = 3.0):
    """How far behind the run each vehicle flies, in time: at each reported time w of vehicle i
    while the run went and moved it (faster than 0.5 m/s), the lag t(w) - tau of the run time tau
    in [t(w) - window_s, t(w)] whose run position r_i(tau) is nearest to the vehicle, with the
    run's time t(w) from the wall times its steps went out (linear between them).

    Vehicles that lag alike keep the run's separations, shifted in time; the difference of their
    lags is what moves them off the run's geometry (at paper-2's closest approach the two close
    at about 5 m/s: 0.1 s of difference is about 0.5 m). Returns (times (k,) on a common
    wall-clock grid, lags (k, n) s), NaN where a vehicle was not moving in the run.
    """
    a = run.recorder.arrays()
    fine_t, fine = a["fine_t"], a["fine_positions"]
    speed = np.linalg.norm(np.gradient(fine, fine_t, axis=0), axis=2)  # (k, n)
    start, end = step_times[0, 1], step_times[-1, 1]
    grid = np.arange(start, end, 0.05)
    run_t = np.interp(grid, step_times[:, 1], step_times[:, 0])
    lags = np.full((len(grid), len(tracks)), np.nan)
    for i, (t, p) in enumerate(tracks):
        pos = np.column_stack([np.interp(grid, t, p[:, k]) for k in range(3)])
        for k, (tk, pk) in enumerate(zip(run_t, pos, strict=True)):
            if np.interp(tk, fine_t, speed[:, i]) < 0.5:
                continue
            near = (fine_t <= tk) & (fine_t >= tk - window_s)
            if np.any(near):
                d = np.linalg.norm(fine[near, i] - pk, axis=1)
                lags[k, i] = tk - fine_t[near][np.argmin(d)]
    return grid, lags


def fly_streamed(settings: StreamSettings, d_margin: float, scenario_name: str = "paper-2") -> dict:
    """Stream a kinematic run of the scenario to the PX4 instances (URLS) with ``settings`` and
    D_margin ``d_margin``; waits up to 15 s after the run for the vehicles to come within 0.5 m
    of their goals, then hands them back (lands them by default). Returns what the tests and
    benchmarks look at."""
    scn = scenario.load(scenario_name)
    request = runner.RunRequest(scn, plant="kinematic", t_max=60.0, d_margin=d_margin)
    with MavlinkStreamObserver(URLS[: scn.n], scn.n, settings) as observer:
        taken_at = time.monotonic()
        run = runner.execute(request, progress=False, observers=[observer])
        ran_s = time.monotonic() - taken_at
        deadline = time.monotonic() + 15.0  # the vehicles lag the simulation: let them arrive
        while time.monotonic() < deadline:
            ends = np.array([p[-1] for _, p in observer.vehicle_tracks()])
            if np.all(np.linalg.norm(ends - scn.goals, axis=1) <= 0.5):
                break
            time.sleep(0.2)
        after_s = time.monotonic() - taken_at - ran_s
        tracks = observer.vehicle_tracks()
        step_times = observer.step_times()
    final = np.array([p[-1] for _, p in tracks])
    return {
        "scenario": scn,
        "run": run,
        "run_s": ran_s,
        "arrived_after_s": after_s,
        "summary": observer.summary(),
        "tracks": tracks,
        "started": np.array([p[np.searchsorted(t, taken_at)] for t, p in tracks]),
        "final_errors": np.linalg.norm(final - scn.goals, axis=1),
        "separation": min_track_separation(tracks),
        "lags": time_lags(run, step_times, tracks)[1],
    }
