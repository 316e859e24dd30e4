"""The geodetic origin of the simulated world and the flat-earth map from ENU to latitude,
longitude and altitude (what GLOBAL_POSITION_INT, HOME_POSITION and GPS_GLOBAL_ORIGIN carry).

Flat earth: a local tangent plane at the origin with the WGS-84 radii of curvature there
(meridian ``M`` for north, prime vertical ``N cos(lat)`` for east). Over the few hundred metres
a scenario spans the error is millimetres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

__all__ = ["PX4_SITL_ORIGIN", "GeodeticOrigin"]

_WGS84_A: Final = 6378137.0
_WGS84_E2: Final = 6.69437999014e-3


@dataclass(frozen=True)
class GeodeticOrigin:
    """Where the world ENU origin lies on the earth."""

    lat_deg: float
    """Latitude (deg), -90..90 (exclusive at the poles)."""

    lon_deg: float
    """Longitude (deg), -180..180."""

    alt_m: float
    """Altitude above mean sea level (m)."""

    def __post_init__(self) -> None:
        checks = (
            ("lat_deg", -90.0, 90.0, False),
            ("lon_deg", -180.0, 180.0, True),
            ("alt_m", -1e4, 1e5, True),
        )
        for name, low, high, closed in checks:
            value = getattr(self, name)
            ok = isinstance(value, int | float) and math.isfinite(value)
            ok = ok and (low <= value <= high if closed else low < value < high)
            if not ok:
                raise ValueError(f"{name} must be a number in {low:g}..{high:g}, got {value!r}")

    @classmethod
    def parse(cls, text: str) -> GeodeticOrigin:
        """``"LAT,LON,ALT"`` (deg, deg, m), e.g. ``"47.397742,8.545594,488"``.

        Raises:
            ValueError: Not three numbers, or a value out of range.
        """
        parts = text.split(",")
        try:
            lat, lon, alt = (float(part) for part in parts)
        except ValueError:
            raise ValueError(f"origin must be LAT,LON,ALT (deg, deg, m), got {text!r}") from None
        return cls(lat, lon, alt)

    def to_global(self, enu: np.ndarray) -> np.ndarray:
        """Latitude (deg), longitude (deg) and altitude (m) of world ENU points.

        Args:
            enu: (..., 3) positions, world ENU (m).

        Returns:
            (..., 3) ``[lat_deg, lon_deg, alt_m]``.
        """
        p = np.asarray(enu, dtype=float)
        lat = math.radians(self.lat_deg)
        w = math.sqrt(1.0 - _WGS84_E2 * math.sin(lat) ** 2)
        meridian = _WGS84_A * (1.0 - _WGS84_E2) / w**3
        prime = _WGS84_A / w
        out = np.empty_like(p)
        out[..., 0] = self.lat_deg + np.degrees(p[..., 1] / meridian)
        out[..., 1] = self.lon_deg + np.degrees(p[..., 0] / (prime * math.cos(lat)))
        out[..., 2] = self.alt_m + p[..., 2]
        return out


PX4_SITL_ORIGIN: Final = GeodeticOrigin(47.397742, 8.545594, 488.0)
"""PX4's default SITL home (Zurich), the default origin."""
