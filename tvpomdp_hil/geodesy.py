"""Latitude/longitude ↔ local metric frame, through pymap3d (a kept library, WGS-84).

The local frame is east-north-up (ENU) about a geodetic origin, in metres; MAVLink's
LOCAL_POSITION_NED is the same frame with x north, y east, z down. Pure functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d


@dataclass(frozen=True)
class GeoOrigin:
    """A geodetic origin: latitude and longitude in degrees, altitude in metres (AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float | None = None) -> tuple[float, float, float]:
        """(east, north, up) in metres of a geodetic point; ``alt_m=None`` means on the origin's altitude."""
        e, n, u = pymap3d.geodetic2enu(
            lat_deg, lon_deg, self.alt_m if alt_m is None else alt_m, self.lat_deg, self.lon_deg, self.alt_m
        )
        return float(e), float(n), float(u)

    def to_geodetic(self, east_m: float, north_m: float, up_m: float = 0.0) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of a point given in the local ENU frame."""
        lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, self.lat_deg, self.lon_deg, self.alt_m)
        return float(lat), float(lon), float(alt)
