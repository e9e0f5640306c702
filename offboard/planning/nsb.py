"""Null-space-based (NSB) behavioural formation planner of seed 002.

Each vehicle ``i`` fuses three prioritised tasks into one velocity setpoint:

1. obstacle and inter-vehicle collision avoidance (highest),
2. formation keeping about a virtual leader ``p_c``,
3. goal attraction (lowest),

with the seed's fusion formula

    v_NSB = v_1 + N(J_1) [v_2 + N(J_2) v_3],   v_k = J_k^+ sigma_dot_k,d,
    N(J)  = I - J^+ J,

which guarantees ``J_1 v_NSB = sigma_dot_1,d``: the lower tasks only act in the null
space of the avoidance task and never move a vehicle along an active obstacle normal.

Everything below the planner class is a pure function of arrays, vectorised with the
vehicles on the leading axis (shapes ``(..., k, 3)`` for stacked task Jacobians), so one
implementation serves one vehicle and the whole fleet. World frame NED, metres, seconds.

Choices the seed leaves open, made here:

* The formation centre is a *virtual leader* that moves towards the goal with the
  seed's goal-attraction gain, slowed while vehicles are far from their slots; its
  velocity ``v_c`` is fed forward in the formation task (the seed's "the centroid
  moves independently or its velocity is known").
* With ``J_f = I`` the null space of task 2 is ``{0}``, so task 3 has no effect
  wherever task 2 is on (which, here, is always). The fusion is still computed in full,
  as the seed writes it; goal progress comes from the leader, who is attracted to the
  goal by the same law as task 3.
* Several active avoidance rows (obstacles and neighbours) are stacked into one task
  ``J_1`` (k x 3); ``v_1 = J_1^+ sigma_dot`` is the least-squares solution when k > 3 or
  rows are dependent (then ``J_1 v = sigma_dot`` holds only in the least-squares sense).
* Seed 002's lower-ID rule: an active drone i avoids active drones j < i only. An
  inactive vehicle cannot avoid anyone, so every active drone avoids it regardless of ID.
* With the reference integrated (below), a neighbour row acts on the closer of the
  reference pair and the measured pair, so a lagging vehicle is still kept clear.
* A moving obstacle's estimated velocity is fed forward in its row, so the *relative*
  distance obeys the seed's law: ``J (v_i - v_obs) = lambda_o (d_safe - D)``. For a static
  obstacle this is exactly the seed's row.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from offboard.common.geometry import NoFlyZone
from offboard.planning.base import FleetState, ObstacleEstimate, Route, Setpoints, World
from offboard.planning.params import param

__all__ = [
    "NsbParams",
    "NsbPlanner",
    "RCOND",
    "pinv_task",
    "null_space_projector",
    "fuse_terms",
    "fuse",
    "surface_distance",
    "obstacle_task",
    "avoidance_task",
    "lower_id_rule",
    "formation_task",
    "goal_gain",
    "goal_task",
    "leader_velocity",
    "timed_leader",
    "saturate",
    "saturate_priority",
]

Array = NDArray[np.float64]
Task = tuple[Array, Array]  # (J (..., k, n), sigma_dot (..., k))

RCOND = 1e-6
"""Relative singular-value cut-off of the task pseudo-inverses (as ``np.linalg.pinv``)."""

_UP_NED = np.array([0.0, 0.0, -1.0])
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


# --------------------------------------------------------------------------- NSB algebra


def _pinv(J: Array, rcond: float) -> Array:
    """J^+ for a stack (..., k, n) -> (..., n, k); all-zero matrices get J^+ = 0 cheaply."""
    J = np.asarray(J, dtype=float)
    if J.shape[-2] == 0:
        return np.zeros(J.shape[:-2] + (J.shape[-1], 0))
    if J.ndim == 2:
        if J.shape == (3, 3) and np.array_equal(J, _EYE3):
            return _EYE3  # I^+ = I (the formation and goal tasks), no SVD
        return _pinv(J[None], rcond)[0]
    out = np.zeros(J.shape[:-2] + (J.shape[-1], J.shape[-2]))
    nz = np.any(J != 0.0, axis=(-2, -1))
    if nz.any():
        # J = U S V^T  ->  J^+ = V S^+ U^T, dropping s <= rcond * s_max (as np.linalg.pinv)
        u, s, vt = np.linalg.svd(J[nz], full_matrices=False)
        keep = s > rcond * s[:, :1]
        s_inv = np.divide(1.0, s, out=np.zeros_like(s), where=keep)
        out[nz] = np.swapaxes(vt, -1, -2) @ (s_inv[:, :, None] * np.swapaxes(u, -1, -2))
    return out


def pinv_task(J: Array, sigma_dot: Array, rcond: float = RCOND) -> Array:
    """Minimum-norm velocity of one task: ``v = J^+ sigma_dot`` (seed 002).

    ``J`` (..., k, n), ``sigma_dot`` (..., k) -> ``v`` (..., n). ``J^+`` is the SVD
    pseudo-inverse with singular values below ``rcond * s_max`` dropped, which equals
    ``J^T (J J^T)^-1`` when J has full row rank and is the least-squares solution otherwise.
    """
    return np.einsum("...nk,...k->...n", _pinv(J, rcond), np.asarray(sigma_dot, dtype=float))


def null_space_projector(J: Array, rcond: float = RCOND) -> Array:
    """``N(J) = I - J^+ J`` (..., n, n): orthogonal projector onto the null space of J."""
    J = np.asarray(J, dtype=float)
    return np.eye(J.shape[-1]) - _pinv(J, rcond) @ J


def _stack(a: Array, b: Array) -> Array:
    """Stack two task Jacobians row-wise, broadcasting their batch axes."""
    batch = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, batch + a.shape[-2:])
    b = np.broadcast_to(b, batch + b.shape[-2:])
    return np.concatenate([a, b], axis=-2)


def fuse_terms(
    tasks: Sequence[Task], rcond: float = RCOND, stacked: bool = False
) -> list[Array]:
    """The per-task contributions ``c_k`` of the NSB velocity, ``v_NSB = sum_k c_k``.

    ``tasks`` is priority-ordered (highest first), each ``(J_k (..., k_k, n),
    sigma_dot_k (..., k_k))``; batch axes broadcast. With ``v_k = J_k^+ sigma_dot_k``:

    * ``stacked=False`` (seed 002, nested):
      ``v = v_1 + N_1 [v_2 + N_2 [v_3 + ...]]``, i.e. ``c_k = N_1 N_2 ... N_{k-1} v_k``;
    * ``stacked=True`` (augmented projector):
      ``c_k = N([J_1; ...; J_{k-1}]) v_k``.

    Both give ``J_1 v = J_1 v_1`` (= ``sigma_dot_1`` for full row rank) because every
    ``c_k``, k > 1, lies in the null space of ``J_1``. They coincide when the projectors
    commute, e.g. when a task has ``J = I`` (the planner's formation task).
    """
    if not tasks:
        raise ValueError("fuse needs at least one task")
    terms: list[Array] = []
    proj: Array | None = None  # product N_1 ... N_{k-1} (nested) or N(stack) (stacked)
    j_stack: Array | None = None
    for J, sd in tasks:
        J = np.asarray(J, dtype=float)
        Jp = _pinv(J, rcond)
        v = np.einsum("...nk,...k->...n", Jp, np.asarray(sd, dtype=float))  # v_k = J_k^+ s_k
        terms.append(v if proj is None else np.einsum("...ij,...j->...i", proj, v))
        if stacked:
            j_stack = J if j_stack is None else _stack(j_stack, J)
            proj = null_space_projector(j_stack, rcond)  # N([J_1; ...; J_k])
        else:
            n_k = np.eye(J.shape[-1]) - Jp @ J  # N_k = I - J_k^+ J_k
            proj = n_k if proj is None else proj @ n_k
    return terms


def fuse(tasks: Sequence[Task], rcond: float = RCOND, stacked: bool = False) -> Array:
    """NSB velocity ``v = v_1 + N_1 [v_2 + N_2 v_3]`` (seed 002), generalised to any
    number of priority-ordered tasks; see :func:`fuse_terms`. Returns (..., n)."""
    terms = fuse_terms(tasks, rcond, stacked)
    out = terms[0]
    for c in terms[1:]:
        out = out + c
    return out


# --------------------------------------------------------------------------- task 1


def surface_distance(pos_ned_m: Array, obstacle: ObstacleEstimate) -> tuple[Array, Array]:
    """Signed surface distance D (N,) and its gradient dD/dp (N, 3), unit vectors.

    Sphere: ``D = |p - c| - r``, ``grad = (p - c)/|p - c|``.
    Vertical cylinder from the ground (down = 0) up to ``height_m`` (its centre's down
    coordinate is ignored, as in the simulator): below the top ``D = |p - c|_h - r`` with a
    horizontal gradient; above the top, the distance to the top disc (``D = top - down``,
    gradient up) or, outside the radius, to the top rim. Negative D means inside. At a
    singular point (the centre, the axis) the gradient is chosen as straight up / north.
    """
    p = np.asarray(pos_ned_m, dtype=float)
    c = np.asarray(obstacle.center_ned_m, dtype=float)
    r = float(obstacle.radius_m)
    if obstacle.kind == "sphere":
        d = p - c
        dist = np.sqrt(np.einsum("ni,ni->n", d, d))
        safe = dist > 1e-12
        grad = np.where(safe[:, None], d / np.where(safe, dist, 1.0)[:, None], _UP_NED)
        return dist - r, grad  # D = |p - c| - r,  J = (p - c)^T / |p - c|
    if obstacle.kind != "cylinder":
        raise ValueError(f"unknown obstacle kind {obstacle.kind!r}")
    dh = p[:, :2] - c[:2]
    dist_h = np.hypot(dh[:, 0], dh[:, 1])
    safe = dist_h > 1e-12
    uh = np.where(safe[:, None], dh / np.where(safe, dist_h, 1.0)[:, None], np.array([1.0, 0.0]))
    clear_h = dist_h - r
    top_down = -float(obstacle.height_m)  # -inf for an infinitely tall cylinder
    above = p[:, 2] < top_down
    dz = np.where(above, top_down - p[:, 2], 0.0)  # height above the top, >= 0
    over_disc = above & (clear_h <= 0.0)
    rim = above & ~over_disc
    D = np.where(over_disc, dz, np.where(rim, np.hypot(clear_h, dz), clear_h))
    grad = np.zeros_like(p)
    grad[:, :2] = uh
    grad[over_disc] = _UP_NED
    if rim.any():  # (clear_h uh, -dz) / D: from the rim point to the vehicle
        Dr = D[rim]
        grad[rim, :2] = uh[rim] * (clear_h[rim] / Dr)[:, None]
        grad[rim, 2] = -dz[rim] / Dr
    return D, grad


def _obstacle_rows(
    pos_ned_m: Array,
    obstacles: Sequence[ObstacleEstimate],
    d_safe_m: float,
    lambda_o: float,
    feedforward: bool,
) -> tuple[NDArray[np.bool_], Array, Array]:
    """(active (N, M), J rows (N, M, 3), sigma_dot (N, M)) for every vehicle/obstacle pair."""
    n, m = pos_ned_m.shape[0], len(obstacles)
    D = np.empty((n, m))
    G = np.empty((n, m, 3))
    ff = np.zeros((n, m))
    for k, ob in enumerate(obstacles):
        D[:, k], G[:, k] = surface_distance(pos_ned_m, ob)
        if feedforward:
            # dD/dt = J (v_i - v_obs) = lambda_o (d_safe - D)  =>  J v_i = ... + J v_obs
            ff[:, k] = G[:, k] @ np.asarray(ob.velocity_ned_m_s, dtype=float)
    sd = lambda_o * (d_safe_m - D) + ff  # sigma_dot_o,d = lambda_o (d_safe - D_o,i)
    active: NDArray[np.bool_] = D < d_safe_m
    return active, G, sd


def obstacle_task(
    p_i: Array,
    obstacles: Sequence[ObstacleEstimate],
    neighbours_lower_id: Array,
    d_safe_obstacle_m: float,
    d_safe_vehicle_m: float,
    lambda_o: float,
    feedforward_obstacle_velocity: bool = True,
) -> tuple[Array, Array]:
    """Stacked avoidance task of one vehicle at ``p_i`` (3,): ``(J (k, 3), sigma_dot (k,))``.

    One row per obstacle with surface distance ``D < d_safe_obstacle_m`` (in the order of
    ``obstacles``), then one per neighbour position in ``neighbours_lower_id`` (m, 3) — the
    vehicles this one must avoid — with centre distance ``D < d_safe_vehicle_m``:
    ``J = dD/dp_i`` (unit, from the obstacle to the drone), ``sigma_dot = lambda_o (d_safe -
    D) (+ J v_obs)``. ``k = 0`` when nothing is near. Single-vehicle view of
    :func:`avoidance_task`, which the planner uses.
    """
    p = np.asarray(p_i, dtype=float).reshape(1, 3)
    nb = np.asarray(neighbours_lower_id, dtype=float).reshape(-1, 3)
    act, G, sd = _obstacle_rows(p, obstacles, d_safe_obstacle_m, lambda_o,
                                feedforward_obstacle_velocity)
    d = p - nb  # (m, 3) from neighbour to drone
    dist = np.sqrt(np.einsum("mi,mi->m", d, d))
    near = dist < d_safe_vehicle_m
    gv = _unit_rows(d[near], dist[near])
    J = np.concatenate([G[0, act[0]], gv], axis=0)
    sigma_dot = np.concatenate([sd[0, act[0]], lambda_o * (d_safe_vehicle_m - dist[near])])
    return J, sigma_dot


def _unit_rows(d: Array, dist: Array) -> Array:
    safe = dist > 1e-12
    return np.where(safe[:, None], d / np.where(safe, dist, 1.0)[:, None], _UP_NED)


def lower_id_rule(active: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``avoids[i, j]``: drone i must avoid drone j (seed 002's lower-ID rule).

    True for active i and j < i; and for any inactive j != i (it cannot avoid anyone).
    """
    act = np.asarray(active, dtype=bool)
    n = act.shape[0]
    avoids = np.tri(n, n, -1, dtype=bool) | ~act[None, :]
    avoids &= act[:, None]
    np.fill_diagonal(avoids, False)
    return avoids


def avoidance_task(
    pos_ned_m: Array,
    obstacles: Sequence[ObstacleEstimate],
    avoids: NDArray[np.bool_],
    d_safe_obstacle_m: float,
    d_safe_vehicle_m: float,
    lambda_o: float,
    feedforward_obstacle_velocity: bool = True,
    vel_ned_m_s: Array | None = None,
    actual_pos_ned_m: Array | None = None,
) -> tuple[Array, Array]:
    """Task 1 of the whole fleet: ``(J (N, K, 3), sigma_dot (N, K))``, zero-padded.

    With ``actual_pos_ned_m`` (N, 3), the vehicles' measured positions when
    ``pos_ned_m`` are the references they track, each neighbour row takes its distance
    and direction from the closer of the reference pair and the vehicle pair: a vehicle
    that lags its reference is kept clear by its own position, not only by a reference
    that may be metres ahead of it. Obstacle rows stay on ``pos_ned_m``.

    With ``vel_ned_m_s`` (N, 3), a neighbour's velocity is fed forward in its row,
    ``sigma_dot = lambda_o (d_safe - D) + J v_j``, as a moving obstacle's is: the
    distance then follows seed 002's law even while the lower-ID neighbour, which does
    not avoid, closes in.

    Vehicle i's active rows (obstacles first, then neighbours j with ``avoids[i, j]``, in
    index order; see :func:`obstacle_task`) fill ``J[i, :k_i]``; rows ``k_i..K-1`` are zero,
    which leaves ``J^+``, ``J^+ J`` and hence the fusion unchanged. ``K = max_i k_i``
    (possibly 0). Only the pairs within ``d_safe_vehicle_m`` are expanded to 3-vectors.
    """
    p = np.asarray(pos_ned_m, dtype=float)
    n = p.shape[0]
    q = None if actual_pos_ned_m is None else np.asarray(actual_pos_ned_m, dtype=float)
    act_o, G, sd_o = _obstacle_rows(p, obstacles, d_safe_obstacle_m, lambda_o,
                                    feedforward_obstacle_velocity)
    own_o, idx_o = np.nonzero(act_o)

    def sq_dist(x: Array) -> Array:  # |x_i - x_j|^2 = |x_i|^2 + |x_j|^2 - 2 x_i.x_j
        sq = np.einsum("ni,ni->n", x, x)
        return sq[:, None] + sq[None, :] - 2.0 * (x @ x.T)

    d2 = sq_dist(p) if q is None else np.minimum(sq_dist(p), sq_dist(q))
    own_v, idx_v = np.nonzero(avoids & (d2 < (d_safe_vehicle_m + 1e-6) ** 2))
    d = p[own_v] - p[idx_v]  # then exact for the near pairs
    dist = np.sqrt(np.einsum("mi,mi->m", d, d))
    if q is not None:
        dq = q[own_v] - q[idx_v]
        dist_q = np.sqrt(np.einsum("mi,mi->m", dq, dq))
        closer = dist_q < dist
        d = np.where(closer[:, None], dq, d)
        dist = np.where(closer, dist_q, dist)
    keep = dist < d_safe_vehicle_m
    own_v, idx_v, d, dist = own_v[keep], idx_v[keep], d[keep], dist[keep]

    owner = np.concatenate([own_o, own_v])
    units = _unit_rows(d, dist)
    rows = np.concatenate([G[own_o, idx_o], units], axis=0)
    rate_v = lambda_o * (d_safe_vehicle_m - dist)
    if vel_ned_m_s is not None and units.size:
        rate_v = rate_v + np.einsum("mi,mi->m", units, np.asarray(vel_ned_m_s)[idx_v])
    rates = np.concatenate([sd_o[own_o, idx_o], rate_v])
    if owner.size == 0:
        return np.zeros((n, 0, 3)), np.zeros((n, 0))
    order = np.argsort(owner, kind="stable")
    owner, rows, rates = owner[order], rows[order], rates[order]
    counts = np.bincount(owner, minlength=n)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(owner.size) - start[owner]
    k = int(counts.max())
    J = np.zeros((n, k, 3))
    sigma_dot = np.zeros((n, k))
    J[owner, slot] = rows
    sigma_dot[owner, slot] = rates
    return J, sigma_dot


# --------------------------------------------------------------------------- tasks 2, 3


def formation_task(
    pos_ned_m: Array, p_c_ned_m: Array, v_c_ned_m_s: Array, offsets_ned_m: Array, lambda_f: float
) -> Array:
    """Task 2 desired rate (N, 3) with ``J_f = I``:
    ``sigma_dot_f,d = v_c + lambda_f (d_f,i - (p_i - p_c))`` (seed 002 plus the leader's
    velocity fed forward, so a moving formation has no steady-state lag)."""
    return np.asarray(v_c_ned_m_s) + lambda_f * (
        np.asarray(offsets_ned_m) - (np.asarray(pos_ned_m) - np.asarray(p_c_ned_m))
    )


def goal_gain(dist_m: Array | float, v_max_m_s: float, r_d_m: float) -> Array:
    """``lambda_d = v_max / sqrt(|p_d - p|^2 + r_d^2)`` (seed 002), 1/s."""
    return v_max_m_s / np.sqrt(np.square(dist_m) + r_d_m * r_d_m)


def goal_task(pos_ned_m: Array, p_d_ned_m: Array, v_max_m_s: float, r_d_m: float) -> Array:
    """Task 3 desired rate (..., 3) with ``J_d = I``: ``lambda_d (p_d,i - p_i)``; its norm
    ``v_max |e| / sqrt(|e|^2 + r_d^2)`` tends to ``v_max`` far away, ``v_max/sqrt(2)`` at r_d."""
    e = np.asarray(p_d_ned_m, dtype=float) - np.asarray(pos_ned_m, dtype=float)
    dist = np.sqrt(np.einsum("...i,...i->...", e, e))
    return goal_gain(dist, v_max_m_s, r_d_m)[..., None] * e


def leader_velocity(
    p_c_ned_m: Array,
    target_ned_m: Array,
    e_max_m: float,
    v_max_m_s: float,
    r_d_m: float,
    wait_error_m: float,
) -> Array:
    """Virtual leader velocity (3,): the goal law, slowed while the formation is off its slots:

    ``v_c = v_max (g - p_c) / sqrt(|g - p_c|^2 + r_d^2) / (1 + (e_max / e_wait)^2)``.
    """
    e = np.asarray(target_ned_m, dtype=float) - np.asarray(p_c_ned_m, dtype=float)
    wait = 1.0 / (1.0 + (e_max_m / wait_error_m) ** 2)
    return goal_task(np.zeros(3), e, v_max_m_s, r_d_m) * wait


def timed_leader(t_s: float, times_s: Array, points_ned_m: Array) -> tuple[Array, Array, int]:
    """Piecewise-linear time-parameterised path: ``(position (3,), velocity (3,), next)``.

    ``points_ned_m`` (K, 3) at ``times_s`` (K,), increasing. Before the first time the
    leader holds the first point; after the last it holds the last point with zero
    velocity (clamped). ``next`` is the index of the waypoint being flown to.
    """
    ts = np.asarray(times_s, dtype=float)
    pts = np.asarray(points_ned_m, dtype=float)
    if t_s <= ts[0]:
        return pts[0].copy(), np.zeros(3), 0
    if t_s >= ts[-1]:
        return pts[-1].copy(), np.zeros(3), len(ts) - 1
    k = int(np.searchsorted(ts, t_s, side="right"))  # ts[k-1] <= t < ts[k]
    slope = (pts[k] - pts[k - 1]) / (ts[k] - ts[k - 1])
    return pts[k - 1] + slope * (t_s - ts[k - 1]), slope, k


# --------------------------------------------------------------------------- saturation


def saturate(vel_ned_m_s: Array, v_max_m_s: float) -> Array:
    """Scale each velocity (..., 3) down to at most ``v_max``, keeping its direction."""
    v = np.asarray(vel_ned_m_s, dtype=float)
    speed = np.sqrt(np.einsum("...i,...i->...", v, v))
    scale = np.minimum(1.0, v_max_m_s / np.maximum(speed, 1e-300))
    return v * scale[..., None]


def saturate_priority(v1: Array, v_rest: Array, v_max_m_s: float) -> Array:
    """Priority-preserving saturation ``v = s_1 v_1 + a v_rest`` (not in the seed).

    ``v_1`` is kept whole if ``|v_1| <= v_max`` (else scaled to ``v_max``) and only the
    null-space part ``v_rest`` (orthogonal to ``v_1``) is shrunk to fit:
    ``a = min(1, sqrt(v_max^2 - |s_1 v_1|^2) / |v_rest|)``; so ``J_1 v = sigma_dot_1``
    survives saturation whenever ``|v_1| <= v_max``.
    """
    v1s = saturate(v1, v_max_m_s)
    room = np.sqrt(np.maximum(v_max_m_s**2 - np.einsum("...i,...i->...", v1s, v1s), 0.0))
    rest = np.sqrt(np.einsum("...i,...i->...", v_rest, v_rest))
    a = np.minimum(1.0, room / np.maximum(rest, 1e-300))
    return v1s + v_rest * a[..., None]


# --------------------------------------------------------------------------- planner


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
        True, doc="add J v_j to a neighbour's row")
    avoid_closer_position: bool = param(
        True, doc="neighbour rows use the closer of the reference and vehicle pairs")

    def __post_init__(self) -> None:
        for name in ("lambda_o", "lambda_f", "r_d_m", "leader_wait_error_m", "rcond",
                     "tracking_gain", "reference_leash_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"NsbParams.{name} must be > 0, got {getattr(self, name)!r}")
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

    def __init__(self, params: NsbParams | None = None) -> None:
        self.params = params if params is not None else NsbParams()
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
        self.reference_ned_m = pos.copy()
        self._reference_vel = np.zeros_like(self.reference_ned_m)
        self._ready = True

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

        # task 1: stacked avoidance rows, J_o (N, K, 3), sigma_dot_o (N, K)
        neighbour_vel = None
        if prm.feedforward_neighbour_velocity:
            neighbour_vel = (self._reference_vel if prm.integrate_reference
                             else np.asarray(fleet.vel_ned_m_s, dtype=float))
            neighbour_vel = np.where(act[:, None], neighbour_vel, 0.0)
        guard = measured if prm.integrate_reference and prm.avoid_closer_position else None
        obstacles = tuple(world.obstacles) + tuple(_zone_obstacle(z) for z in world.no_fly_zones)
        J_o, s_o = avoidance_task(pos, obstacles, lower_id_rule(act),
                                  world.d_safe_obstacle_m, world.d_safe_vehicle_m,
                                  prm.lambda_o, prm.feedforward_obstacle_velocity,
                                  neighbour_vel, guard)
        if world.formation_offsets_ned_m is not None:
            offsets = self._offsets(fleet, world)
            target = self._advance_leader(float(t_s), dt, pos, act, offsets, world, v_max)
            p_c, v_c = self.leader_pos_ned_m, self.leader_vel_ned_m_s
            # task 2: J_f = I, sigma_dot_f = v_c + lambda_f (d_f,i - (p_i - p_c))
            s_f = formation_task(pos, p_c, v_c, offsets, prm.lambda_f)
            # task 3: J_d = I, sigma_dot_d = lambda_d (p_d,i - p_i), p_d,i = goal + d_f,i
            s_d = goal_task(pos, target + offsets, v_max, prm.r_d_m)
            tasks = [(J_o, s_o), (_EYE3, s_f), (_EYE3, s_d)]
        else:
            # no formation: task 2 is each vehicle's own goal law (timed routes: their
            # path's velocity fed forward, as the leader's in the formation task)
            p_d, v_d = self._advance_vehicle_goals(float(t_s), pos, world)
            s_d = v_d + goal_task(pos, p_d, v_max, prm.r_d_m)
            tasks = [(J_o, s_o), (_EYE3, s_d)]
        # v = v_o + N(J_o) [v_f + N(J_f) v_d]
        terms = fuse_terms(tasks, prm.rcond, prm.stacked_projectors)
        v_o = np.broadcast_to(terms[0], (n, 3))
        rest = terms[1]
        for extra in terms[2:]:
            rest = rest + extra
        if prm.saturation == "scale":
            vel = saturate(v_o + rest, v_max)
        else:
            vel = saturate_priority(v_o, rest, v_max)
        vel = np.where(act[:, None], vel, 0.0)
        if prm.integrate_reference:
            # the vehicle tracks the reference: v = v_NSB + k (p_ref - p)
            cmd = saturate(vel + prm.tracking_gain * (pos - measured), v_max)
            self.reference_ned_m = pos
            self._reference_vel = vel
            vel = np.where(act[:, None], cmd, 0.0)
        return Setpoints(vel_ned_m_s=vel, yaw_rad=np.full(n, np.nan),
                         diagnostics={"avoidance_rows": int(np.count_nonzero(
                             np.any(J_o != 0.0, axis=2)))})

    # -- goals ---------------------------------------------------------------------------

    def _advance_leader(self, t_s: float, dt: float, pos: Array, act: NDArray[np.bool_],
                        offsets: Array, world: World, v_max: float) -> Array:
        """Move the virtual leader to time t; returns the goal point of task 3."""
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
            err = pos[act] - p_c - offsets[act]  # e_i = p_i - p_c - d_f,i
            e_max = float(np.sqrt(np.einsum("ni,ni->n", err, err).max()))
        else:
            e_max = 0.0
        self.leader_vel_ned_m_s = leader_velocity(p_c, target, e_max, v_max,
                                                  self.params.r_d_m,
                                                  self.params.leader_wait_error_m)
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
