"""A last-resort evasive manoeuvre against moving obstacles: the safety layer's first stage.

A planner's command is judged by rolling the vehicle and the obstacles forward: the
vehicle follows a velocity command the way a PX4-like velocity loop does (after a
latency, a first-order response of time constant ``evade_response_s`` whose
acceleration saturates at ``evade_accel_m_s2``, the tilt limit), and each obstacle keeps
its estimated velocity. If, over ``evade_horizon_s``, the command would take the vehicle
within ``d_safe`` of the surface of an obstacle that moves, the command is replaced by
the candidate that keeps the vehicle furthest from every obstacle (moving or not) over
that horizon. The candidates are a full-speed run in each of ``evade_headings``
horizontal directions, and a stop, each with the command's climb (a descent is not
kept: the ground is not in the roll-out) or climbing at ``evade_climb_m_s``.

This is what an obstacle met head-on needs when it is sensed late: at 5 m/s against
5 m/s and 10 m of sensing, about 0.8 s remains once a track is confirmed, and the
escape that keeps the vehicle furthest away is a sidestep that also brakes (about 60
degrees from straight back), at the full tilt, from the first tick. A method that bends
its reference gently (a repulsion that grows as the gap closes, a re-planned path)
reaches the tilt limit too late.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np
from numpy.typing import NDArray

from offboard.domain import ObstacleEstimate
from offboard.safety.params import EvasionParams

__all__ = ["EvasionParams", "Evasion", "rollout_clearance"]

Array = NDArray[np.float64]


def _clear(pos: Array, centre: Array, radius: Array, column: NDArray[np.bool_]) -> Array:
    """Surface distances (..., M) from positions (..., 1, 3) to obstacles (..., M, 3):
    a sphere's, or a column's from the ground up (horizontal, as planners treat tracks)."""
    d = pos - centre
    d3 = np.sqrt(np.einsum("...i,...i->...", d, d))
    dh = np.hypot(d[..., 0], d[..., 1])
    return np.where(column, dh, d3) - radius


def rollout_clearance(cmd: Array, p0: Array, v0: Array, centre: Array, vel: Array,
                      radius: Array, column: NDArray[np.bool_], horizon_s: float,
                      response_s: float, response_z_s: float, accel_m_s2: float,
                      latency_s: float, dt_s: float = 0.05) -> Array:
    """(C, M) smallest surface distance over the horizon from a vehicle at ``p0`` moving
    at ``v0``, commanded ``cmd`` (C, 3), to each obstacle (centres (M, 3) moving at
    ``vel``), with the response model of the module doc."""
    c = np.array(cmd, dtype=float).reshape(-1, 3)  # copies: C-ordered and writable,
    m = np.array(centre, dtype=float).reshape(-1, 3)  # as the kernel's signature says
    n = m.shape[0]
    out = np.empty((c.shape[0], n))
    _rollout_kernel(c, np.array(p0, dtype=float).reshape(3),
                    np.array(v0, dtype=float).reshape(3), m,
                    np.array(np.broadcast_to(np.asarray(vel, dtype=float), m.shape)),
                    np.array(np.broadcast_to(np.asarray(radius, dtype=float), (n,))),
                    np.array(np.broadcast_to(np.asarray(column, dtype=np.bool_), (n,))),
                    int(math.ceil(horizon_s / dt_s)), float(dt_s), float(latency_s),
                    1.0 / response_s, 1.0 / response_z_s, float(accel_m_s2), out)
    return out


# compiled (or loaded from numba's cache) on import: an escape's first tick does not pay
# it. The same steps as the response model in numpy (a first-order velocity response,
# the horizontal acceleration clamped), 25x faster: a tick with a track in view spent
# 12 ms in the numpy roll-outs (32 escapes x 60 steps), over a 20 ms budget on a loaded
# machine.
@numba.njit("void(f8[:, ::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1], b1[::1], "
            "i8, f8, f8, f8, f8, f8, f8[:, ::1])", cache=True)
def _rollout_kernel(c: Array, p0: Array, v0: Array, centre: Array, vel: Array,
                    radius: Array, column: NDArray[np.bool_], n_steps: int, dt: float,
                    latency: float, kh: float, kz: float, accel: float,
                    out: Array) -> None:  # pragma: no cover - compiled
    n_c, n_m = c.shape[0], centre.shape[0]
    for i in range(n_c):
        px, py, pz = p0[0], p0[1], p0[2]
        vx, vy, vz = v0[0], v0[1], v0[2]
        for j in range(n_m):
            dx, dy, dz = px - centre[j, 0], py - centre[j, 1], pz - centre[j, 2]
            if column[j]:
                out[i, j] = math.hypot(dx, dy) - radius[j]
            else:
                out[i, j] = math.sqrt(dx * dx + dy * dy + dz * dz) - radius[j]
        for step in range(1, n_steps + 1):
            t = step * dt
            if t > latency:
                ax, ay, az = kh * (c[i, 0] - vx), kh * (c[i, 1] - vy), kz * (c[i, 2] - vz)
                ah = math.hypot(ax, ay)
                if ah > accel:
                    s = accel / max(ah, 1e-12)
                    ax *= s
                    ay *= s
                vx += ax * dt
                vy += ay * dt
                vz += az * dt
            px += vx * dt
            py += vy * dt
            pz += vz * dt
            for j in range(n_m):
                dx = px - (centre[j, 0] + vel[j, 0] * t)
                dy = py - (centre[j, 1] + vel[j, 1] * t)
                dz = pz - (centre[j, 2] + vel[j, 2] * t)
                if column[j]:
                    d = math.hypot(dx, dy) - radius[j]
                else:
                    d = math.sqrt(dx * dx + dy * dy + dz * dz) - radius[j]
                if d < out[i, j]:
                    out[i, j] = d


class Evasion:
    """The manoeuvre for a fleet, with each vehicle's escape heading remembered while
    it lasts (so that noise does not swap sides)."""

    def __init__(self, params: EvasionParams) -> None:
        self.params = params
        self._heading: dict[int, float] = {}

    def reset(self) -> None:
        self._heading = {}

    def apply(self, cmd: Array, pos: Array, vel: Array, active: Sequence[bool] | NDArray[np.bool_],
              obstacles: Sequence[ObstacleEstimate], d_safe_m: float, v_lim: float,
              inflate_sigma: float = 0.0, d_safe_vehicle_m: float | None = None
              ) -> tuple[Array, int]:
        """``cmd`` (N, 3) with the commands that would pass within ``d_safe_m`` of a moving
        obstacle replaced by an escape; returns (commands, number of vehicles evading).
        An obstacle's radius grows by ``inflate_sigma`` of its position's sigma. With
        ``d_safe_vehicle_m`` set, the fleet's other vehicles (on at their velocities)
        count in an escape's score too, as spheres of ``evade_contact_m``: an escape from
        an obstacle must not fly into a neighbour."""
        prm = self.params
        out = np.array(cmd, dtype=float, copy=True)
        if not prm.evade or not obstacles:
            self._heading = {}
            return out, 0
        rows: list[tuple[Array, Array, float, bool, bool]] = []
        unknown: list[tuple[Array, Array, float, bool]] = []
        for o in obstacles:
            c = np.asarray(o.center_ned_m, dtype=float)
            v = np.asarray(o.velocity_ned_m_s, dtype=float)
            r = o.radius_m + inflate_sigma * o.position_sigma_m
            mov = bool(math.hypot(v[0], v[1]) > prm.evade_moving_m_s)
            col = o.kind == "cylinder"
            rows.append((c, v, r, col, mov))
            if o.velocity_cov_m2_s2 is None:
                continue
            lam, vec = np.linalg.eigh(np.asarray(o.velocity_cov_m2_s2, dtype=float))
            if math.sqrt(max(float(lam[2]), 0.0)) > prm.evade_unknown_sigma_m_s:
                unknown.append((c, v, r, col))  # velocity not known yet: see below
            elif mov and prm.evade_velocity_sigma > 0.0:
                for k in (2, 1):
                    dv = prm.evade_velocity_sigma * math.sqrt(max(float(lam[k]), 0.0)) * vec[:, k]
                    rows.append((c, v + dv, r, col, mov))
                    rows.append((c, v - dv, r, col, mov))
        centre = np.array([x[0] for x in rows])
        ovel = np.array([x[1] for x in rows])
        radius = np.array([x[2] for x in rows])
        column = np.array([x[3] for x in rows])
        moving = np.array([x[4] for x in rows])
        if not moving.any() and not unknown:
            self._heading = {}
            return out, 0
        heads = np.linspace(0.0, 2.0 * math.pi, prm.evade_headings, endpoint=False)
        evading = 0
        for i in range(out.shape[0]):
            p0 = np.asarray(pos[i], dtype=float)
            v0 = np.asarray(vel[i], dtype=float)
            if not active[i] or not (np.all(np.isfinite(p0)) and np.all(np.isfinite(v0))):
                self._heading.pop(i, None)
                continue
            c_all, v_all, r_all, k_all, m_all = centre, ovel, radius, column, moving
            if d_safe_vehicle_m is not None:
                # every other vehicle, idle ones too: they are there all the same
                mates = [j for j in range(out.shape[0]) if j != i
                         and np.all(np.isfinite(pos[j])) and np.all(np.isfinite(vel[j]))]
                if mates:
                    # as spheres of the contact distance: the score is the clearance
                    # beyond contact, as an obstacle's surface distance is
                    c_all = np.vstack([c_all, np.asarray(pos, dtype=float)[mates]])
                    v_all = np.vstack([v_all, np.asarray(vel, dtype=float)[mates]])
                    r_all = np.concatenate([r_all, np.full(len(mates),
                                                           prm.evade_contact_m)])
                    k_all = np.concatenate([k_all, np.zeros(len(mates), dtype=bool)])
                    m_all = np.concatenate([m_all, np.zeros(len(mates), dtype=bool)])
            if unknown:  # a track just born may be coming straight at this vehicle
                los = []
                for c, v, r, col in unknown:
                    u = p0 - c
                    u = u / max(float(np.linalg.norm(u)), 1e-9)
                    los.append((c, v + prm.evade_unknown_speed_m_s * u, r, col))
                c_all = np.vstack([c_all, [x[0] for x in los]])
                v_all = np.vstack([v_all, [x[1] for x in los]])
                r_all = np.concatenate([r_all, [x[2] for x in los]])
                k_all = np.concatenate([k_all, [x[3] for x in los]])
                m_all = np.concatenate([m_all, np.ones(len(los), dtype=bool)])
            # what can come within d_safe over the horizon
            reach = (np.linalg.norm(v_all, axis=1) + max(v_lim, float(np.linalg.norm(v0)))
                     ) * prm.evade_horizon_s + d_safe_m
            near = _clear(p0[None, :], c_all, r_all, k_all) < reach
            if not (near & m_all).any():
                self._heading.pop(i, None)
                continue
            c_, v_, r_, k_, m_ = c_all[near], v_all[near], r_all[near], k_all[near], m_all[near]
            own = rollout_clearance(out[i:i + 1], p0, v0, c_, v_, r_, k_, prm.evade_horizon_s,
                                    prm.evade_response_s, prm.evade_response_z_s,
                                    prm.evade_accel_m_s2,
                                    prm.evade_latency_s)[0]
            # once evading, the command is given back only with room to spare
            release = d_safe_m + (prm.evade_release_m if i in self._heading else 0.0)
            if float(own[m_].min()) >= release:
                self._heading.pop(i, None)
                continue
            cand_rows: list[Array] = []
            # never down while evading (NED: + is down): nothing here knows the ground
            vz_cmd = float(np.clip(out[i, 2], -v_lim, 0.0))
            for vz in sorted({vz_cmd, -min(prm.evade_climb_m_s, v_lim)}):
                v_h = math.sqrt(max(v_lim * v_lim - vz * vz, 0.0))  # within v_lim, 3-D
                cand_rows.append(np.column_stack([v_h * np.cos(heads), v_h * np.sin(heads),
                                                  np.full(len(heads), vz)]))
            cand_rows.append(np.array([[0.0, 0.0, vz_cmd]]))
            cands = np.vstack(cand_rows)
            cand_heads = np.concatenate([heads] * (len(cand_rows) - 1))
            score = rollout_clearance(cands, p0, v0, c_, v_, r_, k_, prm.evade_horizon_s,
                                      prm.evade_response_s, prm.evade_response_z_s,
                                      prm.evade_accel_m_s2,
                                      prm.evade_latency_s).min(axis=1)
            kept = self._heading.get(i)
            if kept is not None:  # the side chosen first, unless another is clearly better
                near_kept = np.abs(np.angle(np.exp(1j * (cand_heads - kept)))) <= math.pi / 3
                score[:-1] = score[:-1] + np.where(near_kept, prm.evade_keep_side_m, 0.0)
            j = int(np.argmax(score))
            if float(score[j]) <= float(own.min()):
                continue  # no escape does better than the command
            out[i] = cands[j]
            if j < len(cand_heads):
                self._heading[i] = float(cand_heads[j])
            evading += 1
        return out, evading
