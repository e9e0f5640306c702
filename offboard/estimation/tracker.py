"""Obstacle tracks from the vehicles' detections: filterpy Kalman filters in the world frame.

Each detection (OBSTACLE_DISTANCE_3D, body FRD, unlabelled) is taken into the common
world NED frame with the sensing vehicle's attitude (roll, pitch, yaw) and position at
the detection's time. Detections that match a fleet member or a declared obstacle are
dropped: those are known already. The rest are associated with tracks, one sensor
scan (one vehicle, one time) at a time, so detections of one obstacle from several
vehicles fuse into one track:

* every track's position and covariance are carried to the scan's time (the filters
  themselves are predicted when a detection is theirs);
* a detection may go to a track only inside the track's chi-square gate on the squared
  Mahalanobis distance of the innovation (3 degrees of freedom);
* global nearest neighbour: :func:`scipy.optimize.linear_sum_assignment` on those
  distances picks the pairs;
* a detection left over starts a tentative track.

Lifecycle: a tentative track is confirmed after ``confirm_hits`` (M) hits within its
first ``confirm_window`` (N) chances to be seen (scans of a vehicle whose field of view
held it), and deleted if it has not after N. Any track is deleted when it has had no
hit for ``max_silent_s`` while some vehicle's sensor should have seen it (counted from
when it last came into view), or when it has been out of every sensor's view for
``max_unseen_s``.

The motion model is constant velocity (a filterpy ``KalmanFilter``, state position and
velocity), or filterpy's ``IMMEstimator`` of a constant-velocity and a
constant-acceleration model for manoeuvring obstacles (both on the nine-state position,
velocity, acceleration vector; the constant-velocity model keeps the acceleration at
zero). Process noise is the discrete white-noise model of the highest derivative.

Pure: no sockets, no clocks; time is the detections' and the ticks' vehicle time.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.domain import FleetState, ObstacleEstimate, SensedObstacle
from offboard.estimation.tracker_config import TrackerConfig

__all__ = ["TrackerConfig", "Track", "Tracker", "world_point", "rotation_frd_to_ned",
           "rotations_frd_to_ned", "TRACK_ID_BASE"]

Array = NDArray[np.float64]

TRACK_ID_BASE = 100_000  # track ids start here, clear of the ids a mission declares
_NO_MATCH = 1e12


def rotation_frd_to_ned(roll: float, pitch: float, yaw: float) -> Array:
    """R such that v_ned = R @ v_frd (ZYX Euler angles, as MAVLink ATTITUDE)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def rotations_frd_to_ned(euler: Array) -> Array:
    """(K, 3, 3) rotations of :func:`rotation_frd_to_ned` for (K, 3) roll, pitch, yaw."""
    cr, sr = np.cos(euler[:, 0]), np.sin(euler[:, 0])
    cp, sp = np.cos(euler[:, 1]), np.sin(euler[:, 1])
    cy, sy = np.cos(euler[:, 2]), np.sin(euler[:, 2])
    return np.stack([
        np.stack([cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy], axis=1),
        np.stack([cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy], axis=1),
        np.stack([-sp, sr * cp, cr * cp], axis=1),
    ], axis=1)


def world_point(d: SensedObstacle) -> Array | None:
    """The detection in world NED, or None when the vehicle's pose was not known."""
    pos, eul = d.vehicle_pos_ned_m, d.vehicle_euler_rad
    if pos is None or eul is None or not all(map(math.isfinite, (*pos, *eul, *d.rel_frd_m))):
        return None
    return np.asarray(pos, dtype=float) + rotation_frd_to_ned(*eul) @ np.asarray(d.rel_frd_m)


def _white_noise_q(dt: float, order: int) -> Array:
    """Per-axis discrete white-noise Q (unit spectral density) for position..(order) states,
    driven by the highest derivative: order 1 (cv, 2x2) or 2 (ca, 3x3)."""
    if order == 1:
        return np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    return np.array([[dt**4 / 4, dt**3 / 2, dt**2 / 2],
                     [dt**3 / 2, dt**2, dt],
                     [dt**2 / 2, dt, 1.0]])


class _Model:
    """F(dt), Q(dt) of one motion model over ``dim`` = 6 (cv) or 9 (cv or ca) states.

    Scans come at a few sensor rates, so the matrices of recent time steps are kept."""

    def __init__(self, kind: str, dim: int, sigma: float) -> None:
        self.kind, self.dim, self.sigma = kind, dim, sigma
        self._cache: dict[float, tuple[Array, Array]] = {}

    def fq(self, dt: float) -> tuple[Array, Array]:
        key = round(dt, 5)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        k = self.dim // 3  # derivatives per axis: 2 or 3
        f1 = np.eye(k)
        f1[0, 1] = dt
        if self.kind == "ca":
            f1[0, 2] = 0.5 * dt * dt
            f1[1, 2] = dt
            q1 = _white_noise_q(dt, 2)
        else:
            q1 = np.zeros((k, k))
            q1[:2, :2] = _white_noise_q(dt, 1)
            if k == 3:
                f1[2, 2] = 0.0  # cv on the nine-state vector: no acceleration
        q1 = q1 * self.sigma**2
        # state order: x, y, z, vx, vy, vz[, ax, ay, az]
        out = (np.asarray(np.kron(f1, np.eye(3)), dtype=float),
               np.asarray(np.kron(q1, np.eye(3)), dtype=float))
        if len(self._cache) > 64:
            self._cache.clear()
        self._cache[key] = out
        return out


@dataclass
class Track:
    """One obstacle as the tracker follows it."""

    track_id: int
    created_s: float
    t_s: float  # the filter's time
    filt: Any  # KalmanFilter or IMMEstimator
    models: tuple[Any, ...]  # _Model per filter (one for cv)
    confirmed: bool = False
    hits: int = 1
    chances: int = 1  # scans that could have seen it (the first hit counts)
    recent: deque[bool] = field(default_factory=lambda: deque(maxlen=64))
    last_hit_s: float = 0.0
    last_in_view_s: float = 0.0
    in_view_since_s: float = -math.inf  # when it last came (back) into some sensor's view
    in_view: bool = True

    @property
    def x(self) -> Array:
        return np.asarray(self.filt.x, dtype=float).reshape(-1)

    @property
    def P(self) -> Array:
        return np.asarray(self.filt.P, dtype=float)

    @property
    def status(self) -> str:
        return "confirmed" if self.confirmed else "tentative"

    def predict_to(self, t_s: float) -> None:
        dt = t_s - self.t_s
        if dt <= 1e-6:  # a scan stamped at or before the filter's time: updated as is
            return
        if len(self.models) == 1:
            F, Q = self.models[0].fq(dt)
            self.filt.predict(F=F, Q=Q)
        else:
            for f, m in zip(self.filt.filters, self.models):
                f.F, f.Q = m.fq(dt)
            self.filt.predict()
        self.t_s = t_s

    def state_at(self, t_s: float) -> tuple[Array, Array]:
        """(x, P) predicted to ``t_s`` without changing the track (constant velocity from
        the combined estimate; no acceleration extrapolated past the filter's time)."""
        x, P = self.x, self.P
        dt = max(0.0, t_s - self.t_s)
        if dt == 0.0:
            return x, P
        F, Q = self.models[0].fq(dt)  # cv: the acceleration is not integrated
        if len(x) == 9:  # (and kept as estimated)
            F = F.copy()
            F[6:, 6:] = np.eye(3)
        return np.asarray(F @ x, dtype=float), np.asarray(F @ P @ F.T + Q, dtype=float)

    def position_at(self, t_s: float) -> tuple[Array, Array]:
        """Predicted position (3,) and its covariance (3, 3) at ``t_s``."""
        x, P = self.state_at(t_s)
        return x[:3], P[:3, :3]


class Tracker:
    """Tracks of the obstacles the fleet senses; see the module's text."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = c = config or TrackerConfig()
        self.tracks: list[Track] = []
        self._next_id = TRACK_ID_BASE
        # filterpy and scipy's optimize and stats take most of a second to import: here,
        # when the fleet is made, before any tick (inside one, at the first detection, it
        # would stall the setpoint stream past an autopilot's offboard timeout), and not
        # at all for a command that only imports the fleet
        from filterpy.kalman import IMMEstimator, KalmanFilter
        from scipy.optimize import linear_sum_assignment
        from scipy.stats import chi2

        self._kalman, self._imm, self._assign = KalmanFilter, IMMEstimator, \
            linear_sum_assignment
        self._gate = float(chi2.ppf(c.gate_probability, 3))
        # the motion models, shared by every track (and their matrices cached by dt)
        self._models: tuple[Any, ...] = (
            (_Model("cv", 6, c.process_noise_m_s2),) if c.model == "cv"
            else (_Model("cv", 9, c.process_noise_m_s2), _Model("ca", 9, c.manoeuvre_noise_m_s3)))
        self._R = np.eye(3) * c.measurement_noise_m**2
        self._cos_half_fov = math.cos(math.radians(c.sensor_fov_deg) / 2.0)
        self._fov_margin_m = 2.0 * c.measurement_noise_m
        self.deleted = 0  # tracks deleted so far
        self._version = 0  # bumped whenever a filter or the track list changes
        self._cache: tuple[tuple[float, int], tuple[Array, Array, Array, Array]] | None = None
        self.excluded_fleet = 0  # detections dropped as fleet members
        self.excluded_declared = 0  # ... as declared obstacles
        self.no_pose = 0  # ... for want of the vehicle's pose

    # ------------------------------------------------------------------ filters
    def _new_filter(self, z: Array) -> tuple[Any, tuple[Any, ...]]:
        c = self.config
        dim = 6 if c.model == "cv" else 9
        P0 = np.zeros((dim, dim))
        P0[:3, :3] = self._R
        P0[3:6, 3:6] = np.eye(3) * c.initial_speed_m_s**2
        if dim == 9:
            P0[6:, 6:] = np.eye(3) * (c.manoeuvre_noise_m_s3 * 0.5) ** 2
        H = np.zeros((3, dim))
        H[:, :3] = np.eye(3)
        models = self._models
        filters = []
        for m in models:
            kf = self._kalman(dim_x=dim, dim_z=3)
            kf.x = np.zeros((dim, 1))
            kf.x[:3, 0] = z
            kf.P = P0.copy()
            kf.H = H
            kf.R = self._R.copy()
            kf.F, kf.Q = m.fq(0.0)
            filters.append(kf)
        if len(filters) == 1:
            return filters[0], models
        p = c.imm_switch_probability
        M = np.array([[1.0 - p, p], [p, 1.0 - p]])
        return self._imm(filters, np.array([0.9, 0.1]), M), models

    # ------------------------------------------------------------------ input
    def _in_view_many(self, p: Array, pos: Array, yaw: float) -> NDArray[np.bool_]:
        """Which of the points ``p`` (K, 3) a sensor at ``pos`` heading ``yaw`` should
        see (a level field of view about the heading; the margin keeps the edges, where
        a detection comes and goes, from counting as misses)."""
        d = p - pos
        dist = np.linalg.norm(d, axis=1)
        fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        with np.errstate(invalid="ignore", divide="ignore"):
            cos_ang = np.where(dist > 1e-9, (d @ fwd) / dist, 1.0)
        return ((dist <= self.config.sensor_range_m - self._fov_margin_m)
                & (cos_ang >= self._cos_half_fov + 0.02))

    # ------------------------------------------------------------------ the step
    def step(self, t_s: float, detections: Sequence[SensedObstacle],
             fleet: FleetState | None = None,
             declared: Sequence[ObstacleEstimate] = ()) -> None:
        """Take the detections received since the last step, then age the tracks to
        vehicle time ``t_s`` (deletions). ``fleet`` (at its own ``t_s``) and ``declared``
        (as of ``t_s``) are what detections are checked against before tracking."""
        if detections:
            self._take(detections, fleet, declared, t_s)
        self._age(t_s, fleet)

    def _take(self, detections: Sequence[SensedObstacle], fleet: FleetState | None,
              declared: Sequence[ObstacleEstimate], t_s: float) -> None:
        dets = [d for d in detections
                if d.vehicle_pos_ned_m is not None and d.vehicle_euler_rad is not None]
        self.no_pose += len(detections) - len(dets)
        if not dets:
            return
        # all detections into the world frame at once
        pos = np.array([d.vehicle_pos_ned_m for d in dets], dtype=float)
        eul = np.array([d.vehicle_euler_rad for d in dets], dtype=float)
        rel = np.array([d.rel_frd_m for d in dets], dtype=float)
        t_det = np.array([d.t_s for d in dets], dtype=float)
        z = pos + np.einsum("kij,kj->ki", rotations_frd_to_ned(eul), rel)
        ok = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(eul), axis=1)
        self.no_pose += int(np.count_nonzero(~ok))
        # what was seen is checked where it was seen, before any shift to a centre
        sensing = np.array([d.vehicle for d in dets], dtype=int)
        known = self._known_many(z, t_det, sensing, fleet, declared, t_s)
        r = self.config.obstacle_radius_m
        if self.config.detection_point == "surface" and r > 0.0:
            sight = z - pos
            n = np.linalg.norm(sight, axis=1, keepdims=True)
            z = z + r * sight / np.maximum(n, 1e-9)
        scans: dict[tuple[float, int], list[Array]] = {}
        poses: dict[tuple[float, int], tuple[Array, float]] = {}
        for k, d in enumerate(dets):
            if not ok[k]:
                continue
            key = (d.t_s, d.vehicle)
            poses[key] = (pos[k], float(eul[k, 2]))
            zs = scans.setdefault(key, [])  # a scan of known things only still counts
            if not known[k]:
                zs.append(z[k])
        for key in sorted(scans):
            self._scan(key[0], scans[key], *poses[key])

    def _known_many(self, z: Array, t_det: Array, sensing: NDArray[np.int_],
                    fleet: FleetState | None, declared: Sequence[ObstacleEstimate],
                    t_s: float) -> NDArray[np.bool_]:
        """Which of the points ``z`` (K, 3), seen at ``t_det`` (K,) by vehicles
        ``sensing`` (K,), are another fleet member or a declared obstacle (as of ``t_s``,
        moved on to each detection's time). A vehicle's own position is not compared:
        whatever it sees close by is not itself."""
        c = self.config
        known = np.zeros(len(z), dtype=bool)
        if fleet is not None and fleet.n:
            ahead = (t_det - fleet.t_s)[:, None, None]
            members = fleet.pos_ned_m[None] + np.nan_to_num(fleet.vel_ned_m_s)[None] * ahead
            gap = np.linalg.norm(members - z[:, None, :], axis=2)  # (K, N), NaN for unknown
            own = (sensing >= 0) & (sensing < fleet.n)
            gap[np.nonzero(own)[0], sensing[own]] = np.inf
            with np.errstate(invalid="ignore"):
                fleet_hit = np.any(gap <= c.fleet_exclusion_m, axis=1)
            self.excluded_fleet += int(np.count_nonzero(fleet_hit))
            known |= fleet_hit
        if declared:
            centre = np.array([o.center_ned_m for o in declared], dtype=float)
            vel = np.array([o.velocity_ned_m_s for o in declared], dtype=float)
            radius = np.array([o.radius_m for o in declared], dtype=float)
            cyl = np.array([o.kind == "cylinder" for o in declared])
            # a cylinder stands on the ground (down 0), height_m tall (as geometry.py)
            top = -np.array([o.height_m for o in declared], dtype=float)
            c_at = centre[None] + vel[None] * (t_det - t_s)[:, None, None]  # (K, M, 3)
            d = z[:, None, :] - c_at
            sphere_gap = np.linalg.norm(d, axis=2) - radius
            side = np.hypot(d[:, :, 0], d[:, :, 1]) - radius
            above = top[None, :] - z[:, 2:3]  # > 0 above a cylinder's top (NED)
            cyl_gap = np.where(above > 0, np.maximum(side, above), side)
            gap = np.where(cyl[None, :], cyl_gap, sphere_gap)
            decl_hit = np.any(gap <= c.declared_exclusion_m, axis=1) & ~known
            self.excluded_declared += int(np.count_nonzero(decl_hit))
            known |= decl_hit
        return known

    def _predicted(self, t_s: float) -> tuple[Array, Array]:
        """Every track's position (T, 3) and its covariance (T, 3, 3), carried to ``t_s``
        at constant velocity, for gating and the field-of-view test; the filters
        themselves are predicted only when a detection is theirs."""
        pos, cov, _x, _pvv = self._predicted_all(t_s)
        return pos, cov

    def _predicted_all(self, t_s: float) -> tuple[Array, Array, Array, Array]:
        """(position, its covariance, the filters' states (T, 6), velocity covariance),
        kept until a filter or the track list changes."""
        key = (t_s, self._version)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        x = np.array([tr.x[:6] for tr in self.tracks]).reshape(-1, 6)
        P = np.array([tr.P[:6, :6] for tr in self.tracks]).reshape(-1, 6, 6)
        dt = np.maximum(0.0, t_s - np.array([tr.t_s for tr in self.tracks]))
        sig2 = np.array([tr.models[0].sigma ** 2 for tr in self.tracks])
        d = dt[:, None, None]
        pos = x[:, :3] + x[:, 3:6] * dt[:, None]
        pxv = P[:, :3, 3:6]
        eye = np.eye(3)
        cov = (P[:, :3, :3] + d * (pxv + pxv.transpose(0, 2, 1)) + d * d * P[:, 3:6, 3:6]
               + (sig2 * dt**4 / 4.0)[:, None, None] * eye)
        pvv = P[:, 3:6, 3:6] + (sig2 * dt**2)[:, None, None] * eye
        out = (pos, cov, x, pvv)
        self._cache = (key, out)
        return out

    def _scan(self, t_s: float, zs: list[Array], pos: Array, yaw: float) -> None:
        tracks = self.tracks
        used = np.zeros(len(zs), dtype=bool)
        hit = np.zeros(len(tracks), dtype=bool)
        if tracks:
            p_pred, cov = self._predicted(t_s)
            if zs:
                Z = np.array(zs)
                S_inv = np.linalg.inv(cov + self._R)  # (T, 3, 3)
                nu = Z[None, :, :] - p_pred[:, None, :]  # (T, D, 3)
                d2 = np.einsum("tdi,tij,tdj->td", nu, S_inv, nu)
                cost = np.where(d2 <= self._gate, d2, _NO_MATCH)
                rows, cols = self._assign(cost)
                for i, j in zip(rows.tolist(), cols.tolist()):
                    if cost[i, j] >= _NO_MATCH:
                        continue
                    tr = tracks[i]
                    tr.predict_to(t_s)
                    tr.filt.update(Z[j].reshape(3, 1))
                    self._version += 1
                    tr.hits += 1
                    tr.last_hit_s = tr.last_in_view_s = t_s
                    hit[i] = used[j] = True
            seen = self._in_view_many(p_pred, pos, yaw)
            for i, tr in enumerate(tracks):
                if hit[i] or seen[i]:
                    self._chance(tr, bool(hit[i]))
        for j, z in enumerate(zs):
            if not used[j]:
                filt, models = self._new_filter(z)
                tr = Track(self._next_id, t_s, t_s, filt, models, last_hit_s=t_s,
                           last_in_view_s=t_s, confirmed=self.config.confirm_hits <= 1)
                tr.recent.append(True)
                self._next_id += 1
                self.tracks.append(tr)
                self._version += 1

    def _chance(self, tr: Track, hit: bool) -> None:
        c = self.config
        tr.recent.append(hit)
        tr.chances += 1
        if not tr.confirmed and tr.chances <= c.confirm_window:
            if sum(tr.recent) >= c.confirm_hits:
                tr.confirmed = True

    def _age(self, t_s: float, fleet: FleetState | None) -> None:
        c = self.config
        if not self.tracks:
            return
        p, _cov, x, _pvv = self._predicted_all(t_s)
        finite = np.all(np.isfinite(x), axis=1)
        seen = np.zeros(len(self.tracks), dtype=bool)
        if fleet is not None:
            for i in range(fleet.n):
                if fleet.active[i] and np.all(np.isfinite(fleet.pos_ned_m[i])):
                    seen |= self._in_view_many(p, fleet.pos_ned_m[i], float(fleet.yaw_rad[i]))
        keep: list[Track] = []
        for k, tr in enumerate(self.tracks):
            if seen[k]:
                if t_s - tr.last_in_view_s > 1e-9 and not tr.in_view:
                    tr.in_view_since_s = t_s  # back in view: its silence counts from now
                tr.last_in_view_s = t_s
            tr.in_view = bool(seen[k])
            silent = (bool(seen[k])
                      and t_s - max(tr.last_hit_s, tr.in_view_since_s) > c.max_silent_s)
            unseen = t_s - tr.last_in_view_s > c.max_unseen_s
            failed = (not tr.confirmed and tr.chances >= c.confirm_window
                      and sum(tr.recent) < c.confirm_hits)
            if silent or unseen or failed or not finite[k]:
                self.deleted += 1
                continue
            keep.append(tr)
        if len(keep) != len(self.tracks):
            self._version += 1
        self.tracks = keep

    # ------------------------------------------------------------------ output
    def estimates(self, t_s: float) -> tuple[ObstacleEstimate, ...]:
        """The confirmed tracks at ``t_s``, as obstacles for the planners (carried to
        ``t_s`` at constant velocity)."""
        if not self.tracks:
            return ()
        pos, cov, x, pvv = self._predicted_all(t_s)
        r = self.config.obstacle_radius_m
        return tuple(
            ObstacleEstimate(tr.track_id, "sphere", pos[k].copy(), r, x[k, 3:6].copy(),
                             position_cov_m2=cov[k].copy(), velocity_cov_m2_s2=pvv[k].copy(),
                             source="track")
            for k, tr in enumerate(self.tracks) if tr.confirmed)

    def to_json(self, t_s: float) -> dict[str, Any]:
        """Every track (tentative ones too) at ``t_s``, as recorded on ``/tracks``."""
        rows = []
        if self.tracks:
            pos, cov, x, pvv = self._predicted_all(t_s)
        for k, tr in enumerate(self.tracks):
            row: dict[str, Any] = {
                "id": tr.track_id, "status": tr.status,
                "position_ned_m": pos[k].tolist(), "velocity_ned_m_s": x[k, 3:6].tolist(),
                "position_cov_m2": cov[k].tolist(),
                "velocity_cov_m2_s2": pvv[k].tolist(),
                "radius_m": self.config.obstacle_radius_m,
                "hits": tr.hits, "age_s": t_s - tr.created_s,
                "since_hit_s": t_s - tr.last_hit_s}
            if isinstance(tr.filt, self._imm):
                row["model_probabilities"] = np.asarray(tr.filt.mu).tolist()
            rows.append(row)
        return {"vehicle_time_s": t_s, "model": self.config.model, "tracks": rows,
                "deleted": self.deleted, "excluded_fleet": self.excluded_fleet,
                "excluded_declared": self.excluded_declared}
