"""Fast exact local-frame ↔ WGS-84 conversion for the hot loop (pure ``math``, no allocations).

Same frame as :class:`tvpomdp_hil.geodesy.GeoOrigin` (pymap3d's ENU about a geodetic origin), but
about 30× faster; a test checks agreement with pymap3d to well under a millimetre. The SITL works in
north/east/down metres, so the API takes and returns (north, east[, down]).
"""

from __future__ import annotations

import math

_A = 6378137.0
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)
_B = _A * (1.0 - _F)
_EP2 = (_A * _A - _B * _B) / (_B * _B)


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = _A / math.sqrt(1.0 - _E2 * sl * sl)
    return (n + alt_m) * cl * math.cos(lon), (n + alt_m) * cl * math.sin(lon), (n * (1.0 - _E2) + alt_m) * sl


def ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Bowring's method with two refinements: sub-micrometre near the surface."""
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    lat = math.atan2(z, p * (1.0 - _E2))
    for _ in range(3):
        sl = math.sin(lat)
        n = _A / math.sqrt(1.0 - _E2 * sl * sl)
        h = p / math.cos(lat) - n if abs(lat) < 1.4 else z / sl - n * (1.0 - _E2)
        lat = math.atan2(z, p * (1.0 - _E2 * n / (n + h)))
    sl = math.sin(lat)
    n = _A / math.sqrt(1.0 - _E2 * sl * sl)
    h = p / math.cos(lat) - n if abs(lat) < 1.4 else z / sl - n * (1.0 - _E2)
    return math.degrees(lat), math.degrees(lon), h


class LocalFrame:
    """A tangent frame (north, east, down metres) about a geodetic origin."""

    __slots__ = ("lat_deg", "lon_deg", "alt_m", "_x0", "_y0", "_z0", "_sla", "_cla", "_slo", "_clo")

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.lat_deg, self.lon_deg, self.alt_m = lat_deg, lon_deg, alt_m
        self._x0, self._y0, self._z0 = geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        la, lo = math.radians(lat_deg), math.radians(lon_deg)
        self._sla, self._cla, self._slo, self._clo = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)

    def to_geodetic(self, north_m: float, east_m: float, down_m: float = 0.0) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of a local point."""
        up = -down_m
        sla, cla, slo, clo = self._sla, self._cla, self._slo, self._clo
        t = cla * up - sla * north_m
        x = self._x0 + clo * t - slo * east_m
        y = self._y0 + slo * t + clo * east_m
        z = self._z0 + sla * up + cla * north_m
        return ecef_to_geodetic(x, y, z)

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float | None = None) -> tuple[float, float, float]:
        """(north, east, down) metres of a geodetic point (``alt_m`` None: the origin's altitude)."""
        x, y, z = geodetic_to_ecef(lat_deg, lon_deg, self.alt_m if alt_m is None else alt_m)
        dx, dy, dz = x - self._x0, y - self._y0, z - self._z0
        sla, cla, slo, clo = self._sla, self._cla, self._slo, self._clo
        east = -slo * dx + clo * dy
        t = clo * dx + slo * dy
        north = -sla * t + cla * dz
        up = cla * t + sla * dz
        return north, east, -up
