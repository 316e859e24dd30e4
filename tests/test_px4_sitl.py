"""The real PX4 (SITL, SIH quadrotor) flies paper-2 through the bridge's offboard handshake.

Two PX4 instances, homes 20 m apart as paper-2's starts, each with its own local frame at its
home. Needs ``../shared/px4-sitl/px4-sitl`` (see its README); skipped elsewhere.
"""

import dataclasses
import time

import numpy as np
import pytest

from bridge import SetpointMode
from controllers.mpc.distributed import DistributedMPC
from mjdmpc import loop, metrics, presets, scenario
from mjdmpc.mavlink.plant import MavlinkPlant
from mjdmpc.mavlink.stream import StreamSettings
from tests.px4_fixtures import (
    PX4_SITL,
    URLS,
    PortsBusy,
    fly_streamed,
    px4_instances,
)

pytestmark = pytest.mark.skipif(
    not PX4_SITL.is_file(),
    reason=f"no PX4 SITL at {PX4_SITL} (the real-PX4 tests need ../shared/px4-sitl)",
)


@pytest.fixture
def px4_pair(tmp_path):
    """Two fresh PX4 instances at paper-2's starts; every instance is stopped at the end."""
    try:
        with px4_instances(tmp_path, scenario.load("paper-2").starts):
            yield
    except PortsBusy as e:
        pytest.skip(str(e))


PX4_D_MARGIN = 0.6
"""The margin the PX4 flights add to D (docs/mavlink.md): PX4 ends a control step a median
0.17-0.19 m from the plan (the MuJoCo loops: 0.06 m), so the safe preset's 0.3 m, sized on the
MuJoCo loops, does not cover two UAVs' errors at once (1.94-1.98 m flown with it)."""


PX4_FOLLOW_M = 3.0
"""How far a streamed PX4 may fall behind its position in the run before the run waits for it
(m), the default of ``--max-lag``: PX4 follows the run 1.1-1.2 s behind (3-4 m), so this holds
the run at the take-off, where the two vehicles' spool-up times differ, and little after it."""

PX4_STREAM_D_MARGIN = 0.8
"""The margin a streamed run adds to D for the PX4s (docs/mavlink.md): open loop, the vehicles'
lags differ by up to 1.9 s at the take-off and by 0.1 s over the flight, more than the closed
loop's errors; with the closed loop's 0.6 m, streamed flights came 1.50 to 2.43 m apart
(benchmarks/px4_streaming.py)."""

PX4_STREAM_ESTIMATE_M = 0.1
"""How far below D the streamed vehicles' closest approach may read (m). It is measured from
PX4's own position estimates, each off by some tenths of a metre, and the streamed flight is open
loop: alone and beside one CPU-bound process it read 2.27-2.54 m (benchmarks/px4_streaming.py
--load 1), and once 1.959 m in CI beside the rest of the suite."""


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


def test_px4_follows_a_streamed_paper_2_run_with_takeover(px4_pair):
    """--mavlink streaming: the MPC flies the kinematic plant, both PX4s follow its positions
    (converted into their own local frames), the run waits for them where they fall behind
    (the take-off), they keep D and land at the end."""
    t_start = time.perf_counter()
    settings = StreamSettings(
        mode=SetpointMode.POSITION_VELOCITY_LOCAL_NED,
        realtime=True,
        follow_m=PX4_FOLLOW_M,
    )
    flight = fly_streamed(settings, PX4_STREAM_D_MARGIN)
    scn, run, summary = flight["scenario"], flight["run"], flight["summary"]
    follow, errors, started = summary["follow"], flight["final_errors"], flight["started"]
    lags = flight["lags"]
    spread = np.abs(lags[:, 0] - lags[:, 1])
    print(
        f"PX4 paper-2 streamed: run {run.outcome.value} {flight['run_s']:.1f} s (held "
        f"{follow['held_s']:.1f} s on {follow['held_steps']} steps), vehicles within 0.5 m "
        f"{flight['arrived_after_s']:.1f} s after it, final errors {np.round(errors, 2)} m, "
        f"min separation {flight['separation']:.3f} m, lag behind the run median "
        f"{np.round(np.nanmedian(lags, axis=0), 2)} s, lag difference median "
        f"{np.nanmedian(spread):.2f} max {np.nanmax(spread):.2f} s, handshakes "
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
    a = run.recorder.arrays()
    assert metrics.min_separation(a["fine_t"], a["fine_positions"]).distance_m >= run.params.D
    assert follow["held_steps"] >= 1  # the take-off: PX4 spools up for seconds
    assert flight["separation"] >= run.params.D - PX4_STREAM_ESTIMATE_M
    assert all(t is not None for t in summary["end"]["landed_s"].values())
