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
