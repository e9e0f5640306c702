"""Liveness: a vehicle that stops making progress is given a way round, and a goal that
cannot be reached ends the mission, whatever the planner.

**Progress.** Each vehicle's distance to its final goal (its own, or its formation slot
at the formation's goal) is watched. A vehicle is *stalled* when that distance has not
fallen by ``progress_m`` for ``stall_s`` of vehicle time, it is not in its goal
region, and it has not got ``travel_fraction`` x ``v_max`` x ``stall_s`` away from where
it was (a vehicle that goes that far, whichever way, is on a route of its planner's, and
its clock starts again): a planner held in a local minimum (a formation pressed against a
wall whose gap its slots do not line up with), a deadlock between vehicles, an
oscillation in front of a moving obstacle.

**The rule.** A stalled vehicle takes a *detour*: the shortest way to its goal on a
level grid at its height (``resolution_m`` cells; the declared static obstacles, the
sensor tracks and the no-fly zones grown by ``margin_m``; where that finds no way, as
through a gap narrower than twice ``margin_m``, quarter-size cells and the filter's own
margin), smoothed by shortcuts. While
it lasts the layer flies the vehicle along it, at ``speed_fraction`` of ``v_max``, in
place of the planner's command (the filter still has the last word), and says so per
vehicle. The detour is kept until clear: until the vehicle sees its goal in a straight
line through free cells, nothing is within ``d_safe_obstacle_m`` (where planners give
way, and one that holds a vehicle out of a gap would take it back), and it is
``release_m`` nearer its goal than where it stalled; or until it reached the detour's
end. The planner then has the vehicle back, and its progress is watched
afresh. Moving obstacles are not in the grid: the filter times the crossing of their
predicted paths.

**A formation** is watched as a whole (the sum of its vehicles' distances to their
slots at the goal, against ``progress_m`` for every two vehicles): a vehicle that lags
while the formation moves on is the planner's to bring back. Once the formation as a
whole has stalled, its stalled vehicles take detours one at a time, ``stagger_s`` apart,
the one nearest its goal first (it clears the way for the others), each to its slot at the
goal, at the goal's height; there it holds, the layer keeping it on the slot, until the
mission ends. The formation finishes vehicle by vehicle rather than not at all.

**Unreachable.** A goal that no detour reaches (every search for ``unreachable_s`` found
none), or that lies inside an obstacle's margin (a track that settled on it, a zone) for
``unreachable_s``, ends the mission as ``unreachable``, naming the vehicle and the cause,
within ``unreachable_s`` of vehicle time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.common.geometry import nearest_points
from offboard.domain import FleetState, ObstacleEstimate, World
from offboard.planning.gridpath import carrot, level_path, load_search
from offboard.safety.params import LivenessParams

__all__ = ["Liveness", "LivenessResult"]

Array = NDArray[np.float64]



@dataclass(frozen=True)
class LivenessResult:
    vel_ned_m_s: Array  # (N, 3) the planner's, or the detour's where one is flown
    detouring: NDArray[np.bool_]  # (N,)
    stalled: NDArray[np.bool_]  # (N,) stalled at this tick (a detour was sought)
    unreachable: str | None  # why the mission cannot be completed, or None


class _Detour:
    __slots__ = ("path", "start_d_m", "walked_m", "started_t", "last")

    def __init__(self, path: Array, start_d_m: float, t_s: float, pos: Array) -> None:
        self.path = path  # (K, 3)
        self.start_d_m = start_d_m
        self.walked_m = 0.0
        self.started_t = t_s
        self.last = pos.copy()


class Liveness:
    """Progress watch, detours and unreachable goals for a fleet of ``names``."""

    LOOKAHEAD_M = 3.0

    def __init__(self, names: tuple[str, ...], params: LivenessParams, v_max_m_s: float,
                 filter_margin_m: float) -> None:
        self.names = names
        self.n = len(names)
        self.params = params
        self.v_max_m_s = float(v_max_m_s)
        self.filter_margin_m = float(filter_margin_m)
        if params.enabled:
            # the detour's search, loaded now (compiled the first time on a machine: about
            # 6 s), not in the tick of the first detour, which took 286 ms with the load
            # on a loaded machine, past a vehicle's offboard timeout at --speed 5
            load_search()
        self.reset()

    def reset(self) -> None:
        self._goals: Array | None = None
        self._best = np.full(self.n, math.inf)
        self._best_t = np.full(self.n, math.nan)
        self._anchor = np.full((self.n, 3), math.nan)  # where each stall clock started
        self._fleet_anchor = np.full(3, math.nan)
        self._detours: list[_Detour | None] = [None] * self.n
        self._no_way_since = np.full(self.n, math.nan)
        self._blocked_since = np.full(self.n, math.nan)
        self._parked = np.zeros(self.n, dtype=bool)
        self._fleet_best = math.inf
        self._fleet_best_t = math.nan
        self._last_start_t = -math.inf
        self._formation_stalled = False
        self.detours = 0  # detours flown, for the summary

    def _goal_points(self, world: World) -> Array:
        if self._goals is None:
            off = world.formation_offsets_ned_m
            self._goals = world.goal.final_slots_ned_m(None if off is None else np.asarray(off))
        return self._goals

    def apply(self, t_s: float, u: Array, fleet: FleetState, world: World) -> LivenessResult:
        prm = self.params
        out = np.array(u, dtype=float, copy=True)
        detouring = np.zeros(self.n, dtype=bool)
        stalled = np.zeros(self.n, dtype=bool)
        if not prm.enabled:
            return LivenessResult(out, detouring, stalled, None)
        goals = self._goal_points(world)
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        act = np.asarray(fleet.active, dtype=bool)
        radius = world.goal.radius_m
        unreachable: str | None = None
        static = tuple(o for o in world.obstacles
                       if float(np.linalg.norm(o.velocity_ned_m_s)) <= prm.moving_m_s)
        bodies = static + tuple(
            ObstacleEstimate(z.zone_id, "cylinder", np.array([z.center_ne_m[0], z.center_ne_m[1],
                                                              0.0]), z.radius_m, np.zeros(3),
                             z.height_m, source="zone") for z in world.no_fly_zones)
        # a formation is stalled as a whole: its vehicles may lag while it moves on
        formation = world.formation_offsets_ned_m is not None
        ok = act & np.all(np.isfinite(pos), axis=1)
        total = float(np.sum(np.linalg.norm(pos[ok] - goals[ok], axis=1))) if ok.any() else 0.0
        gain = prm.progress_m * max(1.0, 0.5 * float(ok.sum()))
        travel = prm.travel_fraction * self.v_max_m_s * prm.stall_s
        centre = np.mean(pos[ok], axis=0) if ok.any() else np.zeros(3)
        if (math.isnan(self._fleet_best_t) or total < self._fleet_best - gain
                or (travel > 0.0 and not np.linalg.norm(centre - self._fleet_anchor) < travel)):
            self._fleet_best, self._fleet_best_t = total, t_s
            self._fleet_anchor = centre
        # once a formation has stalled, its stalled vehicles keep going one by one (the
        # formation's progress while one detours is that vehicle's, not the others')
        if formation and t_s - self._fleet_best_t >= prm.stall_s:
            self._formation_stalled = True
        fleet_stalled = self._formation_stalled or t_s - self._fleet_best_t >= prm.stall_s
        # the stalled vehicle nearest its goal is the first to go (it clears the way)
        first = -1
        if formation and fleet_stalled:
            waiting = [i for i in range(self.n) if ok[i] and self._detours[i] is None
                       and not self._parked[i] and t_s - self._best_t[i] >= prm.stall_s]
            if waiting:
                first = min(waiting, key=lambda i: float(np.linalg.norm(pos[i] - goals[i])))
        for i in range(self.n):
            if not act[i] or not np.all(np.isfinite(pos[i])):
                self._detours[i] = None
                continue
            d = float(np.linalg.norm(pos[i] - goals[i]))
            # a goal that an obstacle's margin covers, for unreachable_s, is unreachable
            cover = self._covering(goals[i], bodies, radius)
            if cover is None:
                self._blocked_since[i] = math.nan
            else:
                if math.isnan(self._blocked_since[i]):
                    self._blocked_since[i] = t_s
                if t_s - self._blocked_since[i] >= prm.unreachable_s and unreachable is None:
                    unreachable = (f"{self.names[i]}'s goal {np.round(goals[i], 2).tolist()} has "
                                   f"lain within the margin of {cover} for "
                                   f"{prm.unreachable_s:g} s")
            if (d <= radius or math.isnan(self._best_t[i]) or d < self._best[i] - prm.progress_m
                    or (travel > 0.0 and self._detours[i] is None
                        and not np.linalg.norm(pos[i] - self._anchor[i]) < travel)):
                self._best[i] = d
                self._best_t[i] = t_s
                self._anchor[i] = pos[i]
            if self._parked[i]:  # a formation's vehicle that finished alone holds its goal
                out[i] = self._hold(pos[i], goals[i])
                detouring[i] = True
                continue
            det = self._detours[i]
            if det is not None:
                cmd, done = self._follow(det, pos[i], goals[i], d, bodies,
                                         world.d_safe_obstacle_m, whole=formation)
                if done and formation and d <= radius + 1.0:
                    self._detours[i] = None
                    self._parked[i] = True
                    out[i] = self._hold(pos[i], goals[i])
                    detouring[i] = True
                elif done or t_s - det.started_t > self._detour_time_s(det):
                    self._detours[i] = None
                    self._best[i], self._best_t[i] = d, t_s
                    self._anchor[i] = pos[i]
                else:
                    out[i] = cmd
                    detouring[i] = True
                continue
            if t_s - self._best_t[i] < prm.stall_s or (formation and not fleet_stalled):
                continue
            if formation and (i != first or t_s - self._last_start_t < prm.stagger_s):
                continue  # a stalled formation's vehicles go one at a time, the nearest first
            stalled[i] = True
            path = self._search(pos[i], goals[i], bodies, radius)
            if path is None:
                if math.isnan(self._no_way_since[i]):
                    self._no_way_since[i] = t_s
                if t_s - self._no_way_since[i] >= prm.unreachable_s and unreachable is None:
                    unreachable = (f"{self.names[i]} has made no progress to its goal "
                                   f"{np.round(goals[i], 2).tolist()} for "
                                   f"{t_s - self._best_t[i]:.0f} s and no way round the "
                                   f"obstacles reaches it")
                # searched again after another stall_s
                self._best_t[i] = t_s
                continue
            self._no_way_since[i] = math.nan
            self._detours[i] = _Detour(path, d, t_s, pos[i])
            self._last_start_t = t_s
            self.detours += 1
            cmd, _ = self._follow(self._detours[i], pos[i], goals[i], d,  # type: ignore[arg-type]
                                  bodies, world.d_safe_obstacle_m)
            out[i] = cmd
            detouring[i] = True
        return LivenessResult(out, detouring, stalled, unreachable)

    # ------------------------------------------------------------------ the grid
    def _covering(self, goal: Array, bodies: tuple[ObstacleEstimate, ...],
                  radius: float) -> str | None:
        """The body whose margin (the filter's: a vehicle is held out of it) covers the
        whole goal region, or None."""
        if not bodies:
            return None
        clear = nearest_points(goal.reshape(1, 3), bodies,
                               np.array([o.center_ned_m for o in bodies], dtype=float))[1][0]
        for o, c in zip(bodies, clear):
            margin = self.filter_margin_m + (2.0 * o.position_sigma_m if o.source == "track"
                                             else 0.0)
            if float(c) + radius < margin:
                what = {"track": "track", "zone": "no-fly zone"}.get(o.source, "obstacle")
                return f"{what} {o.obstacle_id}"
        return None

    def _search(self, p: Array, goal: Array, bodies: tuple[ObstacleEstimate, ...],
                radius: float) -> Array | None:
        """The detour (K, 3) from ``p`` to ``goal`` at ``p``'s height, or None."""
        prm = self.params
        if not bodies:
            # nothing to go round: the straight line, which is what the grid would give,
            # without building one in the tick (a 150 m span took 40 ms on an idle
            # machine, 400 ms on a loaded one: past a vehicle's offboard timeout at
            # --speed 5), and at any span (a grid past MAX_CELLS gave none, and after
            # unreachable_s "no way round the obstacles", where there are none)
            return np.array([p, [goal[0], goal[1], p[2]]], dtype=float)
        path = level_path(p, goal, bodies, prm.margin_m, prm.resolution_m, prm.grid_margin_m,
                          goal_slack_m=radius)
        if path is None and 0.0 < self.filter_margin_m < prm.margin_m:
            # a passage narrower than twice margin_m (a gap in a wall): through it at the
            # filter's own margin, on cells a quarter as large
            path = level_path(p, goal, bodies, self.filter_margin_m, 0.25 * prm.resolution_m,
                              prm.grid_margin_m, goal_slack_m=radius)
        return path

    def _hold(self, p: Array, goal: Array) -> Array:
        """Back to ``goal`` at 1 m/s per metre off it, at most the detour's speed."""
        v = goal - p
        n = float(np.linalg.norm(v))
        return v * min(1.0, self.params.speed_fraction * self.v_max_m_s / max(n, 1e-9))

    def _follow(self, det: _Detour, p: Array, goal: Array, d: float,
                bodies: tuple[ObstacleEstimate, ...], clear_m: float,
                whole: bool = False) -> tuple[Array, bool]:
        """The command that flies the detour from ``p``, and whether it is over: at its
        end, or once the goal is in straight sight and nothing is within ``clear_m``
        (where planners give way: one that holds a vehicle out of a gap would take it
        back)."""
        det.walked_m += float(np.linalg.norm(p - det.last))
        det.last = p.copy()
        path = det.path
        target, _left = carrot(path, p, self.LOOKAHEAD_M)
        to_end = float(np.hypot(p[0] - path[-1, 0], p[1] - path[-1, 1]))  # level
        if to_end < 1.0:
            return np.zeros(3), True
        if (not whole and det.walked_m >= self.params.release_m
                and d <= det.start_d_m - self.params.release_m
                and self._clear_of(p, bodies, clear_m) and self._sees(p, goal, bodies)):
            return np.zeros(3), True
        v = target - p
        v[2] = 0.0
        dist = float(np.linalg.norm(v))
        speed = min(self.params.speed_fraction * self.v_max_m_s, to_end)
        cmd = v / max(dist, 1e-9) * speed
        if whole:  # a formation's vehicle on its way to its goal: to the goal's height too
            cmd[2] = float(np.clip(goal[2] - p[2], -1.0, 1.0))
        return cmd, False

    def _sees(self, p: Array, goal: Array, bodies: tuple[ObstacleEstimate, ...]) -> bool:
        """Whether the straight way from ``p`` to ``goal`` keeps the margin from every body."""
        if not bodies:
            return True
        n = max(2, int(math.ceil(float(np.linalg.norm(goal - p)) / 0.5)) + 1)
        pts = p + (goal - p) * np.linspace(0.0, 1.0, n)[:, None]
        clear = nearest_points(pts, bodies, np.array([o.center_ned_m for o in bodies],
                                                     dtype=float))[1]
        return bool(clear.min() >= self.params.margin_m)

    @staticmethod
    def _clear_of(p: Array, bodies: tuple[ObstacleEstimate, ...], clear_m: float) -> bool:
        if not bodies:
            return True
        clear = nearest_points(p.reshape(1, 3), bodies,
                               np.array([o.center_ned_m for o in bodies], dtype=float))[1]
        return bool(clear.min() >= clear_m)

    def _detour_time_s(self, det: _Detour) -> float:
        """A detour that takes longer than twice its length at its speed is given up (the
        planner gets the vehicle back, and a stall asks for a new one)."""
        seg = np.linalg.norm(np.diff(det.path, axis=0), axis=1)
        return 2.0 * float(seg.sum()) / max(self.params.speed_fraction * self.v_max_m_s, 0.1) + 5.0

