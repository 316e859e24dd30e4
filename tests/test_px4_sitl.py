"""The real PX4 (SITL, SIH quadrotor) flies paper-2 through the bridge's offboard handshake.

Two PX4 instances, homes 20 m apart as paper-2's starts, each with its own local frame at its
home. Needs ``../shared/px4-sitl/px4-sitl`` (see its README); skipped elsewhere.
"""

import dataclasses
import math
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from bridge import SetpointMode
from bridge.frames import WGS84_A, WGS84_F
from controllers.mpc.distributed import DistributedMPC
from mjdmpc import loop, metrics, presets, runner, scenario
from mjdmpc.mavlink.plant import MavlinkPlant
from mjdmpc.mavlink.stream import MavlinkStreamObserver, StreamSettings

PX4_SITL = Path(__file__).resolve().parents[1].parent / "shared" / "px4-sitl" / "px4-sitl"
pytestmark = pytest.mark.skipif(
    not PX4_SITL.is_file(),
    reason=f"no PX4 SITL at {PX4_SITL} (the real-PX4 tests need ../shared/px4-sitl)",
)

HOME = (47.397742, 8.545594)  # PX4's default SITL home
INSTANCES = (0, 1)  # systems 1 and 2
URLS = [f"udpin:127.0.0.1:{14540 + i}" for i in INSTANCES]


def _home_of(start_enu):
    """Geodetic home (deg) of a scenario start: east/north offsets from HOME on WGS-84."""
    lat0 = math.radians(HOME[0])
    e2 = WGS84_F * (2.0 - WGS84_F)
    n = WGS84_A / math.sqrt(1.0 - e2 * math.sin(lat0) ** 2)  # prime vertical radius
    m = WGS84_A * (1.0 - e2) / (1.0 - e2 * math.sin(lat0) ** 2) ** 1.5  # meridian radius
    east, north = start_enu[0], start_enu[1]
    return HOME[0] + math.degrees(north / m), HOME[1] + math.degrees(east / (n * math.cos(lat0)))


def _launcher(tmp: Path) -> Path:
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


def _port_free(port):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.fixture
def px4_pair(tmp_path):
    """Two fresh PX4 instances at paper-2's starts; every instance is stopped at the end."""
    busy = [p for i in INSTANCES for p in (14540 + i, 14580 + i) if not _port_free(p)]
    if busy:
        pytest.skip(f"UDP ports {busy} on 127.0.0.1 are in use (another PX4 SITL?)")
    launcher = _launcher(tmp_path)
    env = dict(os.environ, PX4_SITL_WORK=str(tmp_path / "work"))
    starts = scenario.load("paper-2").starts
    started = []

    def stop():
        for i in started:
            pid_file = tmp_path / "work" / str(i) / "px4.pid"
            pid = int(pid_file.read_text()) if pid_file.exists() else None
            subprocess.run([str(launcher), "stop", str(i)], env=env, capture_output=True)
            deadline = time.monotonic() + 5.0
            while pid is not None and time.monotonic() < deadline:
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                time.sleep(0.1)
            else:
                if pid is not None:
                    os.kill(pid, signal.SIGKILL)

    try:
        for i, start in zip(INSTANCES, starts, strict=True):
            lat, lon = _home_of(start)
            done = subprocess.run(
                [str(launcher), "start", str(i), f"{lat:.9f}", f"{lon:.9f}"],
                env=env,
                capture_output=True,
                text=True,
                timeout=60,
            )
            started.append(i)
            assert done.returncode == 0, done.stdout + done.stderr
        yield
    finally:
        stop()


PX4_D_MARGIN = 0.6
"""The margin the PX4 flights add to D (docs/mavlink.md): PX4 ends a control step a median
0.17-0.19 m from the plan (the MuJoCo loops: 0.06 m), so the safe preset's 0.3 m, sized on the
MuJoCo loops, does not cover two UAVs' errors at once (1.94-1.98 m flown with it)."""


def _paper_2():
    scn = scenario.load("paper-2")
    preset = presets.get("safe")
    params, limits = scn.apply(preset.params_for("distributed"), preset.limits)
    return scn, dataclasses.replace(params, D_margin=PX4_D_MARGIN), limits


def _check_handshakes(handshakes):
    assert [h["system_id"] for h in handshakes] == [1, 2]
    for h in handshakes:
        assert (h["autopilot"], h["mode_after"]) == ("px4", "OFFBOARD")
        assert [c["command"] for c in h["commands"]] == [
            "MAV_CMD_DO_SET_MODE(1, 6)",
            "MAV_CMD_COMPONENT_ARM_DISARM(1)",
        ]
        assert all(c["result"] == "MAV_RESULT_ACCEPTED" for c in h["commands"])


def test_px4_flies_paper_2_over_the_plant_through_the_handshake(px4_pair):
    t_start = time.perf_counter()
    scn, params, limits = _paper_2()
    controller = DistributedMPC(scn.goals, params, limits)
    with MavlinkPlant(",".join(URLS), scn.n, params.T_c, starts=scn.starts) as plant:
        rec, outcome, error = loop.run_closed_loop(controller, plant, scn.goals, t_max=35.0)
        flown = time.perf_counter()
        plant.finish()
        summary = plant.summary()
    a = rec.arrays()
    dist = metrics.goal_distances(a["fine_positions"], a["goals"])
    arrival = metrics.arrival_times(a["fine_t"], dist, 0.5)
    separation = metrics.min_separation(a["fine_t"], a["fine_positions"])
    print(
        f"PX4 paper-2 over the plant: {outcome.value}, arrival {np.round(arrival, 2)} s "
        f"(flight {np.nanmax(arrival):.2f} s), min separation {separation.distance_m:.3f} m, "
        f"handshakes {[round(h['seconds'], 2) for h in summary['handshakes']]} s, "
        f"landed after {summary['end']['landed_s']} s, origins {summary['origins_m']}, "
        f"loop {flown - t_start:.1f} s, test {time.perf_counter() - t_start:.1f} s"
    )
    assert error is None and outcome is loop.Outcome.SETTLED, error
    _check_handshakes(summary["handshakes"])
    assert summary["control_lost"] is None
    assert summary["system_ids"] == [1, 2]
    # Each PX4's local frame is at its own home: the second is placed 20 m east of the first.
    # Each home is the estimator's GPS-based position when it set it, off by some tenths of a
    # metre (0.41 m north seen on this machine), in height too; so the offset is held to the
    # same 1 m as the initial positions, which is 5 % of the 20 m it measures.
    assert summary["origin_source"] == "home"
    origins = np.array(summary["origins_m"])
    offset = (origins[1] - origins[0])[:2]
    np.testing.assert_allclose(offset, (scn.starts[1] - scn.starts[0])[:2], atol=1.0)
    np.testing.assert_allclose(a["states"][0, :, :3], scn.starts, atol=1.0)
    assert np.all(dist[-1] <= 0.5) and np.all(np.isfinite(arrival))
    assert summary["end"]["action"] == "land"
    assert all(summary["end"]["accepted"].values())
    assert all(t is not None for t in summary["end"]["landed_s"].values())  # disarmed
    # D on the vehicles themselves, measured from PX4's own position estimates placed by their
    # homes, with the margin PX4's tracking error asks for
    errors = metrics.prediction_errors(a["predictions"], a["states"])
    print(f"prediction error median {np.median(errors):.3f} m, max {errors.max():.3f} m")
    assert separation.distance_m >= params.D


def _min_track_separation(tracks):
    (t0, p0), (t1, p1) = tracks
    grid = np.arange(max(t0[0], t1[0]), min(t0[-1], t1[-1]), 0.02)
    a = np.column_stack([np.interp(grid, t0, p0[:, k]) for k in range(3)])
    b = np.column_stack([np.interp(grid, t1, p1[:, k]) for k in range(3)])
    return float(np.min(np.linalg.norm(a - b, axis=1)))


def test_px4_follows_a_streamed_paper_2_run_with_takeover(px4_pair):
    """--mavlink streaming: the MPC flies the kinematic plant, both PX4s follow its predicted
    positions (converted into their own local frames) and land at the end."""
    t_start = time.perf_counter()
    scn = scenario.load("paper-2")
    settings = StreamSettings(mode=SetpointMode.POSITION_VELOCITY_LOCAL_NED, realtime=True)
    request = runner.RunRequest(scn, plant="kinematic", t_max=30.0)
    with MavlinkStreamObserver(URLS, scn.n, settings) as observer:
        taken = time.perf_counter()
        taken_at = time.monotonic()
        run = runner.execute(request, progress=False, observers=[observer])
        ran = time.perf_counter()
        deadline = time.monotonic() + 15.0  # the vehicles lag the simulation: let them arrive
        while time.monotonic() < deadline:
            ends = np.array([p[-1] for _, p in observer.vehicle_tracks()])
            if np.all(np.linalg.norm(ends - scn.goals, axis=1) <= 0.5):
                break
            time.sleep(0.2)
        arrived = time.perf_counter()
        tracks = observer.vehicle_tracks()
    summary = observer.summary()
    final = np.array([p[-1] for _, p in tracks])
    errors = np.linalg.norm(final - scn.goals, axis=1)
    started = np.array([p[np.searchsorted(t, taken_at)] for t, p in tracks])
    separation = _min_track_separation(tracks)
    print(
        f"PX4 paper-2 streamed: run {run.outcome.value} {ran - taken:.1f} s, vehicles within "
        f"0.5 m {arrived - ran:.1f} s after it, final errors {np.round(errors, 2)} m, min "
        f"separation {separation:.3f} m, handshakes "
        f"{[round(h['seconds'], 2) for h in summary['handshakes']]} s, landed after "
        f"{summary['end']['landed_s']} s, test {time.perf_counter() - t_start:.1f} s"
    )
    assert run.error is None and run.outcome is loop.Outcome.SETTLED
    _check_handshakes(summary["handshakes"])
    assert summary["control_lost"] is None and summary["origin_source"] == "home"
    # Where each PX4 believes it is when the run starts: its estimator's altitude is off by up
    # to a metre or so for its first seconds.
    np.testing.assert_allclose(started[:, :2], scn.starts[:, :2], atol=0.5)
    np.testing.assert_allclose(started[:, 2], scn.starts[:, 2], atol=1.5)
    assert np.all(errors <= 0.5)
    # The MPC keeps D in the run it controls; the PX4s follow it open loop, and PX4's take-off
    # ramp (MPC_TKO_RAMP_T, 3 s) and its own position loop put them off the run's paths by a
    # few tenths of a metre where the paths cross (measured: 1.63 to 1.77 m apart at the
    # closest). Flying them closed loop (--plant mavlink:) keeps D on the vehicles themselves
    # (the test above).
    a = run.recorder.arrays()
    assert metrics.min_separation(a["fine_t"], a["fine_positions"]).distance_m >= run.params.D
    assert separation >= run.params.D - 0.8
    assert all(t is not None for t in summary["end"]["landed_s"].values())
