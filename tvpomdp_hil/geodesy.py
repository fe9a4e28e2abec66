"""Latitude/longitude ↔ local metric frame, through pymap3d (a kept library, WGS-84).

The local frame is east-north-up (ENU) about a geodetic origin, in metres; MAVLink's
LOCAL_POSITION_NED is the same frame with x north, y east, z down. Pure functions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pymap3d
from pymap3d.ecef import geodetic2ecef, uvw2enu
from pymap3d.ellipsoid import Ellipsoid

_WGS84 = Ellipsoid.from_name("wgs84")  # what pymap3d builds per call when given no ellipsoid


@dataclass(frozen=True)
class GeoOrigin:
    """A geodetic origin: latitude and longitude in degrees, altitude in metres (AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0
    _ecef: tuple[float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # the origin's ECEF point, which pymap3d.geodetic2enu recomputes on every call
        object.__setattr__(self, "_ecef", geodetic2ecef(self.lat_deg, self.lon_deg, self.alt_m, _WGS84))

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float | None = None) -> tuple[float, float, float]:
        """(east, north, up) in metres of a geodetic point; ``alt_m=None`` means on the origin's altitude.

        pymap3d's own ``geodetic2enu`` steps (point to ECEF, minus the origin's ECEF, rotated into
        ENU) with the origin's ECEF computed once: the same floating-point operations, so the same
        result to the last bit (``tests/test_geodesy.py``), for half the work per fix.
        """
        x, y, z = geodetic2ecef(lat_deg, lon_deg, self.alt_m if alt_m is None else alt_m, _WGS84)
        x0, y0, z0 = self._ecef
        e, n, u = uvw2enu(x - x0, y - y0, z - z0, self.lat_deg, self.lon_deg)
        return float(e), float(n), float(u)

    def to_geodetic(self, east_m: float, north_m: float, up_m: float = 0.0) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of a point given in the local ENU frame."""
        lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, self.lat_deg, self.lon_deg, self.alt_m)
        return float(lat), float(lon), float(alt)
