"""The world a planner sees at a tick: known obstacles where they are now, and what was sensed.

:class:`DeclaredWorld` gives the mission's known obstacles at the tick's vehicle time
(centre and velocity, from one clock), its no-fly zones and terrain, and passes the
vehicles' raw detections on unprocessed. :class:`TrackedWorld` adds the confirmed
obstacle tracks (:mod:`offboard.estimation.tracker`) beside the declared obstacles,
behind the same :class:`WorldEstimator` interface.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Protocol

from offboard.common.geometry import Obstacle
from offboard.domain import FleetState, ObstacleEstimate, SensedObstacle, World
from offboard.estimation.tracker import Tracker

__all__ = ["WorldEstimator", "DeclaredWorld", "TrackedWorld"]


class WorldEstimator(Protocol):
    def world(self, t_s: float, fleet: FleetState,
              detections: tuple[SensedObstacle, ...]) -> World: ...

    def record(self, t_s: float) -> dict[str, Any] | None:
        """What to record of this tick's estimate (the tracks), or None."""
        ...


class DeclaredWorld:
    """``template`` (goal, formation, limits, zones, terrain) plus the known ``obstacles``
    at each tick's time; detections pass through as they arrived."""

    def __init__(self, template: World, obstacles: tuple[Obstacle, ...]) -> None:
        self.template = template
        self.obstacles = obstacles
        # a static obstacle's estimate is the same at every tick: made once
        self._fixed = [None if o.moving else self._estimate(o, 0.0) for o in obstacles]

    @staticmethod
    def _estimate(o: Obstacle, t_s: float) -> ObstacleEstimate:
        return ObstacleEstimate(o.obstacle_id, o.kind, o.centre_at(t_s), o.radius_m,
                                o.velocity_at(t_s), o.height_m)

    def world(self, t_s: float, fleet: FleetState,
              detections: tuple[SensedObstacle, ...] = ()) -> World:
        obs = tuple(f if f is not None else self._estimate(o, t_s)
                    for o, f in zip(self.obstacles, self._fixed))
        return replace(self.template, obstacles=obs, detections=detections)

    def record(self, t_s: float) -> dict[str, Any] | None:
        return None


class TrackedWorld:
    """The declared world, with every confirmed track of ``tracker`` beside the declared
    obstacles. Detections matching a fleet member or a declared obstacle are the
    tracker's to drop; the rest update it at each tick."""

    def __init__(self, declared: DeclaredWorld, tracker: Tracker) -> None:
        self.declared = declared
        self.tracker = tracker
        self.errors = 0  # ticks at which the tracker raised (its tracks then left out)
        self.last_error = ""

    def world(self, t_s: float, fleet: FleetState,
              detections: tuple[SensedObstacle, ...] = ()) -> World:
        base = self.declared.world(t_s, fleet, detections)
        try:
            self.tracker.step(t_s, detections, fleet, base.obstacles)
            tracks = self.tracker.estimates(t_s)
        except Exception as exc:  # a tracker bug must not stop the flight: declared only
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return base
        if not tracks:
            return base
        return replace(base, obstacles=base.obstacles + tracks)

    def record(self, t_s: float) -> dict[str, Any] | None:
        try:
            out = self.tracker.to_json(t_s)
        except Exception as exc:
            out = {"vehicle_time_s": t_s, "model": self.tracker.config.model, "tracks": []}
            self.last_error = f"{type(exc).__name__}: {exc}"
        if self.errors:
            out["errors"] = self.errors
            out["last_error"] = self.last_error
        return out
