"""The simulated world around the vehicles: wind, the obstacle sensor and collisions.

The geometry (terrain, obstacles, no-fly zones, clearances) is shared with the planner
service and lives in :mod:`offboard.common.geometry`; it is re-exported here. All pure
or explicitly stepped; no I/O. Positions are world NED in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

import offboard.common.geometry_kernels  # noqa: F401  (compiled now, not at the first step)
from offboard.common.geometry import (
    NoFlyZone,
    Obstacle,
    Peak,
    Terrain,
    ground_down_m,
    nearest_points,
    no_fly_clearance_m,
    obstacle_centres,
    obstacle_clearance_m,
    signed_distance_rows,
)
from sitl_sim.dynamics import rotation_body_to_ned
from sitl_sim.worldconfig import SensorConfig, Wind

__all__ = [
    "Peak",
    "Terrain",
    "Obstacle",
    "NoFlyZone",
    "Wind",
    "WindState",
    "SensorConfig",
    "Detection",
    "CollisionEvent",
    "ground_down_m",
    "obstacle_centres",
    "obstacle_clearance_m",
    "no_fly_clearance_m",
    "detect",
    "find_collisions",
]

Array = NDArray[np.float64]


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

    def fill(self, dt_s: float, out: Array) -> None:
        """``len(out)`` successive :meth:`advance` steps into ``out`` (K, 3), drawing the
        same random numbers in the same order."""
        c = self.config
        if c.gust_std_m_s <= 0.0:
            out[:] = c.mean_ned_m_s
            out += self.gust_ned_m_s
            return
        a = np.exp(-dt_s / c.gust_time_constant_s)
        scale = c.gust_std_m_s * np.sqrt(1.0 - a * a)
        xi = self.rng.standard_normal((len(out), 3))
        mean = np.asarray(c.mean_ned_m_s)
        for j in range(len(out)):
            self.gust_ned_m_s = a * self.gust_ned_m_s + scale * xi[j]
            out[j] = mean + self.gust_ned_m_s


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
    vehicle_radius_m: float = 0.3,
) -> list[Detection]:
    """What each vehicle's sensor sees, in body FRD: each obstacle's nearest surface point
    (``report = "surface"``) or its centre (``"centre"``), and with ``detect_vehicles``
    the other vehicles the same way (id 65535; with ``report_ids``, 70000 + index is
    not sent: vehicles stay unlabelled).

    A thing is seen when its nearest point lies within ``range_m`` and within half of
    ``fov_deg`` of the body x axis (front). Gaussian noise is added per axis.
    """
    n = pos.shape[0]
    rel = np.zeros((n, 0, 3))
    surface = np.zeros((n, 0, 3))
    ids: list[int] = []
    if obstacles:
        centres = obstacle_centres(obstacles, t_s)
        surface, _clear = nearest_points(pos, obstacles, centres)
        if cfg.report == "centre":
            rel = centres[None, :, :] - pos[:, None, :]
            for j, o in enumerate(obstacles):
                if o.kind == "cylinder":  # a cylinder's "centre" is its axis at our height
                    rel[:, j, 2] = 0.0
        else:
            rel = surface
        ids = [o.obstacle_id if cfg.report_ids else 65535 for o in obstacles]
    if cfg.detect_vehicles and n > 1:
        d = pos[None, :, :] - pos[:, None, :]  # (i, j): j relative to i
        # each vehicle a sphere of the vehicle radius: from i to j's nearest surface point
        spheres = np.tile([1.0, vehicle_radius_m, -np.inf], (n, 1))
        clear, grad = signed_distance_rows(pos, pos, spheres)
        near = -clear[:, :, None] * grad
        surface = np.concatenate([surface, near], axis=1)
        rel = np.concatenate([rel, near if cfg.report != "centre" else d], axis=1)
        ids = ids + [65535] * n
    if not ids:
        return []
    rot = rotation_body_to_ned(euler)  # (N, 3, 3)
    surf_b = np.einsum("nji,nmj->nmi", rot, surface)  # R^T rel: what decides being seen
    rel_b = np.einsum("nji,nmj->nmi", rot, rel)
    dist = np.linalg.norm(surf_b, axis=2)
    cos_half = np.cos(np.deg2rad(cfg.fov_deg) / 2.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_ang = np.where(dist > 1e-9, surf_b[:, :, 0] / dist, 1.0)
    seen = (dist <= cfg.range_m) & (cos_ang >= cos_half - 1e-12)
    if cfg.detect_vehicles and n > 1:
        m0 = len(ids) - n
        seen[np.arange(n), m0 + np.arange(n)] = False  # not itself
    out: list[Detection] = []
    for i, j in zip(*np.nonzero(seen)):
        noisy = rel_b[i, j] + cfg.noise_std_m * rng.standard_normal(3)
        out.append(Detection(int(i), ids[j], (float(noisy[0]), float(noisy[1]), float(noisy[2]))))
    return out


@dataclass(frozen=True)
class CollisionEvent:
    t_s: float
    kind: str  # "vehicle" | "obstacle" | "terrain" | "no_fly_zone"
    vehicle: int
    other: int  # the other vehicle index, the obstacle or zone id, or -1 for terrain
    distance_m: float


def find_collisions(
    t_s: float,
    pos: Array,
    vel: Array,
    on_ground: NDArray[np.bool_],
    ground_d: Array | None,
    obstacles: tuple[Obstacle, ...],
    vehicle_radius_m: float,
    touchdown_speed_limit_m_s: float = 2.0,
    no_fly_zones: tuple[NoFlyZone, ...] = (),
) -> set[tuple[str, int, int]]:
    """The set of (kind, vehicle, other) contacts at this instant.

    Vehicle-vehicle: centres closer than two radii. Vehicle-obstacle: the centre is
    closer than one radius to the surface. Vehicle-terrain: touching ground faster
    than ``touchdown_speed_limit_m_s`` or with the body below the ground surface
    away from a rest on the ground (not checked when ``ground_d`` is None). Vehicle-no-fly zone: the centre is inside the zone
    (a violation of airspace, not a contact; the vehicle flies on).
    """
    contacts: set[tuple[str, int, int]] = set()
    n = pos.shape[0]
    if n > 1:
        d = pos[:, None, :] - pos[None, :, :]
        close = (d * d).sum(axis=2) < (2.0 * vehicle_radius_m) ** 2
        if np.count_nonzero(close) > n:  # more than each vehicle with itself
            ii, jj = np.nonzero(np.triu(close, k=1))
            for i, j in zip(ii, jj):
                contacts.add(("vehicle", int(i), int(j)))
    if obstacles:
        hit = obstacle_clearance_m(pos, obstacles, t_s) < vehicle_radius_m
        if hit.any():
            for i, j in zip(*np.nonzero(hit)):
                contacts.add(("obstacle", int(i), obstacles[j].obstacle_id))
    if no_fly_zones:
        inside = no_fly_clearance_m(pos, no_fly_zones) < 0.0
        if inside.any():
            for i, j in zip(*np.nonzero(inside)):
                contacts.add(("no_fly_zone", int(i), no_fly_zones[j].zone_id))
    if ground_d is None:  # the caller detects ground impacts itself
        return contacts
    speed = np.linalg.norm(vel, axis=1)
    hard = (pos[:, 2] >= ground_d - 1e-6) & (speed > touchdown_speed_limit_m_s)
    for i in np.nonzero(hard & ~on_ground)[0]:
        contacts.add(("terrain", int(i), -1))
    return contacts
