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

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Peak",
    "Terrain",
    "Shape",
    "PlacedShape",
    "Obstacle",
    "NoFlyZone",
    "ground_down_m",
    "obstacle_centres",
    "shape_rows",
    "surface_loop",
    "signed_distance_rows",
    "signed_distance",
    "surface_distance",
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


class PlacedShape(Shape, Protocol):
    """A body with its centre: an :class:`Obstacle` (its centre at time 0) or a planner's
    obstacle estimate (its centre now)."""

    @property
    def center_ned_m(self) -> ArrayLike: ...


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


_LAST_CENTRES: tuple[tuple[Obstacle, ...], float, Array] | None = None


def obstacle_centres(obstacles: tuple[Obstacle, ...], t_s: float) -> Array:
    """(M, 3) centres at time ``t_s`` (a new array). The last call's are kept: a lockstep
    step asks for the same world's centres at one instant several times (the simulator's
    contacts, its sensors, the truth log)."""
    global _LAST_CENTRES
    if not obstacles:
        return np.zeros((0, 3))
    last = _LAST_CENTRES
    if last is not None and last[0] is obstacles and last[1] == t_s:
        return last[2].copy()
    c = np.array([ob.centre_at(t_s) for ob in obstacles])
    _LAST_CENTRES = (obstacles, t_s, c)
    return c.copy()


_UP_NED = (0.0, 0.0, -1.0)  # the gradient at a sphere's centre and over a cylinder's top
_SINGULAR_M = 1e-12  # nearer than this to a centre or an axis, the direction is fixed


def shape_rows(bodies: Sequence[Shape]) -> Array:
    """(M, 3) rows the distance maths reads, one per body: (1 for a sphere and 0 for a
    cylinder, radius m, the top's down coordinate m: ``-height_m``, -inf for an infinite
    cylinder; unused for a sphere). Raises ValueError for another kind."""
    for ob in bodies:
        if ob.kind != "sphere" and ob.kind != "cylinder":
            raise ValueError(f"unknown obstacle kind {ob.kind!r}")
    return np.array([(1.0 if ob.kind == "sphere" else 0.0, ob.radius_m, -ob.height_m)
                     for ob in bodies], dtype=np.float64).reshape(-1, 3)


def surface_loop(pos: Array, centres: Array, rows: Array, clear: Array,
                 grad: Array) -> None:
    """The signed distance from each point to each body's surface and its outward unit
    gradient, the one computation of it: ``clear[i, j]`` (m) and ``grad[i, j]`` for the
    points ``pos`` (N, 3) and the bodies ``rows`` (M, 3, :func:`shape_rows`) centred at
    ``centres`` (1, M, 3), or (N, M, 3) for a centre per point and body.

    * Sphere: ``D = |p - c| - r``, ``grad = (p - c) / |p - c|``.
    * Vertical cylinder standing on the ground (down = 0; the centre's down coordinate
      is ignored) up to its top, the down coordinate ``top = -height_m``: level with it
      or below (``down >= top``) ``D = |p - c|_h - r`` with the horizontal gradient
      ``u_h = (p - c)_h / |p - c|_h``; above it, ``dz = top - down > 0``, over the top
      disc (``|p - c|_h <= r``) ``D = dz`` with the gradient straight up, beyond it the
      distance to the rim, ``D = hypot(|p - c|_h - r, dz)``, ``grad = ((|p - c|_h - r)
      u_h, -dz) / D``.
    * Negative D is inside. Within 1e-12 m of a sphere's centre the gradient is straight
      up (NED (0, 0, -1)), and of a cylinder's axis ``u_h`` is north.

    Written in the part of Python that numba compiles: :mod:`geometry_kernels` compiles
    this function (:func:`signed_distance_rows` calls that), and :func:`point_clearance_m`
    runs it as it is, where no compiler may load.
    """
    per_point = centres.shape[0] != 1
    for i in range(pos.shape[0]):
        k = i if per_point else 0
        px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
        for j in range(rows.shape[0]):
            r = rows[j, 1]
            dx = px - centres[k, j, 0]
            dy = py - centres[k, j, 1]
            if rows[j, 0] > 0.5:  # sphere: D = |p - c| - r, grad = (p - c) / |p - c|
                dz = pz - centres[k, j, 2]
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                clear[i, j] = dist - r
                if dist > _SINGULAR_M:
                    grad[i, j, 0] = dx / dist
                    grad[i, j, 1] = dy / dist
                    grad[i, j, 2] = dz / dist
                else:
                    grad[i, j, 0], grad[i, j, 1], grad[i, j, 2] = _UP_NED
                continue
            dist_h = math.sqrt(dx * dx + dy * dy)
            if dist_h > _SINGULAR_M:
                ux, uy = dx / dist_h, dy / dist_h
            else:
                ux, uy = 1.0, 0.0
            clear_h = dist_h - r
            top = rows[j, 2]
            if not pz < top:  # level with the side: D = |p - c|_h - r, grad = u_h
                clear[i, j] = clear_h
                grad[i, j, 0], grad[i, j, 1], grad[i, j, 2] = ux, uy, 0.0
                continue
            dz = top - pz  # > 0: the height above the top
            if clear_h <= 0.0:  # over the top disc: D = dz, grad up
                clear[i, j] = dz
                grad[i, j, 0], grad[i, j, 1], grad[i, j, 2] = _UP_NED
            else:  # beyond the rim: D = hypot(clear_h, dz), grad = (clear_h u_h, -dz) / D
                dist = math.hypot(clear_h, dz)
                clear[i, j] = dist
                grad[i, j, 0] = ux * (clear_h / dist)
                grad[i, j, 1] = uy * (clear_h / dist)
                grad[i, j, 2] = -dz / dist


def signed_distance_rows(pos_ned_m: Array, centres_ned_m: Array, rows: Array
                         ) -> tuple[Array, Array]:
    """:func:`surface_loop`, compiled, for the points ``pos_ned_m`` (N, 3) and the bodies
    ``rows`` (M, 3) at ``centres_ned_m`` (M, 3), or (N, M, 3) for a centre per point.

    Returns (D (N, M) m, grad (N, M, 3) unit): the signed surface distance, negative
    inside, and its gradient ``dD/dp``, pointing out of the body.
    """
    pos = np.ascontiguousarray(pos_ned_m, dtype=np.float64)
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    centres = np.ascontiguousarray(centres_ned_m, dtype=np.float64)
    if centres.ndim == 2:
        centres = centres[None]
    n, m = pos.shape[0], rows.shape[0]
    if (pos.shape[1:] != (3,) or rows.shape[1:] != (3,)
            or centres.shape[0] not in (1, n) or centres.shape[1:] != (m, 3)):
        raise ValueError(f"points {pos.shape}, centres {centres.shape} and rows "
                         f"{rows.shape} do not match")  # the compiled loop does not check
    clear = np.empty((n, m))
    grad = np.empty((n, m, 3))
    if clear.size == 0:
        return clear, grad
    # compiled code, loaded on the first call (the fleet and the simulator load it before
    # they fly): reading a mission needs no compiler
    from offboard.common.geometry_kernels import surface_kernel

    surface_kernel(pos, centres, rows, clear, grad)
    return clear, grad


def signed_distance(pos_ned_m: Array, bodies: Sequence[Shape], centres_ned_m: Array
                    ) -> tuple[Array, Array]:
    """Signed distance (N, M) from each point of ``pos_ned_m`` (N, 3) to each body's
    surface (centres (M, 3)), negative inside, and its outward unit gradient (N, M, 3):
    :func:`surface_loop` on :func:`shape_rows`."""
    return signed_distance_rows(pos_ned_m, centres_ned_m, shape_rows(bodies))


def surface_distance(pos_ned_m: Array, body: PlacedShape) -> tuple[Array, Array]:
    """Signed surface distance D (N,) of the points ``pos_ned_m`` (N, 3) from one body at
    its ``center_ned_m``, and its gradient dD/dp (N, 3), unit vectors:
    :func:`surface_loop`'s geometry. Raises ValueError for a kind other than a sphere
    or a cylinder."""
    centre = np.asarray(body.center_ned_m, dtype=np.float64).reshape(1, 3)
    clear, grad = signed_distance(pos_ned_m, (body,), centre)
    return clear[:, 0].copy(), grad[:, 0].copy()


def point_clearance_m(point: Sequence[float], shape: Shape, centre: Sequence[float]) -> float:
    """Distance from one point to a body's surface (negative inside): :func:`surface_loop`
    run in plain Python, for checks that must not load its compiled form (reading a
    mission)."""
    clear, grad = np.zeros((1, 1)), np.zeros((1, 1, 3))
    surface_loop(np.asarray(point, dtype=np.float64).reshape(1, 3),
                 np.asarray(centre, dtype=np.float64).reshape(1, 1, 3), shape_rows((shape,)),
                 clear, grad)
    return float(clear[0, 0])


def nearest_points(pos: Array, obstacles: Sequence[Shape], centres: Array
                   ) -> tuple[Array, Array]:
    """Nearest surface point of each obstacle (centres (M, 3)) to each point of ``pos`` (N, 3).

    Returns (rel (N, M, 3) from the point to the nearest surface point, clearance (N, M)
    in m); a negative clearance means the point is inside. ``rel = -D grad`` of
    :func:`signed_distance`: from a point at a sphere's centre or on a cylinder's axis,
    where every direction is as near, it is the one the gradient takes there.
    """
    clear, grad = signed_distance(pos, obstacles, centres)
    return _nearest(clear, grad), clear


def _nearest(clear: Array, grad: Array) -> Array:
    """``rel = -D grad`` (N, M, 3), in ``grad``'s buffer."""
    np.multiply(grad, clear[:, :, None], out=grad)
    return np.negative(grad, out=grad)


def capsule_points(pos: Array, ends_a: Array, ends_b: Array, radius_m: Array,
                   column: NDArray[np.bool_], height_m: Array) -> tuple[Array, Array]:
    """:func:`nearest_points` for capsules: the bodies swept by a sphere (``column``
    False) or a vertical cylinder standing on the ground up to ``height_m`` (True) of
    ``radius_m`` along the segment from ``ends_a`` to ``ends_b`` (each (B, 3); a
    column's segment is level, its down coordinates ignored). Each point's nearest point
    of the segment is the centre, and the clearance is that of the sphere or the
    cylinder there (:func:`signed_distance_rows`, a centre per point and body).

    Returns (rel (N, B, 3), clearance (N, B)), as :func:`nearest_points` does.
    """
    p = np.asarray(pos, dtype=float)[:, None, :]  # (N, 1, 3)
    a = np.asarray(ends_a, dtype=float)[None]
    d = np.asarray(ends_b, dtype=float)[None] - a
    col = np.asarray(column, dtype=bool)
    d = np.where(col[None, :, None], d * np.array([1.0, 1.0, 0.0]), d)
    w = p - a
    w_dot = np.where(col[None], w[..., 0] * d[..., 0] + w[..., 1] * d[..., 1],
                     np.einsum("nbk,nbk->nb", w, np.broadcast_to(d, w.shape)))
    t = np.clip(w_dot / np.maximum(np.einsum("nbk,nbk->nb", d, d), 1e-18), 0.0, 1.0)
    s = a + t[..., None] * d  # (N, B, 3), the nearest point of the segment
    rows = np.column_stack([np.where(col, 0.0, 1.0),
                            np.broadcast_to(np.asarray(radius_m, dtype=float), col.shape),
                            -np.broadcast_to(np.asarray(height_m, dtype=float), col.shape)])
    clear, grad = signed_distance_rows(p[:, 0, :], s, rows)
    return _nearest(clear, grad), clear


def obstacle_clearance_m(pos: Array, obstacles: tuple[Obstacle, ...], t_s: float) -> Array:
    """(N, M) distance from each point to each obstacle's surface at time ``t_s``."""
    return signed_distance(pos, obstacles, obstacle_centres(obstacles, t_s))[0]


def no_fly_clearance_m(pos: Array, zones: tuple[NoFlyZone, ...]) -> Array:
    """(N, K) distance from each point to each no-fly zone's boundary (negative inside)."""
    if not zones:
        return np.zeros((np.shape(pos)[0], 0))
    return obstacle_clearance_m(np.asarray(pos, dtype=float),
                                tuple(z.as_obstacle() for z in zones), 0.0)
