"""Seed 004's path re-planning with A* search on a grid.

The space around the fleet's start, its goals and its routes is cut into cells of
``resolution_m`` (seed 004: 1 m), in 3-D, or in 2-D at the route's height (``planar``).
Edges join a cell to its 26 neighbours (8 in 2-D), weighted by the distance between
centres times the cells' cost; the heuristic is the Euclidean distance to the goal.

**Costs.** A cell nearer than ``min_clearance_m`` to an obstacle's surface is removed
(a track's radius grown by its covariance). Between that and the world's
``d_safe_obstacle_m`` a cell costs up to ``soft_cost`` times its length more, growing
as it nears the surface: a path keeps ``d_safe_obstacle_m`` where a detour allows, and
goes through a passage narrower than twice that (a gap in a wall), or to a goal nearer
than that to an obstacle, where it must. A moving obstacle (faster than ``moving_m_s``)
removes every cell within ``d_safe_obstacle_m`` of its path for ``sweep_s``. Cells lower
than ``ground_clearance_m`` are removed; no-fly zones are kept out of as static columns.

The search is a binary-heap A* compiled with numba: a general graph library (networkx)
would first build a graph of every cell and edge, which takes longer than the search on
grids of 10^4-10^5 cells, at every re-plan. A removed cell that the vehicle is already
in, or that lies between it and free space, is passable at ``escape_cost`` times its
length, so a vehicle that a moving obstacle came near leaves by the shortest way; a
path that needs a removed cell anywhere else is no path. The path is smoothed by
shortcuts (from each point, the farthest later point in straight sight through cells no
costlier than the path's own there), and followed like the other methods' references.
The grid, its cost fields, the compiled search and the shortcuts are
:mod:`offboard.planning.reactive.grid_search`'s; this module is the planner.

**A formation** (``formation_offsets_ned_m`` and a centre route) is planned as one: A*
plans one path for the formation's centre, on the same costs (the obstacles inflated by
each vehicle's margin, not by the formation's extent: a formation 15 m wide through
pillars 10 m apart may deform, where one inflated whole would find no way), and each
vehicle follows its slot, the centre's point plus its offset. The centre's reference
waits while a vehicle is more than ``leash_m`` behind its slot (not for one whose slot
is itself in an obstacle's safety distance: that slot must move on past). A vehicle
whose slot, or its way to it, or the slot's way over the next ``lookahead_s``, passes
costlier cells than the centre's own there plans a detour of its own: A* from where it
is to its slot's first point beyond those cells, flown at the formation's speed; then
it takes its slot again. Per-vehicle goals (no formation): each vehicle plans its own
path, as seed 004 does.

**Re-planning.** A path is planned again when the world changes (an obstacle appears or
goes, or moves by ``replan_move_m``), at most every ``replan_period_s``. The number of
plans made in one tick is limited so that every plan can be renewed once per
``replan_period_s`` over the ticks (``replans_per_tick`` in the diagnostics, derived
from the fleet's size unless ``max_replans_per_tick`` is set), the plans with no way
first, then the oldest.

**No path.** The vehicle holds (zero velocity) and re-plans every ``replan_period_s``;
when every re-plan for ``unreachable_after_s`` found none (for a formation: its centre's
path), the planner says the goal is unreachable (``unreachable`` in its diagnostics),
which ends the mission: seed 004's "cancelation of the navigation". So does a goal (a
formation's: any final slot) nearer than ``min_clearance_m`` to an obstacle's surface,
as things are (not swept along a moving obstacle's way). A vehicle's detour that finds
no way holds that vehicle, and the formation waits for it.

Last, the shared separation rule (:func:`~offboard.planning.reactive.common.keep_apart`)
holds every command to a closing speed from which each pair still stops before
``d_safe_vehicle_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.domain import FleetState, ObstacleEstimate, Setpoints, World
from offboard.planning.params import param
from offboard.planning.reactive.common import (
    ReferenceParams,
    finish,
    formation_offsets,
    formation_start,
    heading_yaw,
    keep_apart,
    leash_rate,
    limit_speed,
    obstacle_arrays,
    slot_routes,
    world_obstacles,
)
from offboard.planning.reactive.grid_search import (
    Grid,
    astar_search,
    clearance_field,
    cost_field,
    find_path,
    flats,
    load_kernel,
)
from offboard.planning.reactive.reference import SplineReference

# Grid, astar_search, clearance_field and cost_field are grid_search's, imported from here too
__all__ = ["AstarParams", "AstarPlanner", "Grid", "astar_search", "clearance_field", "cost_field"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AstarParams(ReferenceParams):
    resolution_m: float = param(1.0, gt=0.0, doc="grid cell size (seed 004: 1 m)")
    planar: bool = param(False, doc="search a 2-D grid at the route's height instead of 3-D")
    climb_cost: float = param(
        4.0, ge=1.0, doc="a metre up or down costs this many metres across: a path keeps its "
                         "height where going round costs less (under a sphere is near the "
                         "ground)")
    margin_m: float = param(12.0, ge=0.0, doc="the grid reaches this far beyond the routes")
    vertical_margin_m: float = param(4.0, ge=0.0,
                                     doc="... and this far above and below them (NED down)")
    max_cells: int = param(400_000, ge=1000, doc="a larger grid is refused (resolution too fine)")
    ground_clearance_m: float = param(1.0, ge=0.0,
                                      doc="cells lower than this above the ground are removed")
    min_clearance_m: float = param(
        1.5, ge=0.0, doc="cells nearer than this to an obstacle's surface are removed; a goal "
                         "nearer is unreachable (m)")
    soft_cost: float = param(
        10.0, ge=0.0, doc="between min_clearance_m and d_safe_obstacle_m a cell's length costs "
                          "up to this many times more, the more the nearer the surface")
    moving_m_s: float = param(1.5, ge=0.0,
                              doc="an obstacle faster than this is swept along its way (m/s)")
    sweep_s: float = param(1.0, ge=0.0, doc="a moving obstacle blocks its path this far ahead (s)")
    lookahead_s: float = param(
        3.0, ge=0.0, doc="a formation's vehicle plans a detour when its slot's way this far "
                         "ahead (at the formation's speed) passes an obstacle's safety distance")
    replan_period_s: float = param(0.2, gt=0.0, doc="at most one re-plan of a path in this time")
    replan_move_m: float = param(0.5, gt=0.0, doc="an obstacle moving this far asks a re-plan")
    replan_horizon_s: float = param(
        6.0, gt=0.0, doc="... if it is near the path's next this many seconds (at its "
                         "cruise speed): one further on will have moved when the vehicle "
                         "gets there")
    max_replans_per_tick: int = param(
        0, ge=0, doc="paths planned in one tick at most (0: derived from the fleet's size, so "
                     "that every path can be renewed once per replan_period_s)")
    escape_cost: float = param(100.0, ge=1.0,
                               doc="length factor of removed cells the vehicle must leave")
    unreachable_after_s: float = param(
        1.0, ge=0.0, doc="no path for this long (every re-plan) before the goal is "
                         "reported unreachable; the vehicle holds meanwhile")


class _Plan:
    """One path being followed: a vehicle's (per-vehicle goals), the formation's
    centre's, or a vehicle's detour off its slot."""

    def __init__(self, start: Array, goal: Array, name: str) -> None:
        self.start = np.asarray(start, dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        self.name = name
        self.ref: SplineReference | None = None
        self.path: Array | None = None
        self.planned_at = -math.inf
        self.seen: dict[int, Array] = {}  # obstacle id -> centre when planned
        self.unreachable = ""  # why the last re-plan found no way ("": it found one)
        self.no_path_since = math.inf  # when re-plans began to find no way
        self.rejoin = np.zeros(3)  # a detour: the formation's centre when it rejoins the slot


@dataclass
class _Field:
    """A grid's costs: the static obstacles' (``static`` the centres they were computed
    for), and the cells the moving ones remove (``moving``)."""

    grid: Grid
    static: dict[Any, Array]
    cost: Array
    removed_static: NDArray[np.bool_]
    moving: dict[Any, Array]
    removed: NDArray[np.bool_]


class AstarPlanner:
    name = "astar"

    def __init__(self, params: AstarParams | None = None) -> None:
        self.params = params if params is not None else AstarParams()
        load_kernel()  # now, not at the first tick
        self._plans: list[_Plan] = []  # per-vehicle goals: one per vehicle
        self._centre: _Plan | None = None  # a formation: its centre's
        self._detours: list[_Plan | None] = []  # a formation: each vehicle's detour
        self._offsets: Array | None = None
        self._grid: Grid | None = None
        self._grids: list[Grid] = []
        self._field: _Field | None = None
        self._ready = False
        self._t_prev: float | None = None
        self._dt = 0.04
        self.replans = 0
        self._budget = 0
        self._spent = 0  # plans made in this tick
        self.last_cmd: Array | None = None
        self._pos = np.zeros((0, 3))  # the vehicles' positions at this tick (known ones)
        self._names: tuple[str, ...] = ()  # the vehicles', as the messages name them

    # ------------------------------------------------------------------ set-up
    def reset(self, fleet: FleetState, world: World) -> None:
        prm = self.params
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        self._pos = pos[np.all(np.isfinite(pos), axis=1)]
        self._offsets = formation_offsets(world, fleet.n)
        self._names = tuple(fleet.names)
        self._field = None
        self._t_prev = None
        self.last_cmd = None
        if self._offsets is not None:
            assert world.goal.centre is not None
            wps = np.asarray(world.goal.centre.waypoints_ned_m, dtype=float).reshape(-1, 3)
            c0 = formation_start(pos, self._offsets)
            route = np.vstack([c0, wps])
            self._centre = _Plan(c0, wps[-1], "the formation")
            self._detours = [None] * fleet.n
            self._plans = []
            slots = np.vstack([route + o for o in self._offsets])
            self._grid = self._make_grid(np.vstack([route, slots, pos[np.all(
                np.isfinite(pos), axis=1)]]), float(wps[-1][2]))
            self._grids = []
        else:
            self._centre = None
            self._detours = []
            self._grid = None
            routes = slot_routes(fleet, world)
            self._plans = [_Plan(r[0], r[-1], fleet.names[i]) for i, r in enumerate(routes)]
            self._grids = [self._make_grid(r, float(r[-1][2])) for r in routes]
        self._ready = True
        # the first paths now, within reset's budget, not at the first tick
        t0 = float(fleet.t_s)
        if self._centre is not None:
            self._replan(t0, self._centre, self._centre.start, world, self._grid)
        else:
            for i, plan in enumerate(self._plans):
                if np.all(np.isfinite(pos[i])):
                    self._replan(t0, plan, pos[i], world, self._grids[i])
        n_paths = 1 + fleet.n if self._centre is not None else fleet.n
        self._budget = prm.max_replans_per_tick or n_paths

    def _make_grid(self, pts: Array, z: float) -> Grid:
        prm = self.params
        m = np.array([prm.margin_m, prm.margin_m, prm.vertical_margin_m])
        lo, hi = pts.min(axis=0) - m, pts.max(axis=0) + m
        if prm.planar:
            lo[2] = hi[2] = z
        else:
            hi[2] = min(hi[2], -prm.ground_clearance_m)  # NED: not below the ground's margin
            lo[2] = min(lo[2], hi[2])
        res = prm.resolution_m
        shape = tuple(int(math.ceil((hi[k] - lo[k]) / res)) + 1 for k in range(3))
        if shape[0] * shape[1] * shape[2] > prm.max_cells:
            raise ValueError(f"the A* grid would have {shape[0] * shape[1] * shape[2]} cells "
                             f"(more than max_cells = {prm.max_cells}): raise resolution_m")
        return Grid(lo, res, (shape[0], shape[1], shape[2]))

    # ------------------------------------------------------------------ costs
    def _costs(self, t_s: float, grid: Grid, world: World) -> tuple[Array, NDArray[np.bool_]]:
        """The grid's costs and removed cells for the world now. The static obstacles'
        part is computed again when the grid is another or one of them appeared, went or
        moved by replan_move_m; the moving ones' sweeps when one of those did."""
        prm = self.params
        obstacles = self._near(world)
        fast = [float(np.linalg.norm(o.velocity_ned_m_s)) >= prm.moving_m_s for o in obstacles]
        moving = tuple(o for o, m in zip(obstacles, fast) if m)
        static = tuple(o for o, m in zip(obstacles, fast) if not m)

        def key(group: tuple[ObstacleEstimate, ...]) -> dict[Any, Array]:
            return {(o.obstacle_id, o.kind, o.source, round(o.radius_m, 3)):
                    np.asarray(o.center_ned_m, dtype=float) for o in group}

        def same(a: dict[Any, Array], b: dict[Any, Array]) -> bool:
            return set(a) == set(b) and all(
                np.linalg.norm(a[k] - b[k]) <= prm.replan_move_m for k in a)

        f = self._field
        ks, km = key(static), key(moving)
        if f is None or f.grid is not grid or not same(ks, f.static):
            cost, removed = cost_field(grid, static, world.d_safe_obstacle_m,
                                       prm.min_clearance_m, prm.soft_cost, prm.sweep_s,
                                       prm.track_margin_sigma, prm.moving_m_s,
                                       None if prm.planar else -prm.ground_clearance_m)
            f = self._field = _Field(grid, ks, cost, removed, {}, removed)
        if not moving:
            f.moving, f.removed = {}, f.removed_static
        elif f.removed is f.removed_static or not same(km, f.moving):
            _, swept = clearance_field(grid, obstacle_arrays(moving, prm.track_margin_sigma),
                                       world.d_safe_obstacle_m, prm.sweep_s, prm.moving_m_s)
            f.moving, f.removed = km, f.removed_static | swept
        return f.cost, f.removed

    def _near(self, world: World) -> tuple[ObstacleEstimate, ...]:
        """The world's obstacles but the moving ones further from every vehicle than
        replan_horizon_s at the speed limit, and closing (or not) on none faster than
        that: where such an obstacle is now says nothing of where it will be when a
        vehicle gets there."""
        prm = self.params
        pos = self._pos
        reach = prm.replan_horizon_s * min(prm.max_speed_m_s, world.v_max_m_s)
        out = []
        for o in world_obstacles(world):
            speed = float(np.linalg.norm(o.velocity_ned_m_s))
            if speed >= prm.moving_m_s and len(pos):
                d = float(np.linalg.norm(pos - np.asarray(o.center_ned_m), axis=1).min())
                if d - o.radius_m > reach + speed * prm.replan_horizon_s:
                    continue
            out.append(o)
        return tuple(out)

    def _goal_blocked(self, goal: Array, world: World) -> bool:
        """Whether ``goal`` is nearer than min_clearance_m to an obstacle's surface now."""
        arr = obstacle_arrays(world_obstacles(world), self.params.track_margin_sigma)
        if not len(arr):
            return False
        return bool(arr.relative(goal)[1].min() < min(self.params.min_clearance_m,
                                                      world.d_safe_obstacle_m))

    # ------------------------------------------------------------------ planning
    def _replan(self, t_s: float, plan: _Plan, start: Array, world: World,
                grid: Grid | None) -> None:
        prm = self.params
        assert grid is not None
        plan.planned_at = t_s
        plan.seen = {o.obstacle_id: np.asarray(o.center_ned_m, dtype=float).copy()
                     for o in world.obstacles}
        self.replans += 1
        goals = [plan.goal] if plan is not self._centre or self._offsets is None \
            else [plan.goal + o for o in self._offsets]
        for k, g in enumerate(goals):
            if self._goal_blocked(g, world):
                plan.path, plan.ref = None, None
                who = plan.name if plan is not self._centre else self._names[k]
                plan.unreachable = (f"{who}: its goal lies within the safety distance of an "
                                    f"obstacle ({prm.min_clearance_m:g} m of its surface)")
                plan.no_path_since = min(plan.no_path_since, t_s)
                return
        cost, removed = self._costs(t_s, grid, world)
        path = find_path(grid, cost, removed, start, plan.goal, prm.planar, prm.escape_cost,
                         prm.climb_cost)
        if path is None:
            plan.path, plan.ref = None, None
            plan.unreachable = f"{plan.name}: A* found no path to the goal"
            plan.no_path_since = min(plan.no_path_since, t_s)
            return
        plan.unreachable = ""
        plan.no_path_since = math.inf
        plan.path = path
        v_max = min(prm.max_speed_m_s, world.v_max_m_s)
        ref = SplineReference(path, min(prm.average_speed_m_s, v_max), v_max, prm.accel_m_s2,
                              linear=True)
        if plan.ref is not None:  # keep the speed it had: no stop at every re-plan
            ref.start_speed_m_s = plan.ref.speed_at(plan.ref.progress_m)
        plan.ref = ref

    def _changed(self, plan: _Plan, world: World) -> bool:
        """Whether an obstacle appeared, went or moved by replan_move_m near enough to
        the plan's way over the next replan_horizon_s to matter: within its radius,
        d_safe_obstacle_m, its sweep and a cell or two of it."""
        prm = self.params
        now = {o.obstacle_id: o for o in world.obstacles}
        moved = [k for k in set(now) ^ set(plan.seen)]
        moved += [k for k in set(now) & set(plan.seen) if np.linalg.norm(
            np.asarray(now[k].center_ned_m) - plan.seen[k]) > prm.replan_move_m]
        if not moved:
            return False
        if plan.ref is None or plan.ref.length_m <= 0.0:
            return True
        ref = plan.ref
        ahead = ref.progress_m + prm.replan_horizon_s * ref.cruise_m_s
        way = ref.points_at(np.append(np.arange(ref.progress_m, min(ahead, ref.length_m),
                                                prm.resolution_m), min(ahead, ref.length_m)))
        for k in moved:
            o = now.get(k)
            reach = (world.d_safe_obstacle_m + prm.replan_move_m + 2.0 * prm.resolution_m
                     + (0.0 if o is None else o.radius_m + 2.0 * o.position_sigma_m
                        + float(np.linalg.norm(o.velocity_ned_m_s)) * prm.sweep_s))
            if o is None:
                reach += 10.0  # its size is gone with it: a generous reach
            for c in ([plan.seen[k]] if k in plan.seen else []) + (
                    [] if o is None else [np.asarray(o.center_ned_m, dtype=float)]):
                if float(np.linalg.norm(way - c, axis=1).min()) <= reach:
                    return True
        return False

    def _wants(self, t_s: float, plan: _Plan, world: World) -> bool:
        """Whether ``plan`` asks a re-plan now."""
        if plan.planned_at == -math.inf:
            return True
        due = t_s - plan.planned_at >= self.params.replan_period_s
        return due and (plan.ref is None or self._changed(plan, world))

    # ------------------------------------------------------------------ the tick
    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        if not self._ready:
            self.reset(fleet, world)
        prm = self.params
        if self._t_prev is not None and t_s > self._t_prev:
            self._dt = 0.8 * self._dt + 0.2 * (t_s - self._t_prev)
        dt = 0.0 if self._t_prev is None else max(0.0, t_s - self._t_prev)
        self._t_prev = t_s
        n_paths = (1 + fleet.n) if self._centre is not None else fleet.n
        self._budget = prm.max_replans_per_tick or max(
            1, math.ceil(n_paths * self._dt / prm.replan_period_s))
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        self._pos = pos[np.all(np.isfinite(pos), axis=1)]
        v_lim = min(prm.max_speed_m_s, world.v_max_m_s)
        unreachable: list[str] = []
        if self._centre is not None:
            out, detours = self._formation(t_s, dt, fleet, world, pos, unreachable)
        else:
            out, detours = self._vehicles(t_s, dt, fleet, world, pos, unreachable), 0
        held = passes = 0
        if prm.keep_apart:
            out, kept, passes = keep_apart(limit_speed(out, v_lim), fleet,
                                           world.d_safe_vehicle_m, prm.apart_braking_m_s2,
                                           prm.apart_response_s, prm.apart_gain,
                                           prm.apart_sidestep)
            held = int(np.count_nonzero(kept))
        out = finish(out, fleet, v_lim)
        self.last_cmd = out.copy()
        diag: dict[str, float | int | str | bool] = {
            "replans": self.replans, "replans_per_tick": self._budget, "detours": detours,
            "kept_apart": held, "apart_passes": passes, "avoiding": detours + held > 0}
        if unreachable:
            diag["unreachable"] = "; ".join(unreachable)
        return Setpoints(out, heading_yaw(out, prm.face_velocity), diag)

    def _schedule(self, t_s: float, world: World,
                  wants: list[tuple[_Plan, Array, Grid | None]]) -> None:
        """Re-plan the plans that ask it, at most the tick's budget: those with no way
        first, then the oldest."""
        wants.sort(key=lambda w: (w[0].ref is not None, w[0].planned_at))
        for plan, start, grid in wants[: self._budget]:
            self._replan(t_s, plan, start, world, grid)
        self._spent = min(len(wants), self._budget)

    def _vehicles(self, t_s: float, dt: float, fleet: FleetState, world: World, pos: Array,
                  unreachable: list[str]) -> Array:
        prm = self.params
        out = np.zeros((fleet.n, 3))
        ok = np.all(np.isfinite(pos), axis=1) & np.asarray(fleet.active, dtype=bool)
        self._schedule(t_s, world, [(p, pos[i], self._grids[i]) for i, p in enumerate(self._plans)
                             if ok[i] and self._wants(t_s, p, world)])
        for i, plan in enumerate(self._plans):
            if not ok[i]:
                continue
            if plan.ref is None:
                # no way: hold, and after unreachable_after_s of it say the goal is
                # unreachable (which ends the mission)
                if plan.unreachable and t_s - plan.no_path_since >= prm.unreachable_after_s:
                    unreachable.append(plan.unreachable)
                continue
            plan.ref.advance(dt, pos[i], prm.leash_m)
            out[i] = plan.ref.command(pos[i], prm.position_gain)
        return out

    def _formation(self, t_s: float, dt: float, fleet: FleetState, world: World, pos: Array,
                   unreachable: list[str]) -> tuple[Array, int]:
        prm = self.params
        centre, offs, grid = self._centre, self._offsets, self._grid
        assert centre is not None and offs is not None and grid is not None
        n = fleet.n
        out = np.zeros((n, 3))
        ok = np.all(np.isfinite(pos), axis=1) & np.asarray(fleet.active, dtype=bool)
        wants: list[tuple[_Plan, Array, Grid | None]] = []
        if self._wants(t_s, centre, world):
            here = centre.start if centre.ref is None else centre.ref.point(centre.ref.progress_m)
            wants.append((centre, here, grid))
        for i, d in enumerate(self._detours):
            if d is not None and ok[i] and self._wants(t_s, d, world):
                wants.append((d, pos[i], grid))
        self._schedule(t_s, world, wants)
        ref = centre.ref
        if ref is None:
            if centre.unreachable and t_s - centre.no_path_since >= prm.unreachable_after_s:
                unreachable.append(centre.unreachable)
            return out, 0
        # the formation waits for a vehicle behind its slot, unless the slot itself is
        # within a safety distance (it must move on past the obstacle)
        s = ref.progress_m
        arr = obstacle_arrays(world_obstacles(world), prm.track_margin_sigma)
        slots = ref.point(s) + offs
        counted = ok.copy()
        if len(arr):
            for k in np.flatnonzero(ok):
                counted[k] = bool(arr.relative(slots[k])[1].min() >= world.d_safe_obstacle_m)
        behind = [ref.behind_m(pos[i] - offs[i]) for i in np.flatnonzero(counted)]
        s0 = ref.progress_m
        ref.step(dt * leash_rate(behind, prm.leash_m))
        s = ref.progress_m
        nominal = ref.speed_at(s) * dt
        v_lim = min(prm.max_speed_m_s, world.v_max_m_s)
        centre.start = ref.point(s)
        v_ref = ref.tangent(s) * ref.speed_at(s)
        slots = ref.point(s) + offs
        cost, removed = self._costs(t_s, grid, world)
        detours = 0
        for i in range(n):
            if not ok[i]:
                continue
            d = self._detours[i]
            if d is not None and d.ref is not None and \
                    d.ref.length_m - d.ref.progress_m <= 0.05 * grid.res:
                self._detours[i] = d = None  # there: its slot again
            if d is None and self._spent < self._budget:
                target = self._detour_target(offs[i], pos[i], ref, cost, removed, grid)
                if target is not None:
                    d = _Plan(pos[i], target[0], f"{fleet.names[i]}'s detour")
                    d.rejoin = target[0] - offs[i]
                    self._detours[i] = d
                    self._replan(t_s, d, pos[i], world, grid)
                    self._spent += 1
            if d is not None:
                detours += 1
                if d.ref is None:
                    continue  # no way yet: hold, and the formation waits
                # along its detour as its slot goes along the formation's way, so that
                # both come to the rejoining point together: at the formation's pace,
                # and at its speed while the vehicle is behind its slot; once the slot
                # is past that point, at the formation's speed
                stride = 0.0
                if d.ref.behind_m(pos[i]) <= prm.leash_m:
                    lag = ref.behind_m(pos[i] - offs[i]) > 0.0
                    pace = nominal if lag else s - s0
                    rest = ref.nearest_s(d.rejoin, s0) - s0
                    left = d.ref.length_m - d.ref.progress_m
                    stride = (pace * max(1.0, left / rest) if rest > grid.res
                              else max(pace, nominal))
                    d.ref.progress_m = min(d.ref.length_m, d.ref.progress_m + stride)
                speed = min(stride / dt, v_lim) if dt > 0.0 else 0.0
                at = d.ref.progress_m
                out[i] = d.ref.tangent(at) * speed + prm.position_gain * (d.ref.point(at) - pos[i])
            else:
                out[i] = v_ref + prm.position_gain * (slots[i] - pos[i])
        return out, detours

    def _detour_target(self, off: Array, p: Array, ref: SplineReference, cost: Array,
                       removed: NDArray[np.bool_], grid: Grid
                       ) -> tuple[Array, float] | None:
        """Where a vehicle at ``p`` with slot offset ``off`` rejoins its slot when its
        way to the slot, or the slot's way over the next ``lookahead_s``, passes cells
        costlier than the centre's own there: the slot's first point beyond them (the
        final slot when there is none) and where that is on the formation's way; None
        when its way is clear."""
        step = 0.5 * grid.res
        s = ref.progress_m
        here = ref.point(s)
        look = max(self.params.lookahead_s * ref.cruise_m_s, 2.0 * grid.res)
        way = p + ((here + off) - p) * np.linspace(0.0, 1.0, max(
            2, int(math.ceil(float(np.linalg.norm(here + off - p)) / step)) + 1))[:, None]
        fw = flats(grid, way)
        fc = grid.flat(grid.index(here))
        bad_way = bool(removed[fw].any() or (cost[fw] > cost[fc] + 1e-9).any())
        ss = np.arange(s, ref.length_m + step, step)
        ss = np.minimum(ss, ref.length_m)
        ctr = ref.points_at(ss)
        fs, fcs = flats(grid, ctr + off), flats(grid, ctr)
        bad = removed[fs] | (cost[fs] > cost[fcs] + 1e-9)
        ahead = ss <= s + look
        if not bad_way and not bad[ahead].any():
            return None
        first = 0 if bad_way else int(np.argmax(bad & ahead))
        free = np.flatnonzero(~bad[first:])
        if not len(free):
            return ref.end + off, ref.length_m
        k = min(first + int(free[0]) + 2, len(ss) - 1)  # a cell past the stretch
        return ctr[k] + off, float(ss[k])
