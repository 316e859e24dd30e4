"""Shared test fixtures."""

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
