"""The service's geodesy (a flat-earth tangent plane with the WGS-84 radii at the
origin) against the exact one (through ECEF, ``tests/reference.py``): the conversion is
its own inverse, and within 500 m of the origin it places a point within 10 cm of the
exact tangent plane horizontally (the flat model takes the radii at sea level and the
origin's latitude: errors of d alt0 / R and d^2 tan(lat) / R), and
vertically within a millimetre once the Earth's curvature, d^2 / 2R, is allowed for (the
autopilots' local frames, like this one, take height as the altitude difference)."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.common.geodesy import geodetic_to_ned, ned_to_geodetic
from tests.reference import geodetic_to_ned as exact_ned


@pytest.mark.parametrize("origin", [(47.397742, 8.545594, 488.0), (-35.363261, 149.16523, 584.0),
                                    (0.0, 0.0, 0.0), (60.0, -150.0, 50.0)])
def test_the_tangent_plane_is_its_own_inverse_and_close_to_the_exact_one(
        origin: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(7)
    for _ in range(500):
        ned = np.r_[rng.uniform(-500.0, 500.0, 2), rng.uniform(-100.0, 10.0)]
        geo = ned_to_geodetic(*origin, *ned)
        assert np.allclose(geodetic_to_ned(*origin, *geo), ned, atol=1e-6)
        exact = np.array(exact_ned(*origin, *geo))
        assert np.hypot(*(exact[:2] - ned[:2])) <= 0.1
        curvature = (ned[0] ** 2 + ned[1] ** 2) / (2.0 * 6.371e6)
        assert abs(exact[2] - ned[2] - curvature) <= 1e-3


def test_the_reference_is_the_textbook_one_on_a_known_point() -> None:
    # one degree of latitude north of the equator, on the ellipsoid: 110574.4 m along the
    # meridian (the WGS-84 meridian arc), and below the tangent plane by the chord's sag
    n, e, d = exact_ned(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    assert e == pytest.approx(0.0, abs=1e-9)
    assert np.hypot(n, d) == pytest.approx(110574.4, rel=1e-3)  # chord ~ arc at 1 degree
    assert d > 0.0
