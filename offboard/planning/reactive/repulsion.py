"""Seed 004's repulsion-force method.

Each obstacle ``i`` within sensing range pushes the vehicle away with (seed 004,
equations 13-14)::

    F_i = sat( (cos(alpha_i) (c1 + c2 |v_r| / v_max) / (r_i - r_s))^2 )
    F   = sum_i F_i (-r_hat_i)

where ``r_i`` is the distance to the obstacle, ``r_s`` the safety distance at which
the force is greatest, ``v_r`` the vehicle's velocity relative to the obstacle,
``alpha_i`` the angle between ``v_r`` and the direction to the obstacle, and ``sat``
the largest force allowed (``max_force_m_s``). Seed 004 takes c1 = c2 = 30. Here the
distance is to the obstacle's surface and ``r_s`` the world's ``d_safe_obstacle_m`` (a
track's radius grown by its covariance); closer than ``r_s``, or closer than ``r_s``
plus a hair, the force is the saturation. Only an approach repels (``cos alpha > 0``).
Other vehicles of the fleet (with per-vehicle goals) repel the same way, with
``d_safe_vehicle_m`` for ``r_s`` and centre-to-centre distances, but only on a
collision course: their point of closest approach (seed 004's equations 5-9, at the
relative velocity) lies within ``vehicle_horizon_s``, before the vehicle stops at its
goal, and inside ``d_safe_vehicle_m``. At c1 = c2 = 30 the force is saturated for any
approach within the sensing range, so without that test two vehicles holding goals 7 m
apart push each other off at full force whenever they drift toward each other, and
never settle. The vehicles of a formation do not repel each other: their slots are
apart by design, and a force would hold each off its slot; they are kept apart by the
rule below.
Another vehicle's velocity is the one it was sent at the last tick (its reference's at
the first), or, when it is not commanded, the one it flies. Last, the shared rule of
:func:`~offboard.planning.reactive.common.keep_apart` holds every command to a closing
speed from which each pair still stops before ``d_safe_vehicle_m``: separation comes
before the formation.

A goal nearer than ``d_safe_obstacle_m`` to a static obstacle's surface (but not nearer
than ``goal_floor_m``) is reached: that obstacle's ``r_s`` for the vehicle shrinks to the
goal's clearance less ``goal_margin_m``. A goal inside an obstacle keeps ``r_s``, and the
vehicle librates outside it, as seed 004 found. So, between two static obstacles whose
surfaces leave a passage narrower than twice ``r_s`` (a gap in a wall), each one's
``r_s`` shrinks to half the passage less ``goal_margin_m``, not below ``goal_floor_m``:
the vehicle flies through its middle instead of being held off it.

The seed leaves each force's direction open. Straight away from the obstacle (``-r_hat``)
stalls a vehicle whose obstacle lies on its line, where push and pull cancel (the local
minimum of every potential field); so each force points between ``-r_hat`` and the side
the vehicle is passing on (the part of ``-r_hat`` across the relative velocity, or the
vehicle's right when it is head-on), at ``side_weight`` (0: straight away).

The force is a velocity correction (m/s): the command is the reference velocity plus
``F``, limited to the speed limit. The relative velocity uses the desired (reference)
velocity of the vehicle, so a vehicle hovering by an obstacle with its reference beyond
it is still pushed back (its reference pulls it on), and holds at the distance where push
and pull balance (seed 004's "librating in a constant distance" when the goal is inside
an obstacle). Without relative motion there is no force.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.domain import FleetState, Setpoints, World
from offboard.planning.params import param
from offboard.planning.reactive.common import (
    ReferenceFollower,
    ReferenceParams,
    goal_safety,
    heading_yaw,
    obstacle_arrays,
    passage_safety,
    pca_rows,
    world_obstacles,
)

__all__ = ["RepulsionParams", "RepulsionPlanner", "repulsion_magnitude"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RepulsionParams(ReferenceParams):
    c1: float = param(30.0, ge=0.0, doc="force calibration at zero speed (seed 004: 30)")
    c2: float = param(30.0, ge=0.0, doc="force calibration at the maximum speed (seed 004: 30)")
    max_force_m_s: float = param(10.0, gt=0.0, doc="the saturation of one obstacle's force")
    force_share: float = param(0.7, gt=0.0, le=10.0,
                               doc="outside r_s one force is at most this share of the speed "
                                   "limit (inside, max_force_m_s)")
    sensing_range_m: float = param(10.0, gt=0.0,
                                   doc="obstacles further than this (surface) do not repel")
    side_weight: float = param(1.0, ge=0.0, le=10.0,
                               doc="how far each force turns to the side being passed on")
    vehicle_horizon_s: float = param(3.0, gt=0.0,
                                     doc="another vehicle repels only if the closest approach "
                                         "is this soon and inside d_safe_vehicle_m (s)")
    on_course_only: bool = param(True, doc="an obstacle repels only on a collision course "
                                           "too (as another vehicle does)")
    planar: bool = param(True, doc="forces in the horizontal plane only: a push and a pull "
                                   "along one line would otherwise slide the vehicle round "
                                   "an obstacle, down to the ground")


def repulsion_magnitude(cos_alpha: Array, rel_speed: Array, v_max: float, r: Array,
                        r_s: Array | float, c1: float, c2: float, f_max: float) -> Array:
    """Equation 13 for arrays of obstacles: the saturated force, 0 when not approaching."""
    gap = np.asarray(r, dtype=float) - r_s
    with np.errstate(divide="ignore", invalid="ignore"):
        raw = (cos_alpha * (c1 + c2 * rel_speed / v_max) / gap) ** 2
    f = np.where(gap <= 1e-6, f_max, np.minimum(raw, f_max))
    return np.where(cos_alpha > 0.0, f, 0.0)


class RepulsionPlanner(ReferenceFollower):
    name = "repulsion"
    params: RepulsionParams

    def __init__(self, params: RepulsionParams | None = None) -> None:
        super().__init__(params if params is not None else RepulsionParams())

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        v_des, v_lim = self.desired(t_s, fleet, world)
        prm = self.params
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        v_other = self.others_velocity(fleet, v_des)
        obs = obstacle_arrays(world_obstacles(world), prm.track_margin_sigma)
        out = v_des.copy()
        pushed = 0
        pos_ok = np.all(np.isfinite(pos), axis=1)
        r_s_obs = np.minimum(
            goal_safety(obs, self.refs.goals, world.d_safe_obstacle_m, prm.goal_floor_m,
                        prm.goal_margin_m),
            passage_safety(obs, world.d_safe_obstacle_m, prm.goal_floor_m, prm.goal_margin_m))
        mask = np.array([1.0, 1.0, 0.0]) if prm.planar else np.ones(3)
        act = np.asarray(fleet.active, dtype=bool)
        formation = self.refs.centre is not None
        moving_s = self._moving_s(pos, v_des)
        n = fleet.n
        # which vehicles push which (i, j), all pairs at once: on a collision course, or
        # inside d_safe_vehicle_m; none within a formation (keep_apart keeps them apart)
        rel_v = np.nan_to_num(pos[None, :, :] - pos[:, None, :])  # (i, j): from i to j
        dist_v = np.linalg.norm(rel_v, axis=2)
        v_rel_v = v_des[:, None, :] - v_other[None, :, :]
        tau, r_m = pca_rows(rel_v.reshape(-1, 3), -v_rel_v.reshape(-1, 3))
        tau, miss = tau.reshape(n, n), np.linalg.norm(r_m, axis=1).reshape(n, n)
        horizon = np.minimum(prm.vehicle_horizon_s, moving_s)[:, None]
        course = (tau > 0.0) & (tau <= horizon) & (miss < world.d_safe_vehicle_m)
        pushes = ((dist_v <= prm.sensing_range_m) & (course | (dist_v <= world.d_safe_vehicle_m))
                  & pos_ok[None, :] & pos_ok[:, None] & ~np.eye(n, dtype=bool))
        if formation:
            pushes &= ~act[None, :]
        for i in range(n):
            if not fleet.active[i] or not pos_ok[i]:
                continue
            force = np.zeros(3)
            if len(obs):
                rel, dist = obs.relative(pos[i])
                near = dist <= prm.sensing_range_m
                if prm.on_course_only:
                    flat = rel * mask
                    tau_o, r_mo = pca_rows(flat, (obs.velocity - v_des[i]) * mask)
                    hit = ((tau_o > 0.0) & (tau_o <= prm.vehicle_horizon_s)
                           & (np.linalg.norm(r_mo, axis=1) < obs.radius + r_s_obs[i]))
                    near &= hit | (dist <= r_s_obs[i])
                if near.any():
                    force += self._push(rel[near], dist[near], v_des[i] - obs.velocity[near],
                                        r_s_obs[i, near], v_lim)
            near_v = pushes[i]
            if near_v.any():
                force += self._push(rel_v[i, near_v], dist_v[i, near_v], v_rel_v[i, near_v],
                                    world.d_safe_vehicle_m, v_lim)
            if prm.planar:
                force[2] = 0.0
            if np.any(force):
                pushed += 1
            out[i] = v_des[i] + force
        out, held = self.finish(out, fleet, v_lim, world)
        return Setpoints(out, heading_yaw(out, prm.face_velocity),
                         {"pushed": pushed, "kept_apart": held,
                          "apart_passes": self.apart_passes, "avoiding": pushed + held > 0})

    def _moving_s(self, pos: Array, v_des: Array) -> Array:
        """(N,) how long each vehicle goes on as it goes: until it stops at its goal once
        its reference has ended there, else without end."""
        out = np.full(len(pos), np.inf)
        for i, ref in enumerate(self.refs.refs):
            if ref.done and np.all(np.isfinite(pos[i])):
                gap = float(np.linalg.norm(self.refs.goals[i] - pos[i]))
                out[i] = gap / max(float(np.linalg.norm(v_des[i])), 0.1)
        return out

    def _push(self, rel: Array, dist: Array, v_rel: Array, r_s: Array | float,
              v_max: float) -> Array:
        prm = self.params
        n = np.linalg.norm(rel, axis=1)
        unit = rel / np.maximum(n, 1e-9)[:, None]
        speed = np.linalg.norm(v_rel, axis=1)
        # no relative motion: not approaching, no force (vehicles flying one formation)
        cos_a = np.where(speed > 1e-6,
                         np.einsum("ij,ij->i", v_rel, unit) / np.maximum(speed, 1e-9), 0.0)
        f = repulsion_magnitude(cos_a, speed, v_max, dist, r_s, prm.c1, prm.c2,
                                prm.max_force_m_s)
        # outside r_s, gentler: at most force_share of the speed limit
        f = np.where(np.asarray(dist) > r_s, np.minimum(f, prm.force_share * v_max), f)
        away = -unit
        if prm.side_weight > 0.0:
            v_hat = v_rel / np.maximum(speed, 1e-9)[:, None]
            across = away - np.einsum("ij,ij->i", away, v_hat)[:, None] * v_hat
            if prm.planar:
                across[:, 2] = 0.0
            n_across = np.linalg.norm(across, axis=1)
            right = np.column_stack([-v_hat[:, 1], v_hat[:, 0], np.zeros(len(v_hat))])
            side = np.where((n_across > 1e-3)[:, None],
                            across / np.maximum(n_across, 1e-9)[:, None], right)
            d = away + prm.side_weight * side
            away = d / np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
        return (f[:, None] * away).sum(axis=0)
