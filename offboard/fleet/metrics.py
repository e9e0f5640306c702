"""The flight's figures and the mission's bounds, judged on the service's own estimates.

Once per planner tick of the mission phase :class:`FlightMetrics` takes the fleet state
and the world the planner saw, and keeps:

* the minimum separation between airborne vehicles (``separation_of``, when it is set,
  gives it instead: an agent's, which measures each pair at the instant its neighbour's
  state was taken, :mod:`offboard.agents.agent`);
* the minimum clearance to every declared obstacle (the world's obstacles at that tick,
  on the same clock; sensor tracks are estimates, and the truth judges those), and any
  entry into a no-fly zone;
* the formation error ``max_i |(p_i - mean p) - (d_i - mean d)|``, and the bound on it:
  ``max_formation_error_m`` applies from ``settle_s`` after mission start and after the
  last tick at which something was being avoided: the safety layer changed a vehicle's
  command (its filter or its evasion), the planner said it was avoiding (its
  ``avoiding`` diagnostic), or a vehicle was within ``d_safe_obstacle_m`` of an
  obstacle surface. That
  distance has a hysteresis of :data:`AVOIDANCE_HYSTERESIS_M`: once a vehicle came within
  ``d_safe_obstacle_m`` it counts as avoiding until it is that much farther out, since a
  vehicle that slides along the edge of the avoidance region (NSB holds it there, the
  formation pulled out of shape) crosses the edge back and forth with centimetres of
  noise, and where it happens to be a hair outside the bound would apply. A sensor
  track counts from the tracker's ``sensor_range_m``: a planner may give way to it from
  as far as it is seen;
* whether every vehicle has been inside its goal region for ``hold_s``.

The simulator's truth, when there is one, is judged elsewhere (``offboard.harness``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

import offboard.common.geometry_kernels  # noqa: F401  (compiled now, not at the first tick)
from offboard.common.geometry import NoFlyZone, nearest_points, no_fly_clearance_m
from offboard.domain import FleetState, World
from offboard.mission import Mission

__all__ = ["AVOIDANCE_HYSTERESIS_M", "FlightMetrics", "FormationBreach"]

Array = NDArray[np.float64]

AVOIDANCE_HYSTERESIS_M = 0.5  # a vehicle within d_safe counts as avoiding until d_safe + this


@dataclass(frozen=True)
class FormationBreach:
    t_s: float  # since mission start
    error_m: float


class FlightMetrics:
    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.safety = mission.safety
        self.offsets = mission.offsets_array
        self.slots = mission.final_slots_ned_m()
        self.zones: tuple[NoFlyZone, ...] = mission.no_fly_zones
        self.track_range_m = (0.0 if mission.tracking is None
                              else mission.tracking.sensor_range_m)
        self.mission_t0 = math.nan
        self.min_separation_m = math.inf
        self.min_obstacle_clearance_m = math.inf
        self.no_fly_entries: list[tuple[float, str, int]] = []  # (t since start, vehicle, zone)
        self.formation_error_m = math.nan  # at the last tick
        self.worst_formation_error_settled_m = math.nan
        self.worst_formation_error_at_s = math.nan  # since mission start
        self.formation_breach: FormationBreach | None = None
        self.settled_from_s = math.nan  # since mission start: when the bound last came into force
        self._disturbed_t = -math.inf
        self._avoiding = False  # some vehicle is within d_safe, or not yet out past the hysteresis
        self._in_goal_since: float | None = None
        self.goal_reached = False
        self._inside: set[tuple[int, int]] = set()
        #: the least separation of vehicles ``idx`` at tick time ``t_s`` (None: the fleet
        #: state's, ``pos``, at that tick)
        self.separation_of: Callable[[float, Array, NDArray[np.intp]], float] | None = None

    def start(self, t_s: float) -> None:
        """The mission phase begins at vehicle time ``t_s``."""
        self.mission_t0 = t_s

    def update(self, t_s: float, fleet: FleetState, world: World, airborne: NDArray[np.bool_],
               reachable: NDArray[np.bool_], avoiding: bool = False) -> None:
        """One mission tick; ``avoiding``: the safety layer or the planner avoided
        something at this tick (the formation bound waits ``settle_s`` after it)."""
        if avoiding:
            self._disturbed_t = t_s
        pos = fleet.pos_ned_m
        idx = np.nonzero(airborne & reachable)[0]
        if len(idx) > 1 and self.separation_of is not None:
            self.min_separation_m = min(self.min_separation_m,
                                        self.separation_of(t_s, pos, idx))
        elif len(idx) > 1:
            p = pos[idx]
            d = p[:, None] - p[None]
            d2 = (d * d).sum(axis=2)
            d2[np.diag_indices(len(idx))] = math.inf  # a vehicle and itself
            self.min_separation_m = min(self.min_separation_m, math.sqrt(float(d2.min())))
        if world.obstacles and len(idx):
            centres = np.array([o.center_ned_m for o in world.obstacles], dtype=float)
            clear = nearest_points(pos[idx], world.obstacles, centres)[1]
            track = np.array([o.source == "track" for o in world.obstacles])
            # the clearance bound is on the declared obstacles (the truth judges the rest:
            # a track is an estimate, and a spurious one must not fail a flight)
            c = float(clear[:, ~track].min()) if (~track).any() else math.inf
            self.min_obstacle_clearance_m = min(self.min_obstacle_clearance_m, c)
            edge = self.safety.d_safe_obstacle_m
            c_all = float(clear.min())
            self._avoiding = c_all < edge + (AVOIDANCE_HYSTERESIS_M if self._avoiding else 0.0)
            # a sensor track is an encounter as long as it is in sensing range: a planner
            # gives way to it from there (NSB's closing-speed limit)
            if track.any() and self.track_range_m > 0.0:
                near = float(clear[:, track].min()) < self.track_range_m
                self._avoiding = self._avoiding or near
            if self._avoiding:
                self._disturbed_t = t_s
        if self.zones and len(idx):
            inside = no_fly_clearance_m(pos[idx], self.zones) < 0.0
            for a, k in zip(*np.nonzero(inside)):
                key = (int(idx[a]), int(k))
                if key not in self._inside:
                    self.no_fly_entries.append((t_s - self.mission_t0, fleet.names[key[0]],
                                                self.zones[key[1]].zone_id))
            self._inside = {(int(idx[a]), int(k)) for a, k in zip(*np.nonzero(inside))}
        if self.offsets is not None and len(idx):
            rel = pos[idx] - pos[idx].mean(axis=0)
            want = self.offsets[idx] - self.offsets[idx].mean(axis=0)
            err = float(np.sqrt(np.einsum("ni,ni->n", rel - want, rel - want).max()))
            self.formation_error_m = err
            since = max(self.mission_t0, self._disturbed_t)
            if t_s - since >= self.safety.settle_s:
                self.settled_from_s = since + self.safety.settle_s - self.mission_t0
                w = self.worst_formation_error_settled_m
                if math.isnan(w) or err > w:
                    self.worst_formation_error_settled_m = err
                    self.worst_formation_error_at_s = t_s - self.mission_t0
                if err > self.safety.max_formation_error_m and self.formation_breach is None:
                    self.formation_breach = FormationBreach(t_s - self.mission_t0, err)
        self._update_goal(t_s, pos, reachable)

    def _update_goal(self, t_s: float, pos: Array, reachable: NDArray[np.bool_]) -> None:
        err = np.linalg.norm(pos - self.slots, axis=1)
        if not bool(np.all((err <= self.mission.goal.radius_m) | ~reachable)):
            self._in_goal_since = None
            return
        if self._in_goal_since is None:
            self._in_goal_since = t_s
        self.goal_reached = t_s - self._in_goal_since >= self.mission.goal.hold_s

    def breach(self) -> str | None:
        """The first of the mission's bounds this flight broke, or None."""
        s = self.safety
        if self.min_separation_m < s.min_separation_m:
            return (f"safety bound violated: min separation {self.min_separation_m:.2f} m "
                    f"< min_separation_m {s.min_separation_m} m")
        if self.min_obstacle_clearance_m < s.min_obstacle_clearance_m:
            return (f"safety bound violated: min obstacle clearance "
                    f"{self.min_obstacle_clearance_m:.2f} m < min_obstacle_clearance_m "
                    f"{s.min_obstacle_clearance_m} m")
        if self.no_fly_entries:
            t, name, zone = self.no_fly_entries[0]
            return f"safety bound violated: {name} entered no-fly zone {zone} at t = {t:.2f} s"
        if self.formation_breach is not None:
            b = self.formation_breach
            return (f"formation bound violated: error {b.error_m:.2f} m > max_formation_error_m "
                    f"{s.max_formation_error_m} m at t = {b.t_s:.2f} s after mission start")
        return None
