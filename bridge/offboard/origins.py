"""Where each vehicle's local frame sits in the run's world frame.

Autopilots give each vehicle its own local frame (PX4 multi-vehicle SITL: the origin at each
vehicle's home), all north-aligned (NED). The run's world is ENU; a vehicle's world position is
``origin_i + ned_to_enu(local_i)``. Origins come, by :class:`OriginSource`:

* ``HOME``: from the geodetic positions of the local origins (GPS_GLOBAL_ORIGIN or HOME_POSITION),
  in the ENU tangent frame at vehicle 0's origin, shifted so that vehicle 0 is at its scenario
  start when the starts are known (else vehicle 0's local frame is the world);
* ``START``: from the scenario's starts: each vehicle is where the scenario starts it at the
  moment of placing, ``origin_i = start_i - local_i``;
* ``LOCAL``: every origin is zero (the local frames are the world: one simulator for all);
* ``AUTO``: HOME when every vehicle gave a geodetic origin, else START when the starts are known,
  else LOCAL.

Explicit origins override all of these. The frames' rotation against each other (meridian
convergence, about 1e-7 rad per metre east) is neglected.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from bridge.errors import OriginError
from bridge.frames import geodetic_to_enu
from bridge.offboard.monitor import GeoPoint

__all__ = ["OriginSource", "Placement", "place_origins"]


class OriginSource(enum.Enum):
    """How the local frames are placed (see the module docstring)."""

    AUTO = "auto"
    HOME = "home"
    START = "start"
    LOCAL = "local"
    EXPLICIT = "explicit"


@dataclass(frozen=True)
class Placement:
    """The vehicles' origins and how they were found."""

    origins: np.ndarray
    """(n, 3) world ENU position of each vehicle's local origin, m."""
    source: OriginSource
    """The rule that gave them (never AUTO)."""

    def to_world(self, local_enu: ArrayLike) -> np.ndarray:
        """(n, 3) local ENU positions -> world ENU, m."""
        return self.origins + np.asarray(local_enu, dtype=float)

    def to_local(self, world_enu: ArrayLike) -> np.ndarray:
        """(n, 3) world ENU positions -> each vehicle's local ENU, m."""
        return np.asarray(world_enu, dtype=float) - self.origins


def _array(name: str, value: ArrayLike, n: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (n, 3) or not np.all(np.isfinite(array)):
        raise OriginError(f"{name} must be finite with shape ({n}, 3), got {array.tolist()}")
    return array


def place_origins(
    source: OriginSource,
    local_enu: ArrayLike,
    geodetic: Sequence[GeoPoint | None],
    *,
    starts: ArrayLike | None = None,
    explicit: ArrayLike | None = None,
) -> Placement:
    """Place the local frames.

    Args:
        source: The rule; EXPLICIT needs ``explicit``.
        local_enu: (n, 3) each vehicle's local position now (ENU axes), m.
        geodetic: Per vehicle, the geodetic position of its local origin, or None.
        starts: (n, 3) the scenario's start positions, world ENU, m; None if unknown.
        explicit: (n, 3) origins given by hand, world ENU, m (overrides ``source``).

    Raises:
        OriginError: What the rule needs is missing (the message says what and for whom).
    """
    local = np.asarray(local_enu, dtype=float)
    n = local.shape[0]
    local = _array("local_enu", local, n)
    if len(geodetic) != n:
        raise OriginError(f"geodetic must have one entry per vehicle ({n}), got {len(geodetic)}")
    if explicit is not None:
        return Placement(_array("explicit origins", explicit, n), OriginSource.EXPLICIT)
    if source is OriginSource.EXPLICIT:
        raise OriginError("origin source explicit needs the origins, got none")
    start = None if starts is None else _array("starts", starts, n)
    if source is OriginSource.AUTO:
        if all(g is not None for g in geodetic):
            source = OriginSource.HOME
        elif start is not None:
            source = OriginSource.START
        else:
            source = OriginSource.LOCAL
    if source is OriginSource.LOCAL:
        return Placement(np.zeros((n, 3)), source)
    if source is OriginSource.START:
        if start is None:
            raise OriginError("origin source start needs the scenario's starts, got none")
        return Placement(start - local, source)
    missing = [i for i, g in enumerate(geodetic) if g is None]
    if missing:
        raise OriginError(
            f"origin source home: vehicles {missing} published neither GPS_GLOBAL_ORIGIN nor "
            "HOME_POSITION"
        )
    points = [g for g in geodetic if g is not None]
    ref = points[0]
    relative = geodetic_to_enu(
        [g.lat_deg for g in points],
        [g.lon_deg for g in points],
        [g.alt_m for g in points],
        (ref.lat_deg, ref.lon_deg, ref.alt_m),
    )
    anchor = np.zeros(3) if start is None else start[0] - local[0]
    return Placement(anchor + relative, source)
