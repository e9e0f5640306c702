"""References for the tests that do not come from the service's code: the WGS-84
tangent plane from the ellipsoid's own definition, and a mission's goal slots from its
file's text and the documented shapes.

:func:`geodetic_to_ned` goes through Earth-centred, Earth-fixed coordinates and rotates
into the origin's local north-east-down frame: exact on the ellipsoid, where the service
(``offboard.common.geodesy``) uses a flat-earth approximation with the WGS-84 radii. The
two agree to millimetres within a kilometre of the origin, so a test that converts with
this one checks the service's conversion as well as using it.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
from numpy.typing import NDArray

__all__ = ["geodetic_to_ned", "goal_slots_ned_m"]

WGS84_A_M = 6378137.0  # semi-major axis
WGS84_F = 1.0 / 298.257223563  # flattening
_E2 = WGS84_F * (2.0 - WGS84_F)


def _ecef(lat_deg: float, lon_deg: float, alt_m: float) -> NDArray[np.float64]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = WGS84_A_M / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
    return np.array([(n + alt_m) * math.cos(lat) * math.cos(lon),
                     (n + alt_m) * math.cos(lat) * math.sin(lon),
                     (n * (1.0 - _E2) + alt_m) * math.sin(lat)])


def geodetic_to_ned(lat0_deg: float, lon0_deg: float, alt0_m: float, lat_deg: float,
                    lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """(north, east, down) m of a point from the origin, in the origin's tangent frame."""
    d = _ecef(lat_deg, lon_deg, alt_m) - _ecef(lat0_deg, lon0_deg, alt0_m)
    lat, lon = math.radians(lat0_deg), math.radians(lon0_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    north = -sl * co * d[0] - sl * so * d[1] + cl * d[2]
    east = -so * d[0] + co * d[1]
    down = -cl * co * d[0] - cl * so * d[1] - sl * d[2]
    return float(north), float(east), float(down)


def goal_slots_ned_m(mission_text: str) -> NDArray[np.float64]:
    """(N, 3): where each vehicle's goal is, from the mission file's text: ``[goal]
    point_ned_m`` plus the vehicle's formation offset (``offsets_ned_m``, or the shapes as
    the mission reference defines them: ``line`` along east ``size_m`` apart, centred;
    ``polygon`` of circumradius ``size_m``, first vertex north), or each vehicle's own
    ``goal_ned_m``."""
    doc = tomllib.loads(mission_text)
    vehicles = doc["vehicles"]
    n = len(vehicles)
    if all("goal_ned_m" in v for v in vehicles):
        return np.array([v["goal_ned_m"] for v in vehicles], dtype=float)
    centre = np.array(doc["goal"]["point_ned_m"], dtype=float)
    form = doc.get("formation", {})
    if "offsets_ned_m" in form:
        offsets = np.array(form["offsets_ned_m"], dtype=float)
    elif form.get("shape") == "line":
        offsets = np.array([[0.0, (i - (n - 1) / 2.0) * form["size_m"], 0.0]
                            for i in range(n)])
    elif form.get("shape") == "polygon":
        a = 2.0 * np.pi * np.arange(n) / n
        offsets = form["size_m"] * np.c_[np.cos(a), np.sin(a), np.zeros(n)]
    else:
        raise ValueError(f"no reference for the formation {form!r}")
    return centre + offsets
