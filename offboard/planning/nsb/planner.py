"""The NSB planner of seed 002 (:class:`NsbPlanner`, :class:`NsbParams`): the reference
integrated, the obstacles and their rows' d_safe, the virtual leader and its path, the
tasks fused under the neighbour rule, and the command sent."""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from offboard.common.geometry import NoFlyZone, nearest_points
from offboard.domain import FleetState, ObstacleEstimate, Route, Setpoints, World
from offboard.planning.gridpath import carrot, level_path, load_search
from offboard.planning.nsb.algebra import (
    _EYE3,
    _UP_NED,
    RCOND,
    Array,
    Task,
    fuse,
    fuse_terms,
    saturate,
    saturate_priority,
)
from offboard.planning.nsb.pairs import (
    NeighbourPairs,
    neighbour_pairs,
    pair_floor,
    pair_reach_m,
    saturate_groups,
)
from offboard.planning.nsb.reciprocal import _EMPTY_KEYS, _load_kernels, reciprocal_avoidance
from offboard.planning.nsb.solver import DEFAULT_SOLVER, LeastDistanceSolver
from offboard.planning.nsb.tasks import (
    _obstacle_task,
    avoidance_task,
    formation_task,
    goal_task,
    leader_velocity,
    lower_id_rule,
    timed_leader,
)
from offboard.planning.params import param
from offboard.planning.reactive.common import heading_yaw

__all__ = ["NsbParams", "NsbPlanner"]

_STATIC_M_S = 0.5  # a slower obstacle is in the leader's path's grid (a faster one passes)


@dataclass(frozen=True)
class NsbParams:
    """Gains of seed 002 (defaults are its simulation values); ``v_max`` comes from World.

    ``integrate_reference`` (default): as seed 002 says, the NSB velocity "is then
    integrated and processed through a PID controller". The tasks act on a kinematic
    reference p_ref (p_ref += v_NSB dt), and the vehicle is sent
    ``v_NSB + tracking_gain (p_ref - p)``, so the seed's gains (lambda_f = 5) act on the
    reference and not through the autopilot's velocity-loop lag, which they would
    destabilise. p_ref is kept within ``reference_leash_m`` of the vehicle. With
    ``integrate_reference = False`` the tasks act on the measured positions directly.

    ``avoid_closer_position`` (default, with ``integrate_reference``): each neighbour row
    takes its distance and direction from the closer of the reference pair and the
    vehicle pair. On the references alone, a vehicle that lagged its reference by up
    to the leash came within 0.97-0.99 m of a neighbour whose reference was 2 m away
    (20 vehicles, d_safe_vehicle 2 m); with the closer pair it keeps about 1.3 m.
    Obstacle rows stay on the references: the same rule there made seed 002's mission
    2-3 s longer and its formation error after the obstacles larger (0.68 and 0.74 m
    against 0.30 and 0.66 m over two flights each), for no more clearance (4.0 m).

    ``neighbour_rule``: ``'reciprocal'`` (default) or seed 002's ``'lower_id'`` (see the
    module docstring). The reciprocal rule's closing-speed limit lets a pair close at
    ``c`` where ``c (reaction_s + 1/lambda_o) + c^2 / (4 braking_m_s2) = D - d_safe``: each
    vehicle brakes at ``braking_m_s2`` after ``reaction_s + 1/lambda_o``. The defaults,
    2 m/s^2 of the ~6.9 m/s^2 a 35 deg tilt allows and 1 s, come from flights with the
    bundled simulator, whose velocity loop follows a new setpoint in about 0.55 s: eight
    vehicles on a 10 m circle, each flying to another's place (five random orders) at
    5 m/s, d_safe_vehicle 2.5 m, came as close as 1.79-2.79 m with reaction_s 0.3 s,
    2.01-3.01 m with 0.6 s and 2.46-3.55 m with 1 s, all with braking_m_s2 2 (mission
    times 10.9-13.1 s with 0.3 s, 13.7-16.7 s with 1 s; lockstep, one flight each).
    ``sidestep_gain`` scales the roundabout turn (0: none); there is no turn in a
    formation. ``feedforward_neighbour_velocity`` belongs to the lower-ID rule; the
    reciprocal rule's pair rows hold no velocity. With the reciprocal rule,
    ``avoid_closer_position`` holds both the reference pair and the vehicle pair (under
    the velocities the vehicles are sent) to the pair law.
    """

    lambda_o: float = param(5.0, gt=0.0, doc="avoidance gain (1/s), seed 002's lambda_o")
    lambda_f: float = param(5.0, gt=0.0, doc="formation gain (1/s), seed 002's lambda_f")
    r_d_m: float = param(1.0, gt=0.0, doc="goal-gain smoothing radius r_d (m)")
    leader_wait_error_m: float = param(
        1.5, gt=0.0, doc="formation error at which the virtual leader runs at half speed (m)")
    tracking_gain: float = param(1.0, gt=0.0,
                                 doc="gain on the reference error, v += k (p_ref - p) (1/s)")
    reference_leash_m: float = param(2.0, gt=0.0,
                                     doc="how far the reference may lead its vehicle (m)")
    integrate_reference: bool = param(True, doc="tasks act on an integrated reference")
    rcond: float = param(RCOND, gt=0.0, doc="relative cut-off of the pseudo-inverses")
    saturation: Literal["scale", "priority"] = param(
        "scale", doc="'scale' the whole velocity to v_max, or keep the avoidance part "
                     "('priority')")
    stacked_projectors: bool = param(
        False, doc="augmented projector N([J_1; J_2]) instead of the nested product")
    feedforward_obstacle_velocity: bool = param(
        True, doc="add J v_obs to a moving obstacle's row")
    feedforward_neighbour_velocity: bool = param(
        True, doc="add J v_j to a neighbour's row (lower-ID rule)")
    avoid_closer_position: bool = param(
        True, doc="neighbour rows act on the vehicles' positions too: the closer of the "
                  "reference and vehicle pairs (lower-ID rule), both (reciprocal rule)")
    neighbour_rule: Literal["reciprocal", "lower_id"] = param(
        "reciprocal", doc="'reciprocal': a pair's distance is one task shared by both "
                          "vehicles; 'lower_id': seed 002's rule, drone i avoids j < i")
    braking_m_s2: float = param(
        2.0, gt=0.0, le=20.0,
        doc="deceleration each vehicle is allowed when closing on a neighbour, which sets "
            "how early a pair's row comes on (m/s^2; reciprocal rule)")
    reaction_s: float = param(
        1.0, ge=0.0, le=5.0,
        doc="time a vehicle takes to follow a new velocity, added to 1/lambda_o in the "
            "closing-speed limit (s; reciprocal rule)")
    track_as_column: bool = param(
        True, doc="avoid a sensor track as a column from the ground up to its top, so "
                  "that a track above a vehicle never pushes it down into the ground")
    track_margin_sigma: float = param(
        2.0, ge=0.0, le=10.0,
        doc="a sensor track's radius grows by this many standard deviations of its "
            "position (the largest), so an uncertain track is given more room")
    face_velocity: bool = param(
        False, doc="yaw to the direction of flight, where a forward sensor looks (seed "
                   "004's 180 deg field of view); false: keep the heading (seed 002)")
    project_slots: bool = param(
        True, doc="a formation slot inside an obstacle's row is moved out to its d_safe: the "
                  "vehicle goes round to it instead of pressing on the row (false: seed 002)")
    leader_path: bool = param(
        True, doc="the virtual leader flies round the static obstacles on a grid path "
                  "(false: straight to its waypoint, seed 002)")
    leader_clearance_m: float = param(
        1.6, ge=0.0, le=50.0, doc="the leader's path keeps this far from every surface (m)")
    leader_lookahead_m: float = param(3.0, gt=0.0, le=50.0,
                                      doc="the leader heads this far along its path (m)")
    leader_min_speed_fraction: float = param(
        0.25, ge=0.0, le=1.0,
        doc="the leader never waits below this share of its speed: one vehicle held by "
            "an obstacle does not stop the formation (0: seed 002, it waits)")
    leader_replan_s: float = param(1.0, gt=0.0, le=60.0,
                                   doc="the leader's path is planned again at most this often "
                                       "when the static obstacles change (s)")
    goal_aware_d_safe: bool = param(
        True, doc="an obstacle's row comes on no farther out than the vehicle's goal is "
                  "from it (false: d_safe_obstacle_m for every row, as seed 002)")
    sidestep_gain: float = param(
        1.0, ge=0.0, le=2.0,
        doc="share of a pair's blocked closing rate turned to the right (roundabout; "
            "reciprocal rule)")

    def __post_init__(self) -> None:
        for name in ("lambda_o", "lambda_f", "r_d_m", "leader_wait_error_m", "rcond",
                     "tracking_gain", "reference_leash_m", "braking_m_s2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"NsbParams.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.sidestep_gain >= 0.0:
            raise ValueError(f"NsbParams.sidestep_gain must be >= 0, got {self.sidestep_gain!r}")
        if self.neighbour_rule not in ("reciprocal", "lower_id"):
            raise ValueError(f"NsbParams.neighbour_rule must be 'reciprocal' or 'lower_id', "
                             f"got {self.neighbour_rule!r}")
        if self.saturation not in ("scale", "priority"):
            raise ValueError(f"NsbParams.saturation must be 'scale' or 'priority', "
                             f"got {self.saturation!r}")


class NsbPlanner:
    """Seed 002's NSB planner behind the :class:`~offboard.planning.base.Planner` protocol.

    With a formation, the state between ticks is the virtual leader
    (``leader_pos_ned_m``, ``leader_vel_ned_m_s``), the waypoint it flies to and the last
    tick time. ``reset`` puts the leader at ``mean_i(p_i - d_f,i)`` over active vehicles
    and takes ``fleet.t_s`` as mission start, the origin of the routes' ``times_s``.
    Untimed routes: the leader flies to each waypoint in turn (switching within
    ``goal.radius_m``) with the goal law, slowed while the fleet is off its slots, and is
    integrated with the tick's dt (explicit Euler; dt = 0 on the first tick). Timed
    routes: the leader is the piecewise-linear path through (mission start, reset
    point) and the waypoints, clamped at the last one; it does not wait for the fleet.

    Without a formation (a route per vehicle), the formation task is left out: the
    tasks are avoidance, then each vehicle's own goal law towards its current waypoint
    (switching within ``goal.radius_m``), or its timed path.

    Yaw setpoints are NaN (keep heading); inactive vehicles get zero.
    """

    name = "nsb"

    def __init__(self, params: NsbParams | None = None,
                 solver: LeastDistanceSolver = DEFAULT_SOLVER) -> None:
        """``solver``: the least-distance backend of the reciprocal rule
        (:mod:`~offboard.planning.nsb.solver`)."""
        self.params = params if params is not None else NsbParams()
        self.solver = solver
        if self.params.neighbour_rule == "reciprocal":
            _load_kernels()  # now, not at the first tick whose rows break
        if self.params.leader_path:
            load_search()  # the leader's path search, compiled now, not in a tick
        self.leader_pos_ned_m = np.zeros(3)
        self.leader_vel_ned_m_s = np.zeros(3)
        self.waypoint_index = 0
        self._t_prev_s: float | None = None
        self._t0_s = 0.0
        self._path: tuple[Array, Array] | None = None
        self._vehicle_paths: list[tuple[Array, Array] | None] = []
        self._vehicle_wp: NDArray[np.int_] = np.zeros(0, dtype=int)
        self._ready = False
        self.reference_ned_m: Array = np.zeros((0, 3))
        self._reference_vel: Array = np.zeros((0, 3))
        self._binding_keys: NDArray[np.int64] = _EMPTY_KEYS
        self._goal_pts: Array | None = None  # (N, 3) each vehicle's final goal point
        self._lpath: Array | None = None  # the leader's way round the static obstacles
        self._lpath_key: object = None
        self._lpath_t = -math.inf

    # -- Planner protocol ----------------------------------------------------------------

    def reset(self, fleet: FleetState, world: World) -> None:
        act = np.asarray(fleet.active, dtype=bool)
        sel = act if act.any() else np.ones_like(act)
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        self._t_prev_s = None
        self._t0_s = float(fleet.t_s)
        self.leader_vel_ned_m_s = np.zeros(3)
        self.waypoint_index = 0
        goal = world.goal
        if goal.centre is not None:
            offsets = self._offsets(fleet, world)
            self.leader_pos_ned_m = np.mean(pos[sel] - offsets[sel], axis=0)
            self._path = _timed_path(goal.centre, self.leader_pos_ned_m)
            self._vehicle_paths = []
        else:
            assert goal.vehicles is not None
            if len(goal.vehicles) != fleet.n:
                raise ValueError(f"world.goal has {len(goal.vehicles)} routes for "
                                 f"{fleet.n} vehicles")
            self.leader_pos_ned_m = np.mean(pos[sel], axis=0)
            self._path = None
            self._vehicle_paths = [_timed_path(r, pos[i]) for i, r in enumerate(goal.vehicles)]
        self._vehicle_wp = np.zeros(fleet.n, dtype=int)
        self._lpath, self._lpath_key, self._lpath_t = None, None, -math.inf
        offs = world.formation_offsets_ned_m
        self._goal_pts = goal.final_slots_ned_m(None if offs is None else np.asarray(offs))
        self.reference_ned_m = pos.copy()
        self._reference_vel = np.zeros_like(self.reference_ned_m)
        self._binding_keys = _EMPTY_KEYS
        self._ready = True
        # the rows that bind at the start, found now (a copy plans the first tick) so that
        # the first tick starts from them as every later one does: from nothing, a large
        # fleet's first solution takes several times a tick's
        trial = copy.deepcopy(self)
        trial.plan(fleet.t_s, fleet, world)
        self._binding_keys = trial._binding_keys

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        if not self._ready:
            self.reset(fleet, world)
        prm = self.params
        v_max = float(world.v_max_m_s)
        measured = np.asarray(fleet.pos_ned_m, dtype=float)
        act = np.asarray(fleet.active, dtype=bool)
        n = measured.shape[0]

        dt = 0.0 if self._t_prev_s is None else max(float(t_s) - self._t_prev_s, 0.0)
        self._t_prev_s = float(t_s)
        if prm.integrate_reference:
            if self.reference_ned_m.shape != measured.shape:
                self.reference_ned_m = measured.copy()
                self._reference_vel = np.zeros_like(measured)
            # p_ref += v_NSB dt, with last tick's NSB velocity over this tick's dt
            ref = self.reference_ned_m + self._reference_vel * dt
            ref = np.where(act[:, None], ref, measured)
            lag = ref - measured  # keep p_ref on a leash of the vehicle it leads
            dist = np.linalg.norm(lag, axis=1, keepdims=True)
            leash = prm.reference_leash_m
            ref = np.where(dist > leash, measured + lag * (leash / np.maximum(dist, 1e-12)), ref)
            pos = ref
        else:
            pos = measured

        # the obstacles of task 1 (tracks grown by their uncertainty), and each row's d_safe
        obstacles = tuple(_inflated(o, prm.track_margin_sigma, prm.track_as_column)
                          for o in world.obstacles) + tuple(
            _zone_obstacle(z) for z in world.no_fly_zones)
        d_safe_o = self._goal_aware_d_safe(world, obstacles)

        # tasks 2, 3 (J = I): the formation about the leader and the goal, or each
        # vehicle's own goal law when the mission has no formation
        if world.formation_offsets_ned_m is not None:
            offsets = self._offsets(fleet, world)
            # the leader waits for the vehicles themselves, not their references: a vehicle
            # that lags its reference (the command saturates at v_max) is caught up with
            target = self._advance_leader(float(t_s), dt, measured, act, offsets, world, v_max,
                                          obstacles, d_safe_o)
            p_c, v_c = self.leader_pos_ned_m, self.leader_vel_ned_m_s
            # task 2: J_f = I, sigma_dot_f = v_c + lambda_f (d_f,i - (p_i - p_c)), each
            # slot d_f,i moved out of the obstacles' rows (project_slots)
            slots = self._slots(p_c + offsets, obstacles, d_safe_o)
            s_f = formation_task(pos, p_c, v_c, slots - p_c, prm.lambda_f)
            # task 3: J_d = I, sigma_dot_d = lambda_d (p_d,i - p_i), p_d,i = goal + d_f,i
            s_d = goal_task(pos, target + offsets, v_max, prm.r_d_m)
            lower: list[Task] = [(_EYE3, s_f), (_EYE3, s_d)]
        else:
            # no formation: task 2 is each vehicle's own goal law (timed routes: their
            # path's velocity fed forward, as the leader's in the formation task)
            p_d, v_d = self._advance_vehicle_goals(float(t_s), pos, world)
            s_d = v_d + goal_task(pos, p_d, v_max, prm.r_d_m)
            lower = [(_EYE3, s_d)]

        # task 1: stacked avoidance rows, J_o (N, K, 3), sigma_dot_o (N, K)
        guard = measured if prm.integrate_reference and prm.avoid_closer_position else None
        diagnostics: dict[str, float | int | str | bool]
        veh_rows: NeighbourPairs | None = None
        if prm.neighbour_rule == "lower_id":
            neighbour_vel = None
            if prm.feedforward_neighbour_velocity:
                neighbour_vel = (self._reference_vel if prm.integrate_reference
                                 else np.asarray(fleet.vel_ned_m_s, dtype=float))
                neighbour_vel = np.where(act[:, None], neighbour_vel, 0.0)
            J_o, s_o = avoidance_task(pos, obstacles, lower_id_rule(act),
                                      d_safe_o, world.d_safe_vehicle_m,
                                      prm.lambda_o, prm.feedforward_obstacle_velocity,
                                      neighbour_vel, guard)
            # v = v_o + N(J_o) [v_f + N(J_f) v_d]
            terms = fuse_terms([(J_o, s_o), *lower], prm.rcond, prm.stacked_projectors)
            v_o = np.broadcast_to(terms[0], (n, 3))
            rest = terms[1]
            for extra in terms[2:]:
                rest = rest + extra
            if prm.saturation == "scale":
                vel = saturate(v_o + rest, v_max)
            else:
                vel = saturate_priority(v_o, rest, v_max)
            vel = np.where(act[:, None], vel, 0.0)
            rows_on = int(np.count_nonzero(np.any(J_o != 0.0, axis=2)))
            diagnostics = {"avoidance_rows": rows_on, "avoiding": rows_on > 0}
        else:
            # obstacle rows per vehicle, pair rows on the fleet: v = v_o + N(J_o) w,
            # w = v_f + N(J_f) v_d the lower tasks fused (J_f = I: nested = stacked)
            J_o, s_o = _obstacle_task(pos, obstacles, d_safe_o, prm.lambda_o,
                                      prm.feedforward_obstacle_velocity)
            w = fuse(lower, prm.rcond, prm.stacked_projectors)
            k = prm.tracking_gain if prm.integrate_reference else 0.0
            # the roundabout breaks ties between vehicles' own goals; in a formation it
            # would turn the formation's correction into a lasting orbit (see nsb.reciprocal)
            turn = prm.sidestep_gain if world.formation_offsets_ned_m is None else 0.0
            # the pairs whose rows can matter: a row is kept while h > -2 v_max, a vehicle
            # pair's bias is at most k |l_i - l_j| <= 2 k max |l| (l = p_ref - p, within the
            # leash), and the turn reads the rows w closes on faster than they allow
            lag_m = (float(np.sqrt(np.einsum("ni,ni->n", pos - measured, pos - measured).max()))
                     if guard is not None and n else 0.0)
            w_m_s = float(np.sqrt(np.einsum("ni,ni->n", w, w).max())) if turn > 0.0 and n else 0.0
            reach = min(pair_reach_m(2.0 * v_max + 2.0 * k * prm.reference_leash_m,
                                     world.d_safe_vehicle_m, prm.lambda_o, prm.braking_m_s2,
                                     prm.reaction_s),
                        pair_reach_m(2.0 * max(v_max, w_m_s) + 2.0 * k * lag_m,
                                     world.d_safe_vehicle_m, prm.lambda_o, prm.braking_m_s2,
                                     prm.reaction_s))
            ref_rows, veh_rows = neighbour_pairs(pos, act, guard, k, reach)
            res = reciprocal_avoidance(J_o, s_o, w, ref_rows, veh_rows, act,
                                       world.d_safe_vehicle_m, prm.lambda_o, prm.braking_m_s2,
                                       v_max, prm.reaction_s, prm.saturation, turn, prm.rcond,
                                       self._binding_keys, self.solver)
            self._binding_keys = res.on_keys  # where the next tick's solution starts
            vel = res.vel_ned_m_s
            n_obs = int(np.count_nonzero(np.any(J_o != 0.0, axis=2)))
            n_pairs = int(np.count_nonzero(res.on))
            diagnostics = {"avoidance_rows": n_obs + n_pairs, "pair_rows": n_pairs,
                           "pair_rows_feasible": res.feasible, "avoiding": n_obs > 0}
        if prm.integrate_reference:
            # the vehicle tracks the reference: v = v_NSB + k (p_ref - p)
            cmd = vel + prm.tracking_gain * (pos - measured)
            if veh_rows is not None:
                # saturated so that the vehicle pairs keep their law for what they are sent
                h_veh = pair_floor(veh_rows, act, world.d_safe_vehicle_m, prm.lambda_o,
                                   prm.braking_m_s2, prm.reaction_s, bias=False)
                # a row with h <= -2 v_max holds for any two velocities within v_max
                near = h_veh > -2.0 * v_max
                cmd = saturate_groups(np.zeros_like(cmd), cmd, v_max, veh_rows.select(near),
                                      h_veh[near])
            else:
                cmd = saturate(cmd, v_max)
            self.reference_ned_m = pos
            self._reference_vel = vel
            vel = np.where(act[:, None], cmd, 0.0)
        yaw = heading_yaw(vel, True) if prm.face_velocity else np.full(n, np.nan)
        return Setpoints(vel_ned_m_s=vel, yaw_rad=yaw, diagnostics=diagnostics)

    def _goal_aware_d_safe(self, world: World, obstacles: Sequence[ObstacleEstimate]
                           ) -> Array | float:
        """d_safe of each (vehicle, obstacle) row: the world's ``d_safe_obstacle_m``, but
        never more than the distance from the vehicle's own goal to that obstacle's surface
        (N, M). An obstacle's row would otherwise hold a vehicle out of a goal that lies
        inside d_safe of it, and the mission would run to its time limit; what keeps it
        clear of the surface is the safety layer's margin."""
        if not obstacles or not self.params.goal_aware_d_safe:
            return world.d_safe_obstacle_m
        if self._goal_pts is None:
            return world.d_safe_obstacle_m
        centres = np.array([o.center_ned_m for o in obstacles], dtype=float)
        d = nearest_points(self._goal_pts, obstacles, centres)[1]
        return np.minimum(world.d_safe_obstacle_m, np.maximum(d, 0.0))

    # -- goals ---------------------------------------------------------------------------

    def _slots(self, slots: Array, obstacles: Sequence[ObstacleEstimate],
               d_safe: float | Array) -> Array:
        """Each formation slot (N, 3), moved out along the surface normal to the d_safe of
        every obstacle row it lies in (``project_slots``): a vehicle is not pulled into a
        row that holds it back, where the two would hold it still (a local minimum), but
        round the obstacle to where its slot can be."""
        if not self.params.project_slots or not obstacles:
            return slots
        out = np.array(slots, dtype=float, copy=True)
        ds = np.broadcast_to(np.asarray(d_safe, dtype=float), (out.shape[0], len(obstacles)))
        centres = np.array([o.center_ned_m for o in obstacles], dtype=float)
        for _ in range(2):  # two passes: a slot between two obstacles
            rel, D = nearest_points(out, obstacles, centres)
            short = np.maximum(ds - D, 0.0)  # (N, M) how far inside each row
            if not short.any():
                break
            length = np.linalg.norm(rel, axis=2)
            # out of the surface: away from the nearest surface point (inside: towards it)
            grad = np.where((D >= 0.0)[:, :, None], -rel, rel) / np.maximum(length, 1e-9)[:, :, None]
            grad = np.where((length < 1e-9)[:, :, None], _UP_NED, grad)
            k = np.argmax(short, axis=1)  # the row it is deepest in, one at a time
            i = np.arange(out.shape[0])
            out += short[i, k][:, None] * grad[i, k]
        return out

    def _leader_path(self, t_s: float, p_c: Array, target: Array,
                     obstacles: Sequence[ObstacleEstimate]) -> Array | None:
        """The leader's way to ``target`` round the static obstacles (``leader_path``),
        planned again when the target or the static obstacles change (at most every
        ``leader_replan_s``); None: straight."""
        prm = self.params
        if not prm.leader_path:
            return None
        static = [o for o in obstacles
                  if float(np.linalg.norm(o.velocity_ned_m_s)) <= _STATIC_M_S]
        if not static:
            self._lpath = None
            return None
        sig = tuple(sorted((o.obstacle_id, o.source, tuple(np.round(o.center_ned_m, 0)),
                            round(o.radius_m, 1)) for o in static))
        key = (tuple(np.round(target, 2)), sig)
        if self._lpath_key == key or t_s - self._lpath_t < prm.leader_replan_s:
            return self._lpath  # (None: no way was found; straight, until asked again)
        self._lpath_key, self._lpath_t = key, t_s
        self._lpath = level_path(p_c, target, static, prm.leader_clearance_m)
        if self._lpath is not None:
            if float(np.linalg.norm(self._lpath[-1, :2] - target[:2])) > 1e-6:
                # the goal lies within the clearance: the last step goes straight in
                self._lpath = np.vstack([self._lpath, target])
            self._lpath[:, 2] = np.linspace(p_c[2], target[2], len(self._lpath))
        return self._lpath

    def _advance_leader(self, t_s: float, dt: float, pos: Array, act: NDArray[np.bool_],
                        offsets: Array, world: World, v_max: float,
                        obstacles: Sequence[ObstacleEstimate] = (),
                        d_safe: float | Array = 0.0) -> Array:
        """Move the virtual leader to time t; returns the goal point of task 3. ``pos`` are
        the positions the leader waits for (the vehicles' own). With ``leader_path`` the
        leader flies round the static ``obstacles``, not through them."""
        goal = world.goal
        assert goal.centre is not None
        wps = np.asarray(goal.centre.waypoints_ned_m, dtype=float).reshape(-1, 3)
        if self._path is not None:
            times, pts = self._path
            self.leader_pos_ned_m, self.leader_vel_ned_m_s, k = timed_leader(
                t_s - self._t0_s, times, pts)
            return pts[k]
        # explicit Euler with the velocity of the previous tick: p_c += v_c dt
        self.leader_pos_ned_m = self.leader_pos_ned_m + self.leader_vel_ned_m_s * dt
        p_c = self.leader_pos_ned_m
        while (self.waypoint_index < len(wps) - 1
               and np.linalg.norm(wps[self.waypoint_index] - p_c) <= goal.radius_m):
            self.waypoint_index += 1
        target = wps[self.waypoint_index]
        if act.any():
            # e_i = p_i - p_c - d_f,i, about the slots as task 2 takes them
            slots = self._slots(p_c + offsets, obstacles, d_safe)
            err = pos[act] - slots[act]
            e_max = float(np.sqrt(np.einsum("ni,ni->n", err, err).max()))
        else:
            e_max = 0.0
        path = self._leader_path(t_s, p_c, target, obstacles)
        aim = target
        if path is not None:
            aim, left = carrot(path, p_c, self.params.leader_lookahead_m)
            # the goal law on what is left of the way, along the way
            wait = max(1.0 / (1.0 + (e_max / self.params.leader_wait_error_m) ** 2),
                       self.params.leader_min_speed_fraction)
            heading = aim - p_c
            hn = float(np.linalg.norm(heading))
            speed = v_max * left / math.sqrt(left * left + self.params.r_d_m ** 2) * wait
            self.leader_vel_ned_m_s = heading / max(hn, 1e-9) * speed
            return target
        self.leader_vel_ned_m_s = leader_velocity(p_c, target, e_max, v_max,
                                                  self.params.r_d_m,
                                                  self.params.leader_wait_error_m,
                                                  self.params.leader_min_speed_fraction)
        return target

    def _advance_vehicle_goals(self, t_s: float, pos: Array, world: World
                               ) -> tuple[Array, Array]:
        """(goal point (N, 3), feed-forward velocity (N, 3)) of each vehicle's own route."""
        routes = world.goal.vehicles
        assert routes is not None
        n = pos.shape[0]
        p_d = np.empty((n, 3))
        v_d = np.zeros((n, 3))
        for i, route in enumerate(routes):
            path = self._vehicle_paths[i] if i < len(self._vehicle_paths) else None
            if path is not None:
                times, pts = path
                p_d[i], v_d[i], _ = timed_leader(t_s - self._t0_s, times, pts)
                continue
            wps = np.asarray(route.waypoints_ned_m, dtype=float).reshape(-1, 3)
            k = int(self._vehicle_wp[i])
            while k < len(wps) - 1 and np.linalg.norm(wps[k] - pos[i]) <= world.goal.radius_m:
                k += 1
            self._vehicle_wp[i] = k
            p_d[i] = wps[k]
        return p_d, v_d

    @staticmethod
    def _offsets(fleet: FleetState, world: World) -> Array:
        if world.formation_offsets_ned_m is None:
            raise ValueError("this mission has no formation")
        off = np.asarray(world.formation_offsets_ned_m, dtype=float)
        if off.shape != (fleet.n, 3):
            raise ValueError(f"world.formation_offsets_ned_m has shape {off.shape}, "
                             f"expected ({fleet.n}, 3)")
        return off


def _timed_path(route: Route, start_ned_m: Array) -> tuple[Array, Array] | None:
    """A timed route as (times, points) from (0, start); None for an untimed one."""
    if route.times_s is None:
        return None
    times = np.asarray(route.times_s, dtype=float).reshape(-1)
    pts = np.asarray(route.waypoints_ned_m, dtype=float).reshape(-1, 3)
    if times.shape[0] != pts.shape[0]:
        raise ValueError(f"route times_s has {times.shape[0]} entries for "
                         f"{pts.shape[0]} waypoints")
    if np.any(np.diff(times) <= 0.0):
        raise ValueError("route times_s must be strictly increasing")
    if times[0] > 0.0:  # fly from where the vehicle (or formation) is at mission start
        times = np.concatenate([[0.0], times])
        pts = np.concatenate([np.asarray(start_ned_m, dtype=float)[None, :], pts], axis=0)
    return times, pts


def _zone_obstacle(zone: NoFlyZone) -> ObstacleEstimate:
    """A no-fly zone avoided like a static cylinder obstacle."""
    c = zone.center_ne_m
    return ObstacleEstimate(zone.zone_id, "cylinder", np.array([c[0], c[1], 0.0]),
                            zone.radius_m, np.zeros(3), zone.height_m)


def _inflated(o: ObstacleEstimate, sigmas: float, column: bool) -> ObstacleEstimate:
    """A track with its radius grown by ``sigmas`` position standard deviations, and with
    ``column`` made a vertical cylinder from the ground up to its top; a declared
    obstacle as it is."""
    if o.source != "track":
        return o
    r = o.radius_m + sigmas * o.position_sigma_m
    if not column or o.kind != "sphere":
        return replace(o, radius_m=r)
    top_m = max(0.0, -float(o.center_ned_m[2]) + r)  # height of its top (NED: up is -)
    return replace(o, kind="cylinder", radius_m=r, height_m=top_m)
