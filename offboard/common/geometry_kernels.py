"""The compiled part of :mod:`offboard.common.geometry`: the signed distance from every
point to every body's surface and its gradient, :func:`~offboard.common.geometry.surface_loop`
compiled.

The function is written once, in :mod:`offboard.common.geometry` (which a mission
reader loads without numba, and where :func:`~offboard.common.geometry.point_clearance_m`
runs it uncompiled); numba caches the compiled form beside that module's source, so an
edit of it is seen. Compiled (or loaded from numba's cache) on import, which takes a few
hundred milliseconds: :mod:`offboard.common.geometry` imports it on the first call, and
whatever flies imports it before its first tick (the fleet's metrics, the simulator's
world), so that no tick pays for it.
"""

from __future__ import annotations

import numba

from offboard.common.geometry import surface_loop

__all__ = ["surface_kernel"]

# (pos (N, 3), centres (1 or N, M, 3), rows (M, 3), clear (N, M), grad (N, M, 3))
surface_kernel = numba.njit(
    "void(f8[:, ::1], f8[:, :, ::1], f8[:, ::1], f8[:, ::1], f8[:, :, ::1])", cache=True,
)(surface_loop)
