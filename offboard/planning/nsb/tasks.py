"""The tasks of seed 002: task 1's obstacle rows and seed 002's lower-ID neighbour rows,
task 2 (formation keeping about the virtual leader) and task 3 (goal attraction), and
the leader's motion. World frame NED, metres, seconds."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from offboard.common.geometry import surface_distance
from offboard.domain import ObstacleEstimate
from offboard.planning.nsb.algebra import _UP_NED, Array

__all__ = [
    "surface_distance",
    "obstacle_task",
    "avoidance_task",
    "lower_id_rule",
    "formation_task",
    "goal_gain",
    "goal_task",
    "leader_velocity",
    "timed_leader",
]


# --------------------------------------------------------------------------- task 1

# surface_distance (signed distance to an obstacle's surface and its gradient) is
# offboard.common.geometry's, the one the safety filter and the simulator measure with


def _obstacle_rows(
    pos_ned_m: Array,
    obstacles: Sequence[ObstacleEstimate],
    d_safe_m: float | Array,
    lambda_o: float,
    feedforward: bool,
) -> tuple[NDArray[np.bool_], Array, Array]:
    """(active (N, M), J rows (N, M, 3), sigma_dot (N, M)) for every vehicle/obstacle pair;
    ``d_safe_m`` is one distance, or one per pair (N, M)."""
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


def _obstacle_task(pos_ned_m: Array, obstacles: Sequence[ObstacleEstimate],
                   d_safe_m: float | Array, lambda_o: float,
                   feedforward: bool) -> tuple[Array, Array]:
    """Each vehicle's obstacle rows, ``(J (N, M, 3), sigma_dot (N, M))``, one slot per
    obstacle, zero where its row is off (zero rows leave ``J^+`` and ``N(J)`` as they are):
    :func:`avoidance_task` without neighbours, without compacting the rows. ``M = 0`` when
    no row is on."""
    n = pos_ned_m.shape[0]
    if not obstacles:
        return np.zeros((n, 0, 3)), np.zeros((n, 0))
    act, G, sd = _obstacle_rows(pos_ned_m, obstacles, d_safe_m, lambda_o, feedforward)
    if not act.any():
        return np.zeros((n, 0, 3)), np.zeros((n, 0))
    return np.where(act[:, :, None], G, 0.0), np.where(act, sd, 0.0)


def _unit_rows(d: Array, dist: Array) -> Array:
    """``d / dist`` row by row; straight up where ``dist`` is 0."""
    safe = dist > 1e-12
    if safe.all():
        return d / dist[:, None]
    out = d / np.where(safe, dist, 1.0)[:, None]
    out[~safe] = _UP_NED
    return out


def _sq_dist(x: Array) -> Array:
    """(N, N) squared distances, |x_i - x_j|^2 = |x_i|^2 + |x_j|^2 - 2 x_i.x_j."""
    sq = np.einsum("ni,ni->n", x, x)
    return sq[:, None] + sq[None, :] - 2.0 * (x @ x.T)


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
    d_safe_obstacle_m: float | Array,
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

    if np.any(avoids):
        d2 = _sq_dist(p) if q is None else np.minimum(_sq_dist(p), _sq_dist(q))
        own_v, idx_v = np.nonzero(avoids & (d2 < (d_safe_vehicle_m + 1e-6) ** 2))
    else:
        own_v = idx_v = np.zeros(0, dtype=np.intp)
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
    min_fraction: float = 0.0,
) -> Array:
    """Virtual leader velocity (3,): the goal law, slowed while the formation is off its slots:

    ``v_c = v_max (g - p_c) / sqrt(|g - p_c|^2 + r_d^2) * max(1 / (1 + (e_max / e_wait)^2),
    min_fraction)``.
    """
    e = np.asarray(target_ned_m, dtype=float) - np.asarray(p_c_ned_m, dtype=float)
    wait = max(1.0 / (1.0 + (e_max_m / wait_error_m) ** 2), min_fraction)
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
