"""Seed 004's geometric method: point of closest approach (PCA) and miss distance.

For a vehicle with desired velocity ``v_A`` (its reference's) and an obstacle at ``r_i``
from it moving at ``v_B``, with ``c = v_B - v_A`` the obstacle's velocity relative to
the vehicle, the straight-line extrapolation gives (seed 004, equations 5-9)::

    tau = -(r_i . c) / (c . c)         time to the PCA (> 0: approaching)
    r_m = r_i + c tau                  miss distance vector, r_m . c = 0
    r_f = r_s - |r_m|                  how far inside the safety distance the PCA is

A conflict is ``tau > 0`` and ``r_f > 0`` (here ``r_s`` is the obstacle's radius plus
the world's ``d_safe_obstacle_m``, and ``tau`` within ``horizon_s``). The vehicle then
compensates its part of the miss distance (equation 10)::

    r_A = share * (r_f / |r_m|) * (-r_m)

and turns to ``u_A = (v_A tau + r_A) / |v_A tau + r_A|`` at its own speed (equation 11).
Against an obstacle (non-cooperative) the share is 1: the vehicle makes up the whole
miss distance. Between two vehicles of the fleet (cooperative "vector sharing") each
takes ``|v_B| / (|v_A| + |v_B|)`` of it, so that ``r_s = |r_A| + |r_B| + |r_m|``
(equation 12), with ``r_s`` the world's ``d_safe_vehicle_m``. On a frontal course
``r_m`` is zero; as seed 004 suggests, it is varied for one side: the vehicle turns to
its right. The most imminent conflict (smallest ``tau``) is resolved each tick. Once a
vehicle has picked the side it passes a conflict on, it keeps it while that conflict
lasts: a miss distance near zero would otherwise flip sides with the sensor's noise.

Another vehicle's velocity is the one it was sent at the last tick (its own avoidance
included; at the first tick, its reference's), or, for one that is not commanded, the
one it flies. Separation comes before the formation: last, the shared rule of
:func:`~offboard.planning.reactive.common.keep_apart` holds every command to a closing
speed from which each pair still stops before ``d_safe_vehicle_m``, so neither the pull
to a slot nor a turn round an obstacle brings two vehicles closer than that.

Seed 004 limits the method to the horizontal plane (its altitude loop oscillated with
the reference velocities the 3-D variant gave): ``planar`` (the default) works on the
horizontal components and leaves the vertical one to the reference.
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
    heading_yaw,
    obstacle_arrays,
    pca_rows,
    world_obstacles,
)

__all__ = ["GeometricParams", "GeometricPlanner", "pca"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class GeometricParams(ReferenceParams):
    planar: bool = param(True, doc="avoid in the horizontal plane only (seed 004)")
    cooperative: bool = param(True, doc="vector sharing between the fleet's own vehicles")
    horizon_s: float = param(10.0, gt=0.0, doc="conflicts further ahead than this are left")


def pca(r: Array, c: Array) -> tuple[float, Array]:
    """(tau, r_m) of seed 004's equations 5-8 for relative position ``r`` and relative
    velocity ``c``; tau is -inf when there is no relative motion."""
    cc = float(c @ c)
    if cc < 1e-12:
        return -np.inf, r.copy()
    tau = -float(r @ c) / cc
    return tau, r + c * tau


class GeometricPlanner(ReferenceFollower):
    name = "geometric"
    params: GeometricParams

    def __init__(self, params: GeometricParams | None = None) -> None:
        super().__init__(params if params is not None else GeometricParams())
        self._side: dict[tuple[int, int], Array] = {}  # (vehicle, other) -> dodge direction

    def reset(self, fleet: FleetState, world: World) -> None:
        super().reset(fleet, world)
        self._side = {}

    def _conflict(self, tau: Array, r_m: Array, r_s: Array | float
                  ) -> tuple[int, float, float] | None:
        """The most imminent conflict of rows (index, tau, r_f), or None."""
        r_f = r_s - np.linalg.norm(r_m, axis=1)
        on = (tau > 0.0) & (tau <= self.params.horizon_s) & (r_f > 0.0)
        if not on.any():
            return None
        j = int(np.argmin(np.where(on, tau, np.inf)))
        return j, float(tau[j]), float(r_f[j])

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        v_des, v_lim = self.desired(t_s, fleet, world)
        prm = self.params
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        act = np.asarray(fleet.active, dtype=bool)
        ok = np.all(np.isfinite(pos), axis=1)
        v_other = self.others_velocity(fleet, v_des)
        obs = obstacle_arrays(world_obstacles(world), prm.track_margin_sigma)
        mask = np.array([1.0, 1.0, 0.0]) if prm.planar else np.ones(3)
        out = v_des.copy()
        conflicts = 0
        n = fleet.n
        v_a_all = v_des * mask
        # every vehicle's most imminent conflict with another, all pairs at once
        pair: list[tuple[int, float, Array, float] | None] = [None] * n
        if prm.cooperative and n > 1:
            rel = (pos[None, :, :] - pos[:, None, :]) * mask  # (i, j): from i to j
            c = (v_other[None, :, :] - v_a_all[:, None, :]) * mask
            tau, r_m = pca_rows(np.nan_to_num(rel).reshape(-1, 3), c.reshape(-1, 3))
            tau, r_m = tau.reshape(n, n), r_m.reshape(n, n, 3)
            r_f = world.d_safe_vehicle_m - np.linalg.norm(r_m, axis=2)
            on = ((tau > 0.0) & (tau <= prm.horizon_s) & (r_f > 0.0)
                  & ok[None, :] & ok[:, None] & ~np.eye(n, dtype=bool))
            for k in np.flatnonzero(on.any(axis=1)):
                j = int(np.argmin(np.where(on[k], tau[k], np.inf)))
                pair[int(k)] = (j, float(tau[k, j]), r_m[k, j], float(r_f[k, j]))
        for i in range(n):
            if not act[i] or not ok[i]:
                out[i] = 0.0
                continue
            v_a = v_a_all[i]
            # tau, r_m, r_f, share, key of the other
            best: tuple[float, Array, float, float, tuple[int, int]] | None = None
            if len(obs):
                rel_o, _ = obs.relative(pos[i])
                tau_o, r_mo = pca_rows(rel_o * mask, obs.velocity * mask - v_a)
                hit = self._conflict(tau_o, r_mo, obs.radius + world.d_safe_obstacle_m)
                if hit is not None:
                    j, tau_j, r_fj = hit
                    best = (tau_j, r_mo[j], r_fj, 1.0, (i, j))
            hit_v = pair[i]
            if hit_v is not None and (best is None or hit_v[1] < best[0]):
                j, tau_j, r_mj, r_fj = hit_v
                na = float(np.linalg.norm(v_a))
                nb = float(np.linalg.norm(v_other[j] * mask))
                share = nb / (na + nb) if act[j] and na + nb > 1e-9 else 1.0
                best = (tau_j, r_mj, r_fj, share, (i, -1 - j))
            if best is None:
                for key in [k for k in self._side if k[0] == i]:
                    del self._side[key]
                continue
            conflicts += 1
            tau_b, r_mb, r_fb, share, key = best
            for old in [k for k in self._side if k[0] == i and k != key]:
                del self._side[old]
            n_m = float(np.linalg.norm(r_mb))
            if n_m < 1e-3:  # frontal: vary r_m so that the vehicle turns to its right
                d = v_a / max(float(np.linalg.norm(v_a)), 1e-9)
                right = np.array([-d[1], d[0], 0.0])
                if float(np.linalg.norm(right)) < 1e-9:  # straight up or down: north
                    right = np.array([1.0, 0.0, 0.0])
                dodge = right
            else:
                dodge = -r_mb / n_m
            kept = self._side.get(key)
            if kept is not None and float(dodge @ kept) < 0.0:
                dodge = kept  # the side chosen when this conflict began
            self._side[key] = dodge
            r_a = share * r_fb * dodge
            aim = v_a * tau_b + r_a
            n_aim = float(np.linalg.norm(aim))
            speed = float(np.linalg.norm(v_a))
            if n_aim > 1e-9:
                turned = aim / n_aim * speed
                out[i] = turned + (v_des[i] * (1.0 - mask))  # the vertical part as it was
        out, held = self.finish(out, fleet, v_lim, world)
        return Setpoints(out, heading_yaw(out, prm.face_velocity),
                         {"conflicts": conflicts, "kept_apart": held,
                          "apart_passes": self.apart_passes, "avoiding": conflicts + held > 0})
