"""Shared test fixtures."""

import gc
import os

import pytest
from pymavlink import mavutil


@pytest.fixture(autouse=True)
def _restore_pymavlink_globals():
    """pymavlink switches its process-wide dialect when it meets MAVLink 2; undo that after
    every test so that tests do not depend on their order."""
    saved = (mavutil.mavlink, mavutil.current_dialect, os.environ.get("MAVLINK20"))
    yield
    mavutil.mavlink, mavutil.current_dialect = saved[:2]
    if saved[2] is None:
        os.environ.pop("MAVLINK20", None)
    else:
        os.environ["MAVLINK20"] = saved[2]


@pytest.fixture
def realtime():
    """For tests that assert real-time behaviour of code running in this process (no SITL
    overruns, no stale setpoint intervals): the objects the suite has made so far are frozen
    out of the garbage collector for the test. By the time these tests run the pytest process
    holds the whole suite's heap, and one full collection of it pauses every thread for
    50-150 ms (measured with gc.callbacks over the suite), longer than the SITL's 0.1 s
    overrun threshold; a SITL or controller process of its own has no such heap. Objects the
    test itself makes are collected as usual."""
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()


# Under pytest-xdist (``-n auto --dist loadgroup``, pyproject.toml) the tests are spread over
# workers, except that a group's tests run on one worker, one after another.
#
# The tests that keep real time over MAVLink (the real PX4 on its fixed ports 14540 + i and
# 14580 + i, MAVSDK, MAVProxy, mjdmpc sitl) form one group, handed out first: they never run
# beside each other, only beside one computing worker (the condition they are written for:
# one other CPU-bound process). The tests that start pools of processes (agents, campaigns)
# form another, handed out last, once the real-time group is likely done.
_REALTIME = (
    "test_px4_sitl.py",
    "test_sitl_mavsdk.py",
    "test_mavproxy.py",
    "test_sitl.py",
    "test_plant_mavlink.py",
    "test_mavlink_stream.py",
    "test_bridge_links.py",
    "test_bridge_handshake.py",
)
_PROCESSES = ("test_agents.py", "test_campaign.py")
# modules whose tests share flights or models cached per process (functools.cache, module
# fixtures): on one worker each, so that the shared work is done once
_SHARED = (
    "test_allocation.py",
    "test_mujoco_plant.py",
    "test_paper.py",
    "test_paper_mujoco.py",
    "test_render.py",
    "test_safety.py",
    "test_vehicle_model.py",
    "test_vehicles.py",
)
_GROUPS = {
    **{m: "realtime" for m in _REALTIME},
    **{m: m.removesuffix(".py") for m in _SHARED},
    **{m: "processes" for m in _PROCESSES},
}


def _hand_out_order(item) -> int:
    name = item.path.name
    if name in _REALTIME:
        return 0
    if name in _SHARED:
        return 1
    return 3 if name in _PROCESSES else 2


def pytest_collection_modifyitems(items):
    """Marks the groups and orders the hand-out: the real-time group first, then the long
    shared-flight groups (a long group started last would leave the other worker idle), the
    single tests, and the process pools last."""
    for item in items:
        group = _GROUPS.get(item.path.name)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=_hand_out_order)  # stable: the order within each part is kept
