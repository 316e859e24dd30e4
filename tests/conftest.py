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
# workers, except that a group's tests run on one worker, one after another:
_GROUPS = {
    # the real PX4 SITL's fixed ports (14540 + i, 14580 + i)
    "test_px4_sitl.py": "px4",
    "test_sitl_mavsdk.py": "px4",
}
# modules whose tests share flights or models cached per process (functools.cache, module
# fixtures): on one worker each, so that the shared work is done once
for _module in (
    "test_allocation.py",
    "test_mujoco_plant.py",
    "test_paper.py",
    "test_paper_mujoco.py",
    "test_render.py",
    "test_safety.py",
    "test_vehicle_model.py",
    "test_vehicles.py",
):
    _GROUPS[_module] = _module.removesuffix(".py")


def pytest_collection_modifyitems(items):
    """Marks the groups, and hands them out first: a long group started last would leave the
    other workers idle at the end."""
    for item in items:
        group = _GROUPS.get(item.path.name)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: item.path.name not in _GROUPS)  # stable: order kept within
