"""The service's domain types: what the estimators produce and the planners and the safety
layer read, in the common world NED frame (metres, seconds, radians), vehicle on axis 0 in
fleet order.

They sit below planning, estimation and safety, so that none of those imports another to
name a fleet state, a world or a setpoint.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from offboard.common.geometry import NoFlyZone, Terrain

__all__ = [
    "FleetState",
    "ObstacleEstimate",
    "SensedObstacle",
    "Route",
    "Goal",
    "World",
    "Setpoints",
    "Diagnostics",
]

Array = NDArray[np.float64]
Diagnostics = Mapping[str, float | int | str | bool]


@dataclass(frozen=True)
class FleetState:
    """Estimated state of every vehicle at vehicle time ``t_s``.

    ``active`` is False for a vehicle the planner must not command (lost link,
    landed); planners still see its last position, for collision avoidance.
    """

    t_s: float
    names: tuple[str, ...]
    pos_ned_m: Array  # (N, 3)
    vel_ned_m_s: Array  # (N, 3)
    yaw_rad: Array  # (N,)
    active: NDArray[np.bool_]  # (N,)

    @property
    def n(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class ObstacleEstimate:
    """An obstacle as the planner knows it: declared in the mission, or a sensor track."""

    obstacle_id: int
    kind: str  # "sphere" | "cylinder" (vertical, from the ground up to height_m)
    center_ned_m: Array  # (3,)
    radius_m: float
    velocity_ned_m_s: Array = field(default_factory=lambda: np.zeros(3))
    height_m: float = float("inf")
    # a track's uncertainty (None for a declared obstacle: known exactly)
    position_cov_m2: Array | None = None  # (3, 3)
    velocity_cov_m2_s2: Array | None = None  # (3, 3)
    source: str = "declared"  # "declared" | "track"

    @property
    def position_sigma_m(self) -> float:
        """The largest standard deviation of the position (0 for a declared obstacle)."""
        if self.position_cov_m2 is None:
            return 0.0
        return float(np.sqrt(max(0.0, float(np.linalg.eigvalsh(self.position_cov_m2)[-1]))))


@dataclass(frozen=True)
class SensedObstacle:
    """One obstacle detection as a vehicle reported it (OBSTACLE_DISTANCE_3D), unprocessed.

    ``rel_frd_m`` is the obstacle relative to the vehicle, in its body FRD frame, at the
    vehicle's ``t_s``; ``obstacle_id`` is 65535 when unknown. ``vehicle_pos_ned_m`` (world
    NED) and ``vehicle_euler_rad`` (roll, pitch, yaw) are the sensing vehicle's pose at
    ``t_s``, as its telemetry gave it; None when it was not known yet.
    """

    vehicle: int
    t_s: float
    obstacle_id: int
    rel_frd_m: tuple[float, float, float]
    max_distance_m: float
    vehicle_pos_ned_m: tuple[float, float, float] | None = None
    vehicle_euler_rad: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Route:
    """Waypoints ``(K, 3)``, flown in turn, with optional times ``(K,)`` since mission start.

    Without times, the planner flies each waypoint as fast as it goes; the last one is
    the final goal.
    """

    waypoints_ned_m: Array  # (K, 3)
    times_s: Array | None = None  # (K,)

    @property
    def final_ned_m(self) -> Array:
        return self.waypoints_ned_m[-1]


@dataclass(frozen=True)
class Goal:
    """Where the fleet goes: the formation centre's route, or one route per vehicle.

    Exactly one of ``centre`` and ``vehicles`` is set. ``radius_m`` is the goal region
    around each vehicle's final point (the centre's final point plus the vehicle's
    formation offset, or the vehicle's own final waypoint).
    """

    radius_m: float
    centre: Route | None = None
    vehicles: tuple[Route, ...] | None = None

    def __post_init__(self) -> None:
        if (self.centre is None) == (self.vehicles is None):
            raise ValueError("a Goal has either a centre route or one route per vehicle")

    def final_slots_ned_m(self, offsets_ned_m: Array | None) -> Array:
        """(N, 3) final point of each vehicle."""
        if self.vehicles is not None:
            return np.array([r.final_ned_m for r in self.vehicles], dtype=float)
        assert self.centre is not None and offsets_ned_m is not None
        return self.centre.final_ned_m + np.asarray(offsets_ned_m, dtype=float)


@dataclass(frozen=True)
class World:
    """What the planner knows of the world and the task at this tick.

    ``obstacles`` are the ones known at this tick with their centre and velocity at
    ``t_s`` (declared in the mission; later also sensor tracks). ``detections`` are the
    raw sensor reports received since the last tick. ``formation_offsets_ned_m`` is None
    when the mission has no formation (per-vehicle goals).
    """

    obstacles: tuple[ObstacleEstimate, ...]
    goal: Goal
    formation_offsets_ned_m: Array | None  # (N, 3) desired offset of each vehicle from the centre
    v_max_m_s: float
    d_safe_obstacle_m: float  # activation distance of obstacle avoidance, from the surface
    d_safe_vehicle_m: float  # activation distance between vehicles, centre to centre
    no_fly_zones: tuple[NoFlyZone, ...] = ()
    terrain: Terrain | None = None
    detections: tuple[SensedObstacle, ...] = ()


@dataclass(frozen=True)
class Setpoints:
    """One velocity (world NED) and yaw per vehicle; NaN yaw = keep the current heading.

    ``diagnostics`` carries the planner's own figures of this tick (solver iterations,
    status, cost, ...); they are recorded with the setpoints. Two keys mean something
    to the service: ``unreachable`` (a reason: no way to the goal, the mission ends) and
    ``avoiding`` (true: the planner is giving way to something, and the formation bound
    waits until ``settle_s`` after it).
    """

    vel_ned_m_s: Array  # (N, 3)
    yaw_rad: Array  # (N,)
    diagnostics: Diagnostics = field(default_factory=dict)
    # each vehicle's planned path (N, K, 3) NED m, for the 3-D view (a planner that plans
    # ahead, e.g. dmpc); None for a reactive one
    paths_ned_m: Array | None = None
