"""GeoOrigin.to_enu is pymap3d's geodetic2enu to the last bit, with the origin's ECEF computed once."""

from __future__ import annotations

import numpy as np
import pymap3d

from tvpomdp_hil.geodesy import GeoOrigin


def test_to_enu_equals_pymap3d_geodetic2enu_bit_for_bit() -> None:
    rng = np.random.default_rng(11)
    for lat0, lon0, alt0 in [(-35.363261, 149.165230, 584.0), (40.1, -88.2, 0.0), (69.7, 18.9, 12.5)]:
        origin = GeoOrigin(lat0, lon0, alt0)
        for dlat, dlon, dalt in rng.normal(0.0, [0.01, 0.01, 20.0], size=(200, 3)):
            lat, lon = lat0 + dlat, lon0 + dlon
            want = pymap3d.geodetic2enu(lat, lon, alt0 + dalt, lat0, lon0, alt0)
            assert origin.to_enu(lat, lon, alt0 + dalt) == tuple(float(w) for w in want)
            want0 = pymap3d.geodetic2enu(lat, lon, alt0, lat0, lon0, alt0)
            assert origin.to_enu(lat, lon) == tuple(float(w) for w in want0)


def test_origin_round_trips_and_compares_by_its_coordinates() -> None:
    o = GeoOrigin(40.1, -88.2, 3.0)
    assert o == GeoOrigin(40.1, -88.2, 3.0) and o != GeoOrigin(40.1, -88.2, 4.0)
    lat, lon, alt = o.to_geodetic(*o.to_enu(40.1003, -88.2004, 5.0))
    assert abs(lat - 40.1003) < 1e-9 and abs(lon + 88.2004) < 1e-9 and abs(alt - 5.0) < 1e-6
    assert "ecef" not in repr(o)
