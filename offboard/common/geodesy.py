"""Geodetic <-> local NED about one origin (flat-earth tangent plane, WGS-84 radii).

Within 10 cm of the exact tangent plane horizontally within 500 m of the origin, the
scale of a formation mission, and about 1 m at 3 km (``tests/unit/test_geodesy.py``
measures it against the ellipsoid through ECEF). Pure functions; the planner uses the same ones to put every
vehicle into the common frame from GLOBAL_POSITION_INT / HOME_POSITION.
"""

from __future__ import annotations

import math

__all__ = ["ned_to_geodetic", "geodetic_to_ned"]

_A = 6378137.0
_E2 = 6.69437999014e-3


def _radii(lat0_deg: float) -> tuple[float, float]:
    s = math.sin(math.radians(lat0_deg))
    d = 1.0 - _E2 * s * s
    r_n = _A * (1.0 - _E2) / d**1.5  # meridian radius of curvature
    r_e = _A / math.sqrt(d)  # prime vertical radius
    return r_n, r_e


def ned_to_geodetic(
    lat0_deg: float, lon0_deg: float, alt0_m: float, north_m: float, east_m: float, down_m: float
) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m AMSL) of a point given in NED metres from the origin."""
    r_n, r_e = _radii(lat0_deg)
    lat = lat0_deg + math.degrees(north_m / r_n)
    lon = lon0_deg + math.degrees(east_m / (r_e * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m - down_m


def geodetic_to_ned(
    lat0_deg: float, lon0_deg: float, alt0_m: float, lat_deg: float, lon_deg: float, alt_m: float
) -> tuple[float, float, float]:
    """Inverse of :func:`ned_to_geodetic`."""
    r_n, r_e = _radii(lat0_deg)
    north = math.radians(lat_deg - lat0_deg) * r_n
    east = math.radians(lon_deg - lon0_deg) * r_e * math.cos(math.radians(lat0_deg))
    return north, east, alt0_m - alt_m
