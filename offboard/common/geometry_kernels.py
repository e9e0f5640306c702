"""The compiled part of :mod:`offboard.common.geometry`: the nearest surface point of
every obstacle from every point.

Compiled (or loaded from numba's cache) on import, which takes a few hundred
milliseconds: :mod:`offboard.common.geometry` imports it on the first call, and
whatever flies imports it before its first tick (the fleet's metrics, the simulator's
world), so that no tick pays for it.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["nearest_kernel"]

Array = NDArray[np.float64]


@numba.njit("void(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, :, ::1], f8[:, ::1])", cache=True)
def nearest_kernel(pos: Array, centres: Array, shape: Array, rel: Array,
                   clear: Array) -> None:  # pragma: no cover - compiled
    """:func:`offboard.common.geometry.nearest_points` for every (point, obstacle);
    ``shape`` rows are (is sphere, radius, top's down coordinate). A cylinder's centre
    down coordinate is ignored: it stands on the ground (down = 0) up to its top."""
    for i in range(pos.shape[0]):
        for j in range(centres.shape[0]):
            r = shape[j, 1]
            if shape[j, 0] > 0.5:  # sphere
                d0 = centres[j, 0] - pos[i, 0]
                d1 = centres[j, 1] - pos[i, 1]
                d2 = centres[j, 2] - pos[i, 2]
                dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                k = r / max(dist, 1e-9)
                rel[i, j, 0] = d0 - k * d0
                rel[i, j, 1] = d1 - k * d1
                rel[i, j, 2] = d2 - k * d2
                clear[i, j] = dist - r
                continue
            d0 = centres[j, 0] - pos[i, 0]
            d1 = centres[j, 1] - pos[i, 1]
            dist_h = math.sqrt(d0 * d0 + d1 * d1)
            k = r / max(dist_h, 1e-9)
            top_d = shape[j, 2]
            above = pos[i, 2] < top_d  # vertical: within the extent (0 >= down >= top) or above
            dz = top_d - pos[i, 2] if above else 0.0
            inside_h = dist_h < r
            if inside_h and above:
                rel[i, j, 0] = 0.0
                rel[i, j, 1] = 0.0
            else:
                rel[i, j, 0] = d0 - k * d0
                rel[i, j, 1] = d1 - k * d1
            rel[i, j, 2] = dz
            clear_h = dist_h - r
            if not above:
                clear[i, j] = clear_h
            elif inside_h:
                clear[i, j] = dz
            else:
                clear[i, j] = math.hypot(max(clear_h, 0.0), dz)
