"""World geometry shared by the planner service and the simulator: terrain, obstacles, no-fly zones.

Pure functions and frozen dataclasses, no I/O. Positions are world NED in metres, times
in seconds of vehicle time since the simulation (or the mission's clock) started.

* An :class:`Obstacle` is physical: a sphere or a vertical cylinder standing on the
  ground, static or moving along a constant velocity or a looped polyline. Touching it
  is a collision.
* A :class:`NoFlyZone` is a rule, not a body: a vertical cylinder of airspace, from the
  ground up to ``height_m``, that vehicles must stay out of. Entering it is a violation.
* :class:`Terrain` is seed 001's ground height function.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Peak",
    "Terrain",
    "Shape",
    "Obstacle",
    "NoFlyZone",
    "ground_down_m",
    "obstacle_centres",
    "nearest_points",
    "capsule_points",
    "point_clearance_m",
    "obstacle_clearance_m",
    "no_fly_clearance_m",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Peak:
    height_m: float
    north_m: float
    east_m: float
    sigma_north_m: float
    sigma_east_m: float


@dataclass(frozen=True)
class Terrain:
    """Seed 001's terrain, height above the origin's ground level (up is positive)::

        z(x, y) = |sin(y + a) + b sin(x) + e cos(y) + f sin(g sqrt(x^2 + y^2))|
                  + sum_n h_n exp(-((x - x_n)/xs_n)^2 - ((y - y_n)/ys_n)^2)

    with x = north / horizontal_scale_m and y = east / horizontal_scale_m; the first
    (sinusoidal) part is multiplied by ``vertical_scale_m``. Peaks are in metres.
    """

    a: float = 0.0
    b: float = 0.0
    e: float = 0.0
    f: float = 0.0
    g: float = 0.0
    horizontal_scale_m: float = 1.0
    vertical_scale_m: float = 1.0
    peaks: tuple[Peak, ...] = ()

    def height_m(self, north_m: Array, east_m: Array) -> Array:
        x = np.asarray(north_m, dtype=float) / self.horizontal_scale_m
        y = np.asarray(east_m, dtype=float) / self.horizontal_scale_m
        base = np.abs(
            np.sin(y + self.a)
            + self.b * np.sin(x)
            + self.e * np.cos(y)
            + self.f * np.sin(self.g * np.sqrt(x * x + y * y))
        )
        h = self.vertical_scale_m * base
        for pk in self.peaks:
            h = h + pk.height_m * np.exp(
                -(((north_m - pk.north_m) / pk.sigma_north_m) ** 2)
                - ((east_m - pk.east_m) / pk.sigma_east_m) ** 2
            )
        return h


def ground_down_m(terrain: Terrain | None, north_m: Array, east_m: Array) -> Array:
    """Down coordinate of the ground under each point (0 on flat ground)."""
    if terrain is None:
        return np.zeros(np.shape(north_m))
    return -terrain.height_m(north_m, east_m)


class Shape(Protocol):
    """What the clearance maths needs of a body: its kind and size (its centre is given
    separately). :class:`Obstacle` and a planner's obstacle estimate both have these."""

    @property
    def kind(self) -> str: ...
    @property
    def radius_m(self) -> float: ...
    @property
    def height_m(self) -> float: ...


@dataclass(frozen=True)
class Obstacle:
    """A sphere or a vertical cylinder, static or moving.

    A cylinder stands on the ground (down = 0) and is ``height_m`` tall (infinite by
    default); its centre's down coordinate is ignored. Motion is either a constant
    ``velocity_ned_m_s`` or a looped polyline ``path_ned_m`` (from ``center_ned_m``
    through each point and back) flown at ``path_speed_m_s``. ``known`` says whether the
    planner is told of it in advance; an unknown obstacle is only sensed.
    """

    obstacle_id: int
    kind: str  # "sphere" | "cylinder"
    center_ned_m: tuple[float, float, float]
    radius_m: float
    height_m: float = float("inf")
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    path_ned_m: tuple[tuple[float, float, float], ...] = ()
    path_speed_m_s: float = 0.0
    known: bool = True

    @property
    def moving(self) -> bool:
        return bool(self.path_ned_m) or any(v != 0.0 for v in self.velocity_ned_m_s)

    @cached_property
    def _motion(self) -> tuple[Array, Array, Array, Array, Array, float]:
        """(centre, velocity, path points, segment lengths, cumulative length, total
        length), computed once: an obstacle is read every tick."""
        pts = np.array((self.center_ned_m,) + self.path_ned_m + (self.center_ned_m,))
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        return (np.array(self.center_ned_m, dtype=float),
                np.array(self.velocity_ned_m_s, dtype=float), pts, seg, cum, float(seg.sum()))

    def _path_segment(self, t_s: float) -> tuple[Array, Array, float] | None:
        """(segment start, unit direction, distance along it) at ``t_s``, or None if still."""
        _, _, pts, seg, cum, total = self._motion
        if total <= 0.0 or self.path_speed_m_s <= 0.0:
            return None
        s = (t_s * self.path_speed_m_s) % total
        i = min(int(np.searchsorted(cum, s, side="right") - 1), len(seg) - 1)
        while seg[i] <= 0.0:  # a repeated point: the next segment with a length
            i = (i + 1) % len(seg)
        return pts[i], (pts[i + 1] - pts[i]) / seg[i], min(max(s - cum[i], 0.0), seg[i])

    def centre_at(self, t_s: float) -> Array:
        """Centre (3,) at time ``t_s``."""
        centre, vel = self._motion[0], self._motion[1]
        if self.path_ned_m:
            at = self._path_segment(t_s)
            if at is None:
                return centre.copy()
            start, unit, along = at
            return start + along * unit
        return centre + t_s * vel

    def velocity_at(self, t_s: float) -> Array:
        """Velocity (3,) at time ``t_s``: the path segment's direction times the path speed."""
        if self.path_ned_m:
            at = self._path_segment(t_s)
            return np.zeros(3) if at is None else at[1] * self.path_speed_m_s
        return self._motion[1].copy()


@dataclass(frozen=True)
class NoFlyZone:
    """A vertical cylinder of airspace from the ground up to ``height_m`` (infinite by
    default), centred on ``center_ne_m`` (north, east). A rule, not a body."""

    zone_id: int
    center_ne_m: tuple[float, float]
    radius_m: float
    height_m: float = float("inf")

    def as_obstacle(self) -> Obstacle:
        """The same volume as a static cylinder (for clearance and avoidance maths)."""
        c = self.center_ne_m
        return Obstacle(self.zone_id, "cylinder", (c[0], c[1], 0.0), self.radius_m,
                        self.height_m)


def point_clearance_m(point: Sequence[float], shape: Shape, centre: Sequence[float]) -> float:
    """Distance from one point to a body's surface (negative inside), in plain Python: the
    same geometry as :func:`nearest_points`, for checks that must not load its compiled
    kernel (reading a mission)."""
    p = [float(x) for x in point]
    c = [float(x) for x in centre]
    r = float(shape.radius_m)
    if shape.kind == "sphere":
        return float(np.sqrt(sum((p[k] - c[k]) ** 2 for k in range(3)))) - r
    horizontal = float(np.hypot(p[0] - c[0], p[1] - c[1])) - r
    top = -float(shape.height_m)  # the top's down coordinate (NED)
    if p[2] >= top:  # level with it: the horizontal distance
        return horizontal
    return float(np.hypot(max(horizontal, 0.0), top - p[2]))  # above it


def obstacle_centres(obstacles: tuple[Obstacle, ...], t_s: float) -> Array:
    """(M, 3) centres at time ``t_s``."""
    if not obstacles:
        return np.zeros((0, 3))
    return np.array([ob.centre_at(t_s) for ob in obstacles])


def nearest_points(pos: Array, obstacles: Sequence[Shape], centres: Array
                   ) -> tuple[Array, Array]:
    """Nearest surface point of each obstacle (centres (M, 3)) to each point of ``pos`` (N, 3).

    Returns (rel (N, M, 3) from the point to the nearest surface point, clearance (N, M)
    in m); a negative clearance means the point is inside.
    """
    m = len(obstacles)
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    rel = np.zeros((pos.shape[0], m, 3))
    clear = np.zeros((pos.shape[0], m))
    if m == 0:
        return rel, clear
    shape = np.empty((m, 3))
    for j, ob in enumerate(obstacles):
        shape[j, 0] = 1.0 if ob.kind == "sphere" else 0.0
        shape[j, 1] = ob.radius_m
        shape[j, 2] = -ob.height_m
    # compiled code, loaded on the first call (the fleet and the simulator load it before
    # they fly): reading a mission needs no compiler
    from offboard.common.geometry_kernels import nearest_kernel

    nearest_kernel(pos, np.ascontiguousarray(centres, dtype=np.float64), shape, rel, clear)
    return rel, clear


def capsule_points(pos: Array, ends_a: Array, ends_b: Array, radius_m: Array,
                   column: NDArray[np.bool_], height_m: Array) -> tuple[Array, Array]:
    """:func:`nearest_points` for capsules: the bodies swept by a sphere (``column``
    False) or a vertical cylinder standing on the ground up to ``height_m`` (True) of
    ``radius_m`` along the segment from ``ends_a`` to ``ends_b`` (each (B, 3); a
    column's segment is level, its down coordinates ignored). Plain numpy: each point's
    nearest point of the segment is the centre, and the clearance is that of the sphere
    or the cylinder there.

    Returns (rel (N, B, 3), clearance (N, B)), as :func:`nearest_points` does.
    """
    p = np.asarray(pos, dtype=float)[:, None, :]  # (N, 1, 3)
    a = np.asarray(ends_a, dtype=float)[None]
    d = np.asarray(ends_b, dtype=float)[None] - a
    col = np.asarray(column, dtype=bool)[None]
    d = np.where(col[..., None], d * np.array([1.0, 1.0, 0.0]), d)
    w = p - a
    w_dot = np.where(col, w[..., 0] * d[..., 0] + w[..., 1] * d[..., 1],
                     np.einsum("nbk,nbk->nb", w, np.broadcast_to(d, w.shape)))
    t = np.clip(w_dot / np.maximum(np.einsum("nbk,nbk->nb", d, d), 1e-18), 0.0, 1.0)
    s = a + t[..., None] * d  # (N, B, 3), the nearest point of the segment
    r = np.asarray(radius_m, dtype=float)[None]
    diff = s - p
    # a sphere swept along the segment
    dist = np.linalg.norm(diff, axis=2)
    k = r / np.maximum(dist, 1e-9)
    rel_s = diff - k[..., None] * diff
    clear_s = dist - r
    # a column swept along it
    dist_h = np.hypot(diff[..., 0], diff[..., 1])
    k_h = r / np.maximum(dist_h, 1e-9)
    top_d = -np.asarray(height_m, dtype=float)[None]
    above = p[..., 2] < top_d
    dz = np.where(above, top_d - p[..., 2], 0.0)
    inside_h = dist_h < r
    flat = inside_h & above
    rel_c = np.stack([np.where(flat, 0.0, diff[..., 0] - k_h * diff[..., 0]),
                      np.where(flat, 0.0, diff[..., 1] - k_h * diff[..., 1]), dz], axis=2)
    clear_h = dist_h - r
    clear_c = np.where(~above, clear_h,
                       np.where(inside_h, dz, np.hypot(np.maximum(clear_h, 0.0), dz)))
    rel = np.where(col[..., None], rel_c, rel_s)
    clear = np.where(col, clear_c, clear_s)
    return np.ascontiguousarray(rel), np.ascontiguousarray(clear)


def obstacle_clearance_m(pos: Array, obstacles: tuple[Obstacle, ...], t_s: float) -> Array:
    """(N, M) distance from each point to each obstacle's surface at time ``t_s``."""
    return nearest_points(pos, obstacles, obstacle_centres(obstacles, t_s))[1]


def no_fly_clearance_m(pos: Array, zones: tuple[NoFlyZone, ...]) -> Array:
    """(N, K) distance from each point to each no-fly zone's boundary (negative inside)."""
    if not zones:
        return np.zeros((np.shape(pos)[0], 0))
    return obstacle_clearance_m(np.asarray(pos, dtype=float),
                                tuple(z.as_obstacle() for z in zones), 0.0)

