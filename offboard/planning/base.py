"""The one interface every planner implements: ``plan(t, fleet, world) -> Setpoints``.

All arrays are in the common world NED frame (metres, seconds, radians), with the
vehicle on axis 0 in fleet order. A planner may keep state between ticks (a warm
start, a virtual leader) but reads no sockets and writes no files, so it runs the
same live, in replay and in an in-process evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "FleetState",
    "ObstacleEstimate",
    "Goal",
    "World",
    "Setpoints",
    "Planner",
]

Array = NDArray[np.float64]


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


@dataclass(frozen=True)
class Goal:
    """Where the formation's centre goes: a point, or timed waypoints ending at a point.

    ``waypoints_ned_m`` (K, 3) with ``times_s`` (K,) since mission start; the last
    waypoint is the final goal. ``radius_m`` is the goal region around each vehicle's
    own goal point (centre + formation offset).
    """

    waypoints_ned_m: Array  # (K, 3)
    times_s: Array | None  # (K,) or None for "as fast as the planner goes"
    radius_m: float

    @property
    def final_ned_m(self) -> Array:
        return self.waypoints_ned_m[-1]


@dataclass(frozen=True)
class World:
    """What the planner knows of the world and the task at this tick."""

    obstacles: tuple[ObstacleEstimate, ...]
    goal: Goal
    formation_offsets_ned_m: Array  # (N, 3) desired offset of each vehicle from the centre
    v_max_m_s: float
    d_safe_obstacle_m: float  # activation distance of obstacle avoidance, from the surface
    d_safe_vehicle_m: float  # activation distance between vehicles, centre to centre


@dataclass(frozen=True)
class Setpoints:
    """One velocity (world NED) and yaw per vehicle; NaN yaw = keep the current heading."""

    vel_ned_m_s: Array  # (N, 3)
    yaw_rad: Array  # (N,)


class Planner(Protocol):
    """A planner. ``reset`` is called once before the mission starts."""

    name: str

    def reset(self, fleet: FleetState, world: World) -> None: ...

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints: ...
