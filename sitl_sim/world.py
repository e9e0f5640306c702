"""The world around the vehicles: ground and terrain, obstacles, wind, collisions, sensing.

All pure or explicitly stepped; no I/O. Positions are world NED in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sitl_sim.dynamics import rotation_body_to_ned

__all__ = [
    "Terrain",
    "Obstacle",
    "Wind",
    "WindState",
    "SensorConfig",
    "Detection",
    "CollisionEvent",
    "ground_down_m",
    "obstacle_centres",
    "obstacle_clearance_m",
    "detect",
    "find_collisions",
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


@dataclass(frozen=True)
class Obstacle:
    """A sphere or a vertical cylinder (no-fly zone), static or moving.

    A cylinder stands on the ground (down = 0) and is ``height_m`` tall (infinite by
    default); its centre's down coordinate is ignored. Motion is either a constant
    ``velocity_ned_m_s`` or a looped polyline ``path_ned_m`` flown at ``path_speed_m_s``.
    """

    obstacle_id: int
    kind: str  # "sphere" | "cylinder"
    center_ned_m: tuple[float, float, float]
    radius_m: float
    height_m: float = float("inf")
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    path_ned_m: tuple[tuple[float, float, float], ...] = ()
    path_speed_m_s: float = 0.0
    known: bool = True  # declared to the planner in advance (else only sensed)

    @property
    def moving(self) -> bool:
        return bool(self.path_ned_m) or any(v != 0.0 for v in self.velocity_ned_m_s)

    def centre_at(self, t_s: float) -> Array:
        if self.path_ned_m:
            pts = np.array((self.center_ned_m,) + self.path_ned_m + (self.center_ned_m,))
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            total = float(seg.sum())
            if total <= 0.0 or self.path_speed_m_s <= 0.0:
                return pts[0].copy()
            s = (t_s * self.path_speed_m_s) % total
            cum = np.concatenate([[0.0], np.cumsum(seg)])
            i = int(np.searchsorted(cum, s, side="right") - 1)
            i = min(i, len(seg) - 1)
            frac = (s - cum[i]) / seg[i] if seg[i] > 0 else 0.0
            return pts[i] + frac * (pts[i + 1] - pts[i])
        return np.asarray(self.center_ned_m) + t_s * np.asarray(self.velocity_ned_m_s)


def obstacle_centres(obstacles: tuple[Obstacle, ...], t_s: float) -> Array:
    """(M, 3) centres at time ``t_s``."""
    if not obstacles:
        return np.zeros((0, 3))
    return np.array([ob.centre_at(t_s) for ob in obstacles])


def _nearest_points(
    pos: Array, obstacles: tuple[Obstacle, ...], centres: Array
) -> tuple[Array, Array]:
    """Nearest surface point of each obstacle to each vehicle.

    Returns (rel (N, M, 3) from vehicle to nearest surface point, clearance (N, M) m;
    negative clearance means the vehicle is inside).
    """
    n, m = pos.shape[0], len(obstacles)
    rel = np.zeros((n, m, 3))
    clear = np.zeros((n, m))
    for j, ob in enumerate(obstacles):
        c = centres[j]
        if ob.kind == "sphere":
            d = c - pos
            dist = np.linalg.norm(d, axis=1)
            u = d / np.maximum(dist, 1e-9)[:, None]
            rel[:, j] = d - u * ob.radius_m
            clear[:, j] = dist - ob.radius_m
        else:
            dh = c[None, 0:2] - pos[:, 0:2]
            dist_h = np.linalg.norm(dh, axis=1)
            uh = dh / np.maximum(dist_h, 1e-9)[:, None]
            top_d = -ob.height_m
            # vertical: inside the extent (0 >= down >= top) or above the top
            above = pos[:, 2] < top_d
            dz = np.where(above, top_d - pos[:, 2], 0.0)
            horiz = dh - uh * ob.radius_m
            inside_h = dist_h < ob.radius_m
            horiz = np.where(inside_h[:, None] & above[:, None], 0.0, horiz)
            rel[:, j, 0:2] = horiz
            rel[:, j, 2] = dz
            clear_h = dist_h - ob.radius_m
            clear[:, j] = np.where(
                above, np.where(inside_h, dz, np.hypot(np.maximum(clear_h, 0.0), dz)), clear_h
            )
    return rel, clear


def obstacle_clearance_m(pos: Array, obstacles: tuple[Obstacle, ...], t_s: float) -> Array:
    """(N, M) distance from each vehicle centre to each obstacle surface."""
    return _nearest_points(pos, obstacles, obstacle_centres(obstacles, t_s))[1]


@dataclass(frozen=True)
class Wind:
    """Mean wind plus gusts as a first-order Gauss-Markov process per axis."""

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0
    seed: int = 0


@dataclass
class WindState:
    """The gust process; one wind field for the whole world (uniform in space)."""

    config: Wind
    gust_ned_m_s: Array = field(default_factory=lambda: np.zeros(3))
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    @staticmethod
    def create(config: Wind) -> "WindState":
        return WindState(config=config, rng=np.random.default_rng(config.seed))

    def advance(self, dt_s: float) -> Array:
        c = self.config
        if c.gust_std_m_s > 0.0:
            # g' = -g / tau + sigma sqrt(2 / tau) xi   (exact discretisation)
            a = np.exp(-dt_s / c.gust_time_constant_s)
            self.gust_ned_m_s = a * self.gust_ned_m_s + c.gust_std_m_s * np.sqrt(
                1.0 - a * a
            ) * self.rng.standard_normal(3)
        return np.asarray(c.mean_ned_m_s) + self.gust_ned_m_s


@dataclass(frozen=True)
class SensorConfig:
    """Per-vehicle obstacle sensor (seed 004: 10 m range, 180 deg front field of view)."""

    enabled: bool = True
    range_m: float = 10.0
    fov_deg: float = 180.0
    noise_std_m: float = 0.05
    rate_hz: float = 10.0
    report_ids: bool = False
    seed: int = 0


@dataclass(frozen=True)
class Detection:
    vehicle: int
    obstacle_id: int  # 65535 unless the mission asks for true ids
    rel_frd_m: tuple[float, float, float]


def detect(
    pos: Array,
    euler: Array,
    obstacles: tuple[Obstacle, ...],
    t_s: float,
    cfg: SensorConfig,
    rng: np.random.Generator,
) -> list[Detection]:
    """Detections of the nearest surface point of each obstacle, in body FRD.

    An obstacle is seen when its nearest point lies within ``range_m`` and within
    half of ``fov_deg`` of the body x axis (front). Gaussian noise is added per axis.
    """
    if not obstacles:
        return []
    rel, clear = _nearest_points(pos, obstacles, obstacle_centres(obstacles, t_s))
    rot = rotation_body_to_ned(euler)  # (N, 3, 3)
    rel_b = np.einsum("nji,nmj->nmi", rot, rel)  # R^T rel
    dist = np.linalg.norm(rel_b, axis=2)
    cos_half = np.cos(np.deg2rad(cfg.fov_deg) / 2.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_ang = np.where(dist > 1e-9, rel_b[:, :, 0] / dist, 1.0)
    seen = (dist <= cfg.range_m) & (cos_ang >= cos_half - 1e-12)
    out: list[Detection] = []
    for i, j in zip(*np.nonzero(seen)):
        noisy = rel_b[i, j] + cfg.noise_std_m * rng.standard_normal(3)
        oid = obstacles[j].obstacle_id if cfg.report_ids else 65535
        out.append(Detection(int(i), oid, (float(noisy[0]), float(noisy[1]), float(noisy[2]))))
    return out


@dataclass(frozen=True)
class CollisionEvent:
    t_s: float
    kind: str  # "vehicle" | "obstacle" | "terrain"
    vehicle: int
    other: int  # the other vehicle index, the obstacle id, or -1 for terrain
    distance_m: float


def find_collisions(
    t_s: float,
    pos: Array,
    vel: Array,
    on_ground: NDArray[np.bool_],
    ground_d: Array,
    obstacles: tuple[Obstacle, ...],
    vehicle_radius_m: float,
    touchdown_speed_limit_m_s: float = 2.0,
) -> set[tuple[str, int, int]]:
    """The set of (kind, vehicle, other) contacts at this instant.

    Vehicle-vehicle: centres closer than two radii. Vehicle-obstacle: the centre is
    closer than one radius to the surface. Vehicle-terrain: touching ground faster
    than ``touchdown_speed_limit_m_s`` or with the body below the ground surface
    away from a rest on the ground.
    """
    contacts: set[tuple[str, int, int]] = set()
    n = pos.shape[0]
    if n > 1:
        d = pos[:, None, :] - pos[None, :, :]
        dist = np.linalg.norm(d, axis=2)
        ii, jj = np.nonzero(np.triu(dist < 2.0 * vehicle_radius_m, k=1))
        for i, j in zip(ii, jj):
            contacts.add(("vehicle", int(i), int(j)))
    if obstacles:
        clear = obstacle_clearance_m(pos, obstacles, t_s)
        ii, jj = np.nonzero(clear < vehicle_radius_m)
        for i, j in zip(ii, jj):
            contacts.add(("obstacle", int(i), obstacles[j].obstacle_id))
    speed = np.linalg.norm(vel, axis=1)
    hard = (pos[:, 2] >= ground_d - 1e-6) & (speed > touchdown_speed_limit_m_s)
    for i in np.nonzero(hard & ~on_ground)[0]:
        contacts.add(("terrain", int(i), -1))
    return contacts
