"""What seed 004's planners share: the references the vehicles follow, the rule that
keeps them apart, and the obstacles (declared and tracked) as arrays.

**The references.** With per-vehicle goals, each vehicle gets a
:class:`~offboard.planning.reactive.reference.SplineReference` from where it is at
mission start through its own route. With a formation (``formation_offsets_ned_m`` and
a centre route), the fleet gets one reference, the formation's: from the centre the
vehicles start from (the mean of position minus offset) through the centre's
waypoints, and each vehicle's point on it is its slot, the reference's point plus its
offset. The formation's reference slows while a vehicle is more than half of
``leash_m`` behind its slot along the way, and waits while one is ``leash_m`` behind,
so the formation waits for a vehicle held back (going round an obstacle, giving way to
another); it does not wait for one whose slot lies within ``d_safe_obstacle_m`` of an
obstacle (that slot must move on past it). Timed routes are flown untimed
(the reference has its own speed profile). Each vehicle follows its point with the P
law ``v = v_ref + position_gain (p_ref - p)``; the method bends that, then the speed
limit (``max_speed_m_s`` and the world's ``v_max_m_s``) applies.

**Apart before formation** (``keep_apart``). Last, every command is held to what the
pair it forms with each neighbour can stop from before ``d_safe_vehicle_m``: the
closing speed ``c`` at which a pair at gap ``x = d - d_safe_vehicle_m`` still stops in
time after ``apart_response_s`` at ``apart_braking_m_s2``, ``c response + c^2 /
(2 braking) = x``. Two commanded vehicles share it: each keeps to the mean of the
pair's two commands along the line between them plus half of ``c`` (so a pair flying
side by side is not held at all, and a pair met head-on each gives up half of its
closing); against a vehicle that is not commanded, a vehicle takes all of ``c`` beyond
that vehicle's own motion. Inside ``d_safe_vehicle_m`` the pair is sent apart at
``apart_gain`` per metre inside. What is held back is turned to the vehicle's right of
the neighbour (``apart_sidestep``), so a pair met head-on passes left side to left
side instead of stopping. Neither the formation's pull to its slots nor a method's
avoidance brings two vehicles inside the distance: separation comes first. (The
safety layer, :mod:`offboard.safety`, filters the commands after the planner.)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix

from offboard.common.geometry import signed_distance_rows
from offboard.domain import FleetState, ObstacleEstimate, World
from offboard.planning.params import param
from offboard.planning.reactive.reference import SplineReference

__all__ = ["ReferenceParams", "References", "ReferenceFollower", "ObstacleArrays",
           "obstacle_arrays", "world_obstacles", "finish", "limit_speed", "slot_routes",
           "heading_yaw", "formation_offsets", "keep_apart", "closing_limit", "goal_safety",
           "pca_rows", "leash_rate", "formation_start", "passage_safety"]

Array = NDArray[np.float64]

APART_TOLERANCE_M_S = 0.05  # keep_apart stops once no pair closes faster than this too fast


@dataclass(frozen=True)
class ReferenceParams:
    """The reference and its following (seed 004: 7.5 m/s on average, 10 m/s at most),
    and the separation rule every command keeps."""

    average_speed_m_s: float = param(7.5, gt=0.0, le=30.0,
                                     doc="desired average speed along the reference (m/s)")
    max_speed_m_s: float = param(10.0, gt=0.0, le=30.0,
                                 doc="speed limit of the reference and of the command (m/s)")
    accel_m_s2: float = param(2.5, gt=0.0, le=20.0,
                              doc="the reference's acceleration and braking (m/s^2)")
    position_gain: float = param(1.0, ge=0.0, le=10.0,
                                 doc="P gain on the reference's position error (1/s)")
    leash_m: float = param(3.0, gt=0.0,
                           doc="the reference waits while a vehicle is this far behind its "
                               "point on it (m); a formation's, while any vehicle is")
    face_velocity: bool = param(
        True, doc="yaw to the direction of flight, where a forward sensor looks (seed 004's "
                  "180 deg front field of view); false: keep the heading")
    track_margin_sigma: float = param(2.0, ge=0.0,
                                      doc="a track's radius grows by this many sigmas")
    keep_apart: bool = param(True, doc="hold every command to a closing speed from which "
                                       "each pair of vehicles stops before d_safe_vehicle_m "
                                       "(false: the method's command as it is)")
    apart_braking_m_s2: float = param(2.0, gt=0.0, le=20.0,
                                      doc="deceleration a pair is given to stop (m/s^2)")
    apart_response_s: float = param(0.8, ge=0.0, le=5.0,
                                    doc="time before the pair brakes: latency and the "
                                        "velocity loop's lag (s)")
    apart_gain: float = param(1.0, gt=0.0, le=10.0,
                              doc="inside d_safe_vehicle_m, a pair is sent apart at this "
                                  "rate per metre inside (1/s)")
    apart_sidestep: float = param(1.0, ge=0.0, le=2.0,
                                  doc="share of the closing speed held back that is turned "
                                      "to the vehicle's right of its neighbour")
    goal_floor_m: float = param(
        1.5, ge=0.0, doc="a goal nearer than d_safe_obstacle_m to a static obstacle's "
                         "surface is reached: that obstacle's safety distance shrinks to "
                         "the goal's clearance less goal_margin_m, not below this (m); a "
                         "goal nearer than this keeps d_safe_obstacle_m")
    goal_margin_m: float = param(0.5, ge=0.0, doc="see goal_floor_m (m)")


def slot_routes(fleet: FleetState, world: World) -> list[Array]:
    """Each vehicle's points: where it is now, then its route's waypoints."""
    pos = np.asarray(fleet.pos_ned_m, dtype=float)
    goal = world.goal
    out = []
    for i in range(fleet.n):
        if goal.centre is not None:
            off = (np.zeros(3) if world.formation_offsets_ned_m is None
                   else np.asarray(world.formation_offsets_ned_m, dtype=float)[i])
            wps = np.asarray(goal.centre.waypoints_ned_m, dtype=float).reshape(-1, 3) + off
        else:
            assert goal.vehicles is not None
            wps = np.asarray(goal.vehicles[i].waypoints_ned_m, dtype=float).reshape(-1, 3)
        out.append(np.vstack([pos[i], wps]))
    return out


def formation_offsets(world: World, n: int) -> Array | None:
    """(N, 3) the slots' offsets from the formation's centre, or None when the mission
    has no formation (per-vehicle goals)."""
    off = world.formation_offsets_ned_m
    if off is None or world.goal.centre is None:
        return None
    arr = np.asarray(off, dtype=float).reshape(-1, 3)
    return arr if len(arr) == n else None


def leash_rate(behind_m: list[float], leash_m: float) -> float:
    """The share of its speed at which a formation's reference moves on while its
    vehicles are ``behind_m`` behind their slots: all of it up to half the leash, none
    from the leash on, linearly between (a formation slowed, not stopped and started)."""
    worst = max(behind_m, default=0.0)
    return float(np.clip((leash_m - worst) / (0.5 * leash_m), 0.0, 1.0))


def formation_start(pos: Array, offsets: Array) -> Array:
    """The centre the vehicles at ``pos`` start from: the mean of position minus offset
    (the centre that puts the slots nearest the vehicles); the offsets' mean where no
    position is known."""
    ok = np.all(np.isfinite(pos), axis=1)
    if not ok.any():
        return np.zeros(3)
    return np.asarray(np.mean(pos[ok] - offsets[ok], axis=0), dtype=float)


class References:
    """The references of a fleet, advanced each tick: one per vehicle, or the
    formation's one (``centre``) with a slot per vehicle."""

    def __init__(self, params: ReferenceParams) -> None:
        self.params = params
        self.refs: list[SplineReference] = []  # per-vehicle goals: one each
        self.centre: SplineReference | None = None  # a formation: its centre's
        self.offsets: Array | None = None
        self.goals = np.zeros((0, 3))
        self._t_prev: float | None = None

    def reset(self, fleet: FleetState, world: World) -> None:
        p = self.params
        v_max = min(p.max_speed_m_s, world.v_max_m_s)
        avg = min(p.average_speed_m_s, v_max)
        self.offsets = formation_offsets(world, fleet.n)
        if self.offsets is not None:
            assert world.goal.centre is not None
            pos = np.asarray(fleet.pos_ned_m, dtype=float)
            wps = np.asarray(world.goal.centre.waypoints_ned_m, dtype=float).reshape(-1, 3)
            self.centre = SplineReference(np.vstack([formation_start(pos, self.offsets), wps]),
                                          avg, v_max, p.accel_m_s2)
            self.refs = []
            self.goals = wps[-1] + self.offsets
        else:
            routes = slot_routes(fleet, world)
            self.centre = None
            self.refs = [SplineReference(r, avg, v_max, p.accel_m_s2) for r in routes]
            self.goals = np.array([r[-1] for r in routes])
        self._t_prev = None

    def points(self) -> Array:
        """(N, 3) each vehicle's point on its reference now (a formation: its slot)."""
        if self.centre is not None:
            assert self.offsets is not None
            return self.centre.point(self.centre.progress_m) + self.offsets
        return np.array([r.point(r.progress_m) for r in self.refs]).reshape(-1, 3)

    def blocked_slots(self, world: World, sigmas: float = 0.0) -> NDArray[np.bool_]:
        """(N,) whose point on the reference lies within ``d_safe_obstacle_m`` of an
        obstacle's surface (or a no-fly zone's)."""
        pts = self.points()
        arr = obstacle_arrays(world_obstacles(world), sigmas)
        out = np.zeros(len(pts), dtype=bool)
        if not len(arr):
            return out
        for i, p in enumerate(pts):
            out[i] = bool(arr.relative(p)[1].min() < world.d_safe_obstacle_m)
        return out

    def command(self, t_s: float, fleet: FleetState, world: World | None = None) -> Array:
        """(N, 3) reference-following velocities at ``t_s`` (progress advanced first).
        With ``world``, a reference does not wait for a vehicle whose point on it (its
        slot) lies within ``d_safe_obstacle_m`` of an obstacle: the point must move on
        past the obstacle, or the vehicle, held off, circles or librates by it."""
        dt = 0.0 if self._t_prev is None else max(0.0, t_s - self._t_prev)
        self._t_prev = t_s
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        out = np.zeros((fleet.n, 3))
        kp = self.params.position_gain
        ok = np.all(np.isfinite(pos), axis=1)
        if self.centre is not None:
            assert self.offsets is not None
            ref = self.centre
            counted = ok & np.asarray(fleet.active, dtype=bool)
            if world is not None:
                counted &= ~self.blocked_slots(world)
            behind = [ref.behind_m(pos[i] - self.offsets[i]) for i in np.flatnonzero(counted)]
            ref.step(dt * leash_rate(behind, self.params.leash_m))
            s = ref.progress_m
            v_ref = ref.tangent(s) * ref.speed_at(s)
            slots = ref.point(s) + self.offsets
            out[ok] = v_ref + kp * (slots[ok] - pos[ok])
            return out
        blocked = (self.blocked_slots(world) if world is not None
                   else np.zeros(len(self.refs), dtype=bool))
        for i, ref in enumerate(self.refs):
            if not ok[i]:
                continue
            if blocked[i]:
                ref.step(dt)
            else:
                ref.advance(dt, pos[i], self.params.leash_m)
            out[i] = ref.command(pos[i], kp)
        return out


class ReferenceFollower:
    """What the reflexive planners share: their parameters, the references, the desired
    (reference) velocity of a tick, which each then bends, and the separation rule."""

    def __init__(self, params: ReferenceParams) -> None:
        self.params = params
        self.refs = References(params)
        self._ready = False
        self.last_cmd: Array | None = None  # what each vehicle was sent at the last tick
        self.apart_passes = 0  # keep_apart's passes at the last tick

    def reset(self, fleet: FleetState, world: World) -> None:
        self.refs.reset(fleet, world)
        self._ready = True
        self.last_cmd = None

    def desired(self, t_s: float, fleet: FleetState, world: World) -> tuple[Array, float]:
        """(N, 3) reference velocities at ``t_s`` within the speed limit, and the limit."""
        if not self._ready:
            self.reset(fleet, world)
        v_lim = min(self.params.max_speed_m_s, world.v_max_m_s)
        return limit_speed(self.refs.command(t_s, fleet, world), v_lim), v_lim

    def others_velocity(self, fleet: FleetState, v_des: Array) -> Array:
        """(N, 3) each vehicle's velocity as another vehicle reckons with it: what it
        was sent at the last tick if it is commanded (at the first tick, its reference
        velocity ``v_des``), else the velocity it flies."""
        vel = np.nan_to_num(np.asarray(fleet.vel_ned_m_s, dtype=float))
        act = np.asarray(fleet.active, dtype=bool)
        sent = v_des if self.last_cmd is None or self.last_cmd.shape != vel.shape \
            else self.last_cmd
        return np.where(act[:, None], sent, vel)

    def finish(self, out: Array, fleet: FleetState, v_lim: float,
               world: World | None = None) -> tuple[Array, int]:
        """The method's (N, 3) commands within the speed limit, kept apart (with
        ``world``'s ``d_safe_vehicle_m``, when ``keep_apart``), idle vehicles at zero;
        and how many vehicles the separation rule held back."""
        prm = self.params
        held = 0
        if world is not None and prm.keep_apart:
            out, kept, self.apart_passes = keep_apart(
                limit_speed(out, v_lim), fleet, world.d_safe_vehicle_m, prm.apart_braking_m_s2,
                prm.apart_response_s, prm.apart_gain, prm.apart_sidestep)
            held = int(np.count_nonzero(kept))
        out = finish(out, fleet, v_lim)
        self.last_cmd = out.copy()
        return out, held


def finish(out: Array, fleet: FleetState, v_lim: float) -> Array:
    """A method's (N, 3) commands within the speed limit; idle vehicles get zero. (The
    safety layer, :mod:`offboard.safety`, filters them after the planner.)"""
    out = limit_speed(out, v_lim)
    out[~np.asarray(fleet.active, dtype=bool)] = 0.0
    return out


def pca_rows(r: Array, c: Array) -> tuple[Array, Array]:
    """Seed 004's closest approach (equations 5-8, the geometric method's ``pca``) for
    (M, 3) rows of relative positions ``r`` and velocities ``c``: (M,) tau (-inf
    without relative motion) and (M, 3) miss distance vectors."""
    cc = np.einsum("ij,ij->i", c, c)
    moving = cc >= 1e-12
    tau = np.where(moving, -np.einsum("ij,ij->i", r, c) / np.where(moving, cc, 1.0), -np.inf)
    r_m = r + c * np.where(moving, tau, 0.0)[:, None]
    return tau, r_m


def closing_limit(gap_m: Array, braking_m_s2: float, response_s: float,
                  gain: float) -> Array:
    """The closing speed from which a pair at ``gap_m`` beyond its distance still stops
    in time, ``c response + c^2 / (2 braking) = gap``; inside (gap < 0), the opening
    speed asked, as a negative closing speed ``gain * gap``."""
    g = np.asarray(gap_m, dtype=float)
    a, tau = braking_m_s2, response_s
    with np.errstate(invalid="ignore"):
        c = a * (np.sqrt(tau * tau + 2.0 * np.maximum(g, 0.0) / a) - tau)
    return np.where(g > 0.0, c, gain * g)


def keep_apart(cmd: Array, fleet: FleetState, d_safe_m: float, braking_m_s2: float,
               response_s: float, gain: float, sidestep: float
               ) -> tuple[Array, NDArray[np.bool_], int]:
    """(N, 3) ``cmd`` with no pair of vehicles closing faster than its
    :func:`closing_limit` at ``d_safe_m``, (N,) which were changed, and the number of
    passes it took. Each pass corrects every pair that closes too fast, a commanded pair
    half each, a pair with a vehicle that is not commanded (its own motion kept) all on
    the other, each vehicle by the mean of its pairs' corrections; the passes go on
    until none closes more than :data:`APART_TOLERANCE_M_S` too fast, at most ``10 + 2 k`` of them for ``k`` pairs of one
    vehicle (a crowd takes more than a pair). Before them, what a pair closes too fast
    is partly turned to each vehicle's right of the other (``sidestep``)."""
    n = len(cmd)
    out = np.array(cmd, dtype=float)
    changed = np.zeros(n, dtype=bool)
    if n < 2:
        return out, changed, 0
    pos = np.asarray(fleet.pos_ned_m, dtype=float)
    act = np.asarray(fleet.active, dtype=bool)
    vel = np.nan_to_num(np.asarray(fleet.vel_ned_m_s, dtype=float))
    ok = np.all(np.isfinite(pos), axis=1)
    u = np.where(act[:, None], out, vel)  # a vehicle not commanded keeps its motion
    vmax = float(np.linalg.norm(u, axis=1).max())
    ii, jj = np.triu_indices(n, 1)
    keep = ok[ii] & ok[jj] & (act[ii] | act[jj])
    ii, jj = ii[keep], jj[keep]
    rel = pos[jj] - pos[ii]
    dist = np.linalg.norm(rel, axis=1)
    c = closing_limit(dist - d_safe_m, braking_m_s2, response_s, gain)
    near = c < 2.0 * (1.0 + sidestep) * vmax + 1e-9  # others cannot close too fast
    ii, jj, rel, dist, c = ii[near], jj[near], rel[near], dist[near], c[near]
    if not len(ii):
        return out, changed, 0
    e = rel / np.maximum(dist, 1e-6)[:, None]
    both = act[ii] & act[jj]
    wi = np.where(both, 0.5, act[ii].astype(float))
    wj = np.where(both, 0.5, act[jj].astype(float))
    per = np.bincount(ii, minlength=n) + np.bincount(jj, minlength=n)
    passes = 10 + 2 * int(per.max())

    def closing(v: Array) -> Array:
        return np.einsum("ij,ij->i", v[ii] - v[jj], e)

    if sidestep > 0.0:
        excess = np.maximum(closing(u) - c, 0.0)
        right = np.column_stack([-e[:, 1], e[:, 0], np.zeros(len(e))])
        nr = np.linalg.norm(right, axis=1, keepdims=True)
        right = np.where(nr > 1e-6, right / np.maximum(nr, 1e-6), 0.0)
        turn = np.zeros((n, 3))
        np.add.at(turn, ii, (sidestep * wi * excess)[:, None] * right)
        np.add.at(turn, jj, -(sidestep * wj * excess)[:, None] * right)
        u = u + turn
    # each pair's correction goes to its two vehicles: -wi e to i, +wj e to j
    p = len(ii)
    spread = csr_matrix((np.concatenate([-wi, wj]), (np.concatenate([ii, jj]),
                                                     np.concatenate([np.arange(p)] * 2))),
                        shape=(n, p))
    takes = abs(spread).sign()
    used = 0
    while used < passes:
        over = np.maximum(closing(u) - c, 0.0)
        if not (over > APART_TOLERANCE_M_S).any():
            break
        used += 1
        count = np.asarray(takes @ (over > 0.0).astype(float)).ravel()
        u = u + (spread @ (over[:, None] * e)) / np.maximum(count, 1.0)[:, None]
    out = np.where(act[:, None], u, out)
    changed = np.linalg.norm(out - cmd, axis=1) > 1e-6
    return out, changed, used


@dataclass(frozen=True)
class ObstacleArrays:
    """The world's obstacles as arrays: centres (M, 3), velocities (M, 3), radii (M,),
    cylinder flags (M,) and tops (M,; NED down of a cylinder's top, -inf for a sphere)."""

    centre: Array
    velocity: Array
    radius: Array
    cylinder: NDArray[np.bool_]
    top: Array

    def __len__(self) -> int:
        return len(self.radius)

    @cached_property
    def rows(self) -> Array:
        """(M, 3) the bodies as :func:`offboard.common.geometry.signed_distance_rows`
        reads them: (is a sphere, radius, top)."""
        return np.column_stack([np.where(self.cylinder, 0.0, 1.0), self.radius, self.top])

    def relative(self, p: Array) -> tuple[Array, Array]:
        """(M, 3) vectors from ``p`` to each obstacle's nearest axis point (a cylinder's
        axis at p's height, clamped to its top) and (M,) signed distances to the surfaces
        (:func:`offboard.common.geometry.signed_distance_rows`: above a cylinder's top,
        to its top disc or its rim)."""
        rel = self.centre - p
        cyl = self.cylinder
        if cyl.any():
            z = np.where(p[2] < self.top, self.top, p[2])  # above the top: to the top
            rel[cyl, 2] = z[cyl] - p[2]
        dist = signed_distance_rows(np.reshape(p, (1, 3)), self.centre, self.rows)[0][0]
        return rel, dist


def goal_safety(arr: ObstacleArrays, goals: Array, d_safe_m: float, floor_m: float,
                margin_m: float, static_m_s: float = 1.5) -> Array:
    """(N, M) the safety distance each vehicle keeps from each obstacle's surface:
    ``d_safe_m``, or, for a static obstacle (slower than ``static_m_s``: a track's
    velocity drifts) within ``d_safe_m + margin_m`` of the vehicle's goal, the goal's
    clearance less ``margin_m``, not below ``floor_m``. A goal nearer than ``floor_m``
    keeps ``d_safe_m``: it cannot be reached at a safe distance."""
    out = np.full((len(goals), len(arr)), float(d_safe_m))
    if not len(arr):
        return out
    static = np.linalg.norm(arr.velocity, axis=1) < static_m_s
    for i, g in enumerate(np.asarray(goals, dtype=float)):
        if not np.all(np.isfinite(g)):
            continue
        _, clear = arr.relative(g)
        relax = static & (clear < d_safe_m + margin_m) & (clear >= floor_m)
        out[i, relax] = np.clip(clear[relax] - margin_m, floor_m, d_safe_m)
    return out


def passage_safety(arr: ObstacleArrays, d_safe_m: float, floor_m: float, margin_m: float,
                   static_m_s: float = 1.5) -> Array:
    """(M,) each obstacle's safety distance from its surface: ``d_safe_m``, or, where two
    static obstacles leave a passage narrower than twice that between their surfaces
    (horizontally when one is a cylinder), half the passage less ``margin_m``, not below
    ``floor_m``. A passage narrower than ``2 (floor_m + margin_m)`` is none (obstacles
    side by side, a wall), and its obstacles keep what they have."""
    out = np.full(len(arr), float(d_safe_m))
    static = np.flatnonzero(np.linalg.norm(arr.velocity, axis=1) < static_m_s)
    for k, a in enumerate(static):
        for b in static[k + 1:]:
            d = arr.centre[b] - arr.centre[a]
            if arr.cylinder[a] or arr.cylinder[b]:
                d = d * np.array([1.0, 1.0, 0.0])
            gap = float(np.linalg.norm(d)) - arr.radius[a] - arr.radius[b]
            if 2.0 * (floor_m + margin_m) <= gap < 2.0 * (d_safe_m + margin_m):
                r = min(max(0.5 * gap - margin_m, floor_m), d_safe_m)
                out[a], out[b] = min(out[a], r), min(out[b], r)
    return out


def world_obstacles(world: World) -> tuple[ObstacleEstimate, ...]:
    """The world's obstacles (declared and tracks) and its no-fly zones, as obstacles
    (a zone is a static column: these planners keep out of it as out of an obstacle)."""
    zones = tuple(ObstacleEstimate(z.zone_id, "cylinder",
                                   np.array([z.center_ne_m[0], z.center_ne_m[1], 0.0]),
                                   z.radius_m, np.zeros(3), z.height_m)
                  for z in world.no_fly_zones)
    return tuple(world.obstacles) + zones


def obstacle_arrays(obstacles: tuple[ObstacleEstimate, ...], inflate_sigma: float = 0.0
                    ) -> ObstacleArrays:
    n = len(obstacles)
    if n == 0:
        z = np.zeros((0, 3))
        return ObstacleArrays(z, z.copy(), np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0))
    centre = np.array([o.center_ned_m for o in obstacles], dtype=float)
    vel = np.array([o.velocity_ned_m_s for o in obstacles], dtype=float)
    radius = np.array([o.radius_m + inflate_sigma * o.position_sigma_m for o in obstacles])
    cyl = np.array([o.kind == "cylinder" for o in obstacles])
    # a cylinder stands on the ground (down 0) and is height_m tall
    top = np.where(cyl, -np.array([o.height_m for o in obstacles], dtype=float), -np.inf)
    return ObstacleArrays(centre, vel, radius, cyl, top)


def limit_speed(v: Array, v_max: float) -> Array:
    """Each row scaled down to ``v_max`` where it is faster."""
    n = np.linalg.norm(v, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(n > v_max, v_max / np.maximum(n, 1e-12), 1.0)
    return v * scale


def heading_yaw(v: Array, face: bool, min_speed_m_s: float = 0.5) -> Array:
    """(N,) yaw setpoints: the horizontal direction of ``v`` where it is faster than
    ``min_speed_m_s`` and ``face`` is set, else NaN (keep the heading)."""
    yaw = np.full(len(v), np.nan)
    if face:
        fast = np.hypot(v[:, 0], v[:, 1]) > min_speed_m_s
        yaw[fast] = np.arctan2(v[fast, 1], v[fast, 0])
    return yaw
