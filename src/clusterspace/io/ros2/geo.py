"""WGS-84 fixes (``sensor_msgs/NavSatFix``) to the local ENU frame about a configured origin.

The projection is the exact local tangent plane: geodetic -> ECEF -> ENU rotation at the
origin (``pymap3d.geodetic2enu``, WGS-84 ellipsoid). It has no small-area approximation in
the conversion itself; the *frame* is a plane tangent at the origin, so "up" departs from the
local vertical by about 1 mrad per 6.4 km, which is far below GPS noise over a field.
Altitude is kept but unused by the planar controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["DEFAULT_ORIGIN", "GeoOrigin", "parse_origin"]


@dataclass(frozen=True)
class GeoOrigin:
    """The geodetic origin of the local ENU frame (degrees, degrees, metres above WGS-84)."""

    latitude: float
    longitude: float
    altitude: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.latitude) and -90.0 <= self.latitude <= 90.0):
            raise ValueError(f"origin latitude: expected degrees in [-90, 90], got {self.latitude}")
        if not (math.isfinite(self.longitude) and -180.0 <= self.longitude <= 180.0):
            raise ValueError(
                f"origin longitude: expected degrees in [-180, 180], got {self.longitude}"
            )
        if not math.isfinite(self.altitude):
            raise ValueError(f"origin altitude: expected a finite number, got {self.altitude}")

    def to_enu(self, latitude: float, longitude: float, altitude: float = 0.0):
        """(east, north, up) in metres of a WGS-84 point."""
        import pymap3d

        e, n, u = pymap3d.geodetic2enu(
            latitude, longitude, altitude, self.latitude, self.longitude, self.altitude
        )
        return float(e), float(n), float(u)

    def to_geodetic(self, east: float, north: float, up: float = 0.0):
        """(latitude, longitude, altitude) of a local ENU point."""
        import pymap3d

        lat, lon, alt = pymap3d.enu2geodetic(
            east, north, up, self.latitude, self.longitude, self.altitude
        )
        return float(lat), float(lon), float(alt)


#: The paper's testbed (Santa Clara University): the default origin of the local ENU frame.
DEFAULT_ORIGIN = GeoOrigin(37.3496, -121.9390, 20.0)


def parse_origin(text: str | None) -> GeoOrigin:
    """A :class:`GeoOrigin` from ``"LAT,LON[,ALT]"``; ``None`` gives :data:`DEFAULT_ORIGIN`."""
    if text is None:
        return DEFAULT_ORIGIN
    try:
        parts = [float(c) for c in text.split(",")]
    except ValueError:
        raise ValueError(f"origin: expected LAT,LON[,ALT] in degrees, got {text!r}") from None
    if len(parts) not in (2, 3):
        raise ValueError(f"origin: expected LAT,LON[,ALT], got {text!r}")
    return GeoOrigin(*parts)
