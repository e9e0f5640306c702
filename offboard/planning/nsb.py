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
Under the reciprocal rule task 1 also holds rows of vehicle pairs, whose Jacobians span
both vehicles' velocities; the vehicles tied by such rows are fused together.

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
* Inter-vehicle avoidance, ``NsbParams.neighbour_rule``:

  - ``'reciprocal'`` (default): a pair's distance is one task of both vehicles, held to
    ``dD/dt >= h(D)`` with seed 002's ``h = lambda_o (d_safe - D)`` inside ``d_safe`` and a
    closing-speed limit outside it, each vehicle taking half the rate (all of it when
    the other is inactive). The pair rows that bind are the ones on, and a roundabout
    breaks symmetric deadlock between vehicles flying to goals of their own. The law,
    the choice of rows and the argument that it does not oscillate are given with the
    code ("task 1, pairs").
  - ``'lower_id'`` (seed 002's rule): an active drone i avoids active drones j < i only,
    with the row ``lambda_o (d_safe - D)`` switched on below ``d_safe``. The lowest-ID
    vehicle of a pair flies straight, and the other faces the whole closing speed alone:
    vehicles exchanging places through one point come within 0.3 m. Kept so that the
    seed's mission can be flown as the seed describes it.

  An inactive vehicle cannot avoid anyone: under either rule the active ones avoid it.
* With the reference integrated (below), a neighbour row acts on the closer of the
  reference pair and the measured pair (lower-ID rule), or on both (reciprocal rule), so
  a lagging vehicle is still kept clear.
* A moving obstacle's estimated velocity is fed forward in its row, so the *relative*
  distance obeys the seed's law: ``J (v_i - v_obs) = lambda_o (d_safe - D)``. For a static
  obstacle this is exactly the seed's row.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dpotrf, dpotrs
from scipy.optimize import nnls

from offboard.common.geometry import NoFlyZone, nearest_points
from offboard.domain import FleetState, ObstacleEstimate, Route, Setpoints, World
from offboard.planning.gridpath import carrot, level_path, load_search
from offboard.planning.params import param
from offboard.planning.reactive.common import heading_yaw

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
    "NeighbourPairs",
    "ReciprocalResult",
    "pair_rate",
    "pair_floor",
    "pair_reach_m",
    "neighbour_pairs",
    "pair_jacobian",
    "pair_shares",
    "roundabout_sidestep",
    "saturate_groups",
    "least_distance",
    "reciprocal_avoidance",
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

_STATIC_M_S = 0.5  # a slower obstacle is in the leader's path's grid (a faster one passes)

RCOND = 1e-6
"""Relative singular-value cut-off of the task pseudo-inverses (as ``np.linalg.pinv``)."""

_UP_NED = np.array([0.0, 0.0, -1.0])
_EMPTY_KEYS = np.zeros(0, dtype=np.int64)
_EMPTY_MASK = np.zeros(0, dtype=bool)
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


# --------------------------------------------------------------------------- task 1, pairs
#
# The reciprocal rule (``neighbour_rule = 'reciprocal'``). The distance of a pair is a
# task of the fleet, not of one vehicle:
#
#   sigma = D = |p_i - p_j|,   J = dD/d(p_1 .. p_N) = [.. u^T (block i) .. -u^T (block j) ..],
#   u = (p_i - p_j) / D,   |J|^2 = 2,   J^+ h = (u h / 2 at i, -u h / 2 at j):
#
# the minimum-norm solution gives each vehicle half of the pair's rate, and
# N(J) = I - J^+ J removes only the pair's relative motion along u, leaving its common
# motion and its rotation free. Stacking every obstacle row (on its vehicle's block) and
# the pair rows that are on into J_1, v = J_1^+ sigma_dot_1 + N(J_1) w, with w the fused
# lower tasks, and J_1 v = sigma_dot_1: an on pair's distance follows
#
#   dD/dt = u . (v_i - v_j) = h(D)                                     (one pair, one law)
#
# A pair row is on when the pair would otherwise close faster than the law allows: the
# velocity is the one nearest to w that meets the obstacle rows and keeps every pair at
#
#   dD/dt >= h(D),  h(D) = lambda_o (d_safe - D)                   D <= d_safe (seed 002),
#                   h(D) = -(sqrt(2 a x + b^2) - b),  x = D - d_safe,   D > d_safe,
#                   b = a (1/lambda_o + t_r),
#
# and the rows that bind at that velocity are the ones on (a least-distance problem,
# solved exactly). Its solution touches only the vehicles that rows tie: with each vehicle
# first fused alone (v_0), the rows v_0 breaks are taken in, then any row the new velocity
# breaks, one at a time, dropping a row whose multiplier would turn negative, until no row
# breaks (Lawson and Hanson's active-set iteration on the dual; :func:`_binding_rows`).
# J_1 is then block diagonal over the groups that the binding rows tie, and a vehicle no
# row holds keeps v_0. Outside d_safe, -h is a closing-speed limit:
# the largest closing speed from which the pair, reacting after t_r + 1/lambda_o and then
# decelerating at a, stops at d_safe (x = c (t_r + 1/lambda_o) + c^2 / (2 a)). a is
# 2 braking_m_s2 (each vehicle braking at braking_m_s2), or braking_m_s2 alone when the
# neighbour is inactive and the one active vehicle takes the whole rate; t_r is
# reaction_s. h is continuous at d_safe, -h(x) <= lambda_o |x| on both sides, and along
# dD/dt = h(D) outside, d^2D/dt^2 = h' h = a (1 - b / sqrt(2 a x + b^2)) < a.
#
# The vehicles are sent v + k (p_ref - p) (the reference integrated, see NsbParams), so
# each pair is held to the law twice: its references, u_r . (v_i - v_j) >= h(D_r), and,
# with avoid_closer_position, the vehicles themselves under the velocities they are sent,
# u_p . (v_i - v_j + k (l_i - l_j)) >= h(D_p), l = p_ref - p: a reference running ahead of
# its vehicle towards a neighbour no longer pulls the vehicle in faster than the law.
#
# No oscillation (seed 002's concern, which its lower-ID rule answers by letting only one
# vehicle of a pair avoid): a mutual repulsion loop comes from each vehicle reacting to
# the other as to an obstacle, both taking the whole rate (the pair then separates at
# 2 lambda_o (d_safe - D), twice the law) or each feeding the other's velocity forward
# (each reacts to the other's reaction). Here a pair has one task and one rate, and every
# row is a function of positions only (the references', the vehicles' and the lower
# tasks at this tick): no vehicle's velocity enters any row, and an on pair's distance
# obeys a scalar first-order law, whose solutions are monotone in time. Per tick, with
# p += v dt (the reference, or a vehicle flying its command), the triangle inequality gives
#
#   D_{k+1} = |p_i - p_j + dt (v_i - v_j)| >= D_k + dt u . (v_i - v_j) >= D_k + dt h(D_k),
#
# so x_{k+1} >= (1 - lambda_o dt) x_k: for lambda_o dt < 1 a pair at or outside d_safe
# stays outside, and a pair inside moves out without turning back. D crosses d_safe at
# most once, outwards, and never oscillates about it.
#
# Symmetric deadlock (a vehicle's goal straight behind its neighbour, the whole row
# blocked) is broken by a roundabout when the vehicles fly to goals of their own: each
# vehicle of a pair turns its share of the closing speed the pair law takes from the lower
# tasks, g max(0, min(h, 0) - u . (w_i - w_j)), to its right as seen from above facing
# the neighbour, r_i = z_down x (p_j - p_i) / D. The two turn opposite ways, so the pair
# rotates about its middle; every vehicle turns the same way, so a crowd circles one way round, and a ring
# rotating rigidly keeps its distances (its rows do not stop it). The turn is added to w,
# below the avoidance task, so it never breaks a pair law. In a formation there is no
# turn: it would turn the formation's correction, which does not fade as the pair
# rotates, into a lasting orbit (seed 002's mission, turn on: the vehicles circled each
# other behind the second obstacle until the time limit).


@dataclass(frozen=True)
class NeighbourPairs:
    """Pair rows ``u . (v_first - v_second) >= h(D) + bias`` of the vehicle pairs.

    ``unit`` (P, 3) points from ``second`` to ``first`` (``dD/dp_first = unit``,
    ``dD/dp_second = -unit``), ``dist_m`` (P,) is the pair's distance, ``bias_m_s`` (P,)
    moves the rate the row asks for (the tracking term of a vehicle pair).
    """

    first: NDArray[np.intp]
    second: NDArray[np.intp]
    unit: Array
    dist_m: Array
    bias_m_s: Array

    def __len__(self) -> int:
        return int(self.first.shape[0])

    def rate(self, vel_ned_m_s: Array) -> Array:
        """``u . (v_first - v_second)`` (P,) for the fleet's velocities (N, 3)."""
        v = np.asarray(vel_ned_m_s, dtype=float)
        return np.einsum("pi,pi->p", self.unit, v[self.first] - v[self.second])

    def select(self, mask: NDArray[np.bool_]) -> NeighbourPairs:
        return NeighbourPairs(self.first[mask], self.second[mask], self.unit[mask],
                              self.dist_m[mask], self.bias_m_s[mask])

    @staticmethod
    def concat(parts: Sequence[NeighbourPairs]) -> NeighbourPairs:
        return NeighbourPairs(*(np.concatenate([getattr(p, k) for p in parts])
                                for k in ("first", "second", "unit", "dist_m", "bias_m_s")))


def pair_rate(dist_m: Array | float, d_safe_m: float, lambda_o: float,
              decel_m_s2: Array | float, reaction_s: float = 0.0) -> Array:
    """``h(D)``, the least rate of a pair's distance: ``dD/dt >= h(D)``.

    ``lambda_o (d_safe - D)`` inside ``d_safe`` (seed 002's law); outside, minus the
    largest closing speed from which the pair stops at ``d_safe``, reacting after
    ``reaction_s + 1/lambda_o`` and then decelerating at ``a``:
    ``-(sqrt(2 a x + b^2) - b)``, ``x = D - d_safe``, ``b = a (reaction_s + 1/lambda_o)``.
    """
    x = np.asarray(dist_m, dtype=float) - d_safe_m
    a = np.asarray(decel_m_s2, dtype=float)
    b = a * (reaction_s + 1.0 / lambda_o)
    closing = np.sqrt(2.0 * a * np.maximum(x, 0.0) + b * b) - b
    return np.where(x <= 0.0, -lambda_o * x, -closing)


def pair_floor(rows: NeighbourPairs, active: NDArray[np.bool_], d_safe_m: float,
               lambda_o: float, braking_m_s2: float, reaction_s: float = 0.0,
               bias: bool = True) -> Array:
    """``h(D) (+ bias)`` (P,) of each row, with ``a = 2 braking`` for a pair of active
    vehicles and ``a = braking`` when one of them is inactive."""
    act = np.asarray(active, dtype=bool)
    both = act[rows.first] & act[rows.second]
    h = pair_rate(rows.dist_m, d_safe_m, lambda_o, np.where(both, 2.0, 1.0) * braking_m_s2,
                  reaction_s)
    return h + rows.bias_m_s if bias else h


def pair_reach_m(closing_m_s: float, d_safe_m: float, lambda_o: float, decel_m_s2: float,
                 reaction_s: float = 0.0) -> float:
    """The distance at which :func:`pair_rate` allows ``closing_m_s``:
    ``d_safe + C (reaction_s + 1/lambda_o) + C^2 / (2 a)``."""
    c = float(closing_m_s)
    return float(d_safe_m + c * (reaction_s + 1.0 / lambda_o) + c * c / (2.0 * decel_m_s2))


def neighbour_pairs(pos_ned_m: Array, active: NDArray[np.bool_],
                    actual_pos_ned_m: Array | None = None, tracking_gain: float = 0.0,
                    reach_m: float = np.inf) -> tuple[NeighbourPairs, NeighbourPairs | None]:
    """The rows of every pair ``i < j`` with an active vehicle, closer than ``reach_m``.

    Returns the rows of the pairs at ``pos_ned_m`` (the references) and, with
    ``actual_pos_ned_m`` (the vehicles), the rows of the same pairs at the vehicles, in
    the same order, with ``bias = -k u_p . (l_i - l_j)``, ``l = pos - actual``: the
    vehicles are sent ``v + k l``, so ``u_p . (v_i - v_j) >= h(D_p) + bias`` is the pair
    law for the velocities they are sent.
    """
    p = np.ascontiguousarray(pos_ned_m, dtype=float)
    act = np.ascontiguousarray(active, dtype=bool)
    q = p if actual_pos_ned_m is None else np.ascontiguousarray(actual_pos_ned_m, dtype=float)
    i, j, u_r, d_r, u_q, d_q, b_q = _pair_search(p, q, act, float(reach_m) ** 2,
                                                 float(tracking_gain), _UP_NED)
    ref = NeighbourPairs(i, j, u_r, d_r, np.zeros(i.shape[0]))
    if actual_pos_ned_m is None:
        return ref, None
    return ref, NeighbourPairs(i, j, u_q, d_q, b_q)


@numba.njit(cache=True, nogil=True)
def _pair_search(p: Any, q: Any, act: Any, reach2: float, gain: float, up: Any) -> Any:
    """The pairs ``i < j`` of :func:`neighbour_pairs`, row-major, with a ``p`` pair or a
    ``q`` pair closer than ``sqrt(reach2)``: ``(i, j, unit and distance at p, at q, bias)``,
    ``bias = -gain u_q . (l_i - l_j)``, ``l = p - q`` of active vehicles (0 otherwise);
    a zero-length pair's unit is ``up``."""
    n = p.shape[0]
    m = n * (n - 1) // 2
    i_out = np.empty(m, np.intp)
    j_out = np.empty(m, np.intp)
    u_r = np.empty((m, 3))
    d_r = np.empty(m)
    u_q = np.empty((m, 3))
    d_q = np.empty(m)
    b_q = np.empty(m)
    k = 0
    for a in range(n):
        for b in range(a + 1, n):
            if not (act[a] or act[b]):
                continue
            x0, x1, x2 = p[a, 0] - p[b, 0], p[a, 1] - p[b, 1], p[a, 2] - p[b, 2]
            y0, y1, y2 = q[a, 0] - q[b, 0], q[a, 1] - q[b, 1], q[a, 2] - q[b, 2]
            sx = x0 * x0 + x1 * x1 + x2 * x2
            sy = y0 * y0 + y1 * y1 + y2 * y2
            if min(sx, sy) >= reach2:
                continue
            i_out[k], j_out[k] = a, b
            dx, dy = math.sqrt(sx), math.sqrt(sy)
            d_r[k], d_q[k] = dx, dy
            if dx > 1e-12:
                u_r[k, 0], u_r[k, 1], u_r[k, 2] = x0 / dx, x1 / dx, x2 / dx
            else:
                u_r[k, 0], u_r[k, 1], u_r[k, 2] = up[0], up[1], up[2]
            if dy > 1e-12:
                u_q[k, 0], u_q[k, 1], u_q[k, 2] = y0 / dy, y1 / dy, y2 / dy
            else:
                u_q[k, 0], u_q[k, 1], u_q[k, 2] = up[0], up[1], up[2]
            bias = 0.0
            for c in range(3):
                la = p[a, c] - q[a, c] if act[a] else 0.0
                lb = p[b, c] - q[b, c] if act[b] else 0.0
                bias += u_q[k, c] * (la - lb)
            b_q[k] = -gain * bias
            k += 1
    return (i_out[:k].copy(), j_out[:k].copy(), u_r[:k].copy(), d_r[:k].copy(),
            u_q[:k].copy(), d_q[:k].copy(), b_q[:k].copy())


def pair_jacobian(pairs: NeighbourPairs, active: NDArray[np.bool_], n: int) -> Array:
    """(P, 3 N) rows ``dD/d(p_1 .. p_N)``: ``u`` on the first's block, ``-u`` on the
    second's; an inactive vehicle's block is zero (its velocity is not planned)."""
    act = np.asarray(active, dtype=bool)
    rows = np.arange(len(pairs))
    J = np.zeros((len(pairs), n, 3))
    J[rows, pairs.first] = pairs.unit * act[pairs.first, None]
    J[rows, pairs.second] = -pairs.unit * act[pairs.second, None]
    return J.reshape(len(pairs), 3 * n)


def pair_shares(pairs: NeighbourPairs, active: NDArray[np.bool_]) -> tuple[Array, Array]:
    """Each vehicle's share of its pair's rate (``J^+`` of the pair row): 1/2 each when
    both are active, 1 for the active one of an active-inactive pair."""
    act = np.asarray(active, dtype=bool)
    a, b = act[pairs.first], act[pairs.second]
    both = a & b
    return np.where(both, 0.5, a.astype(float)), np.where(both, 0.5, b.astype(float))


def roundabout_sidestep(pairs: NeighbourPairs, blocked_m_s: Array,
                        active: NDArray[np.bool_], n: int) -> Array:
    """(N, 3) turn to the right of each pair's blocked closing rate ``blocked_m_s`` (P,).

    ``r_first = z_down x (p_second - p_first)/D = (u_e, -u_n, 0)``, ``r_second = -r_first``,
    each vehicle taking its :func:`pair_shares` of ``blocked_m_s``.
    """
    u = pairs.unit
    right = np.stack([u[:, 1], -u[:, 0], np.zeros(len(pairs))], axis=1)
    s_first, s_second = pair_shares(pairs, active)
    b = np.asarray(blocked_m_s, dtype=float)
    out = np.zeros((n, 3))
    np.add.at(out, pairs.first, (b * s_first)[:, None] * right)
    np.add.at(out, pairs.second, -(b * s_second)[:, None] * right)
    return out


def _merge_labels(labels: NDArray[np.intp], first: NDArray[np.intp],
                  second: NDArray[np.intp]) -> NDArray[np.intp]:
    """Labels after joining the sets of ``first[k]`` and ``second[k]`` for every k.

    ``labels`` (N,) names each vehicle's set by one of its members. Only the sets the
    given pairs touch are visited (union-find over their labels), so the cost grows with
    the number of pairs joined, not with the fleet.
    """
    if first.shape[0] == 0:
        return labels
    parent: dict[int, int] = {}

    def root(x: int) -> int:
        while parent.get(x, x) != x:
            x = parent[x]
        return x

    for a, b in zip(labels[first].tolist(), labels[second].tolist()):
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    if not parent:
        return labels
    old = np.fromiter(parent.keys(), dtype=np.intp, count=len(parent))
    new = np.fromiter((root(x) for x in parent), dtype=np.intp, count=len(parent))
    lut = np.arange(labels.shape[0], dtype=np.intp)
    lut[old] = new
    return lut[labels]


def _groups(n: int, first: NDArray[np.intp], second: NDArray[np.intp]) -> NDArray[np.intp]:
    """Connected-component label of each vehicle over the given pairs: the smallest index
    of its component."""
    return _merge_labels(np.arange(n, dtype=np.intp), first, second)


def saturate_groups(v1: Array, v_rest: Array, v_max_m_s: float, pairs: NeighbourPairs,
                    floor_m_s: Array, saturation: str = "scale") -> Array:
    """Saturate to ``v_max``, one factor for vehicles whose pair rows need it.

    Each vehicle is saturated on its own (``'scale'``: ``v = s (v1 + v_rest)``;
    ``'priority'``: ``v = sat(v1) + a v_rest``, see :func:`saturate_priority`) unless that
    breaks a pair row ``u . (v_first - v_second) >= floor`` (``floor_m_s`` (P,)) that the
    unsaturated velocity meets; then the pair's vehicles share the smaller factor, until
    no row breaks. Under ``'scale'`` a common factor ``s <= 1`` keeps every row with
    ``floor <= 0`` (``s r >= min(r, 0) >= floor``): every pair law outside ``d_safe``.
    """
    if saturation == "scale":
        v = v1 + v_rest
        speed = np.sqrt(np.einsum("ni,ni->n", v, v))
        factor = np.minimum(1.0, v_max_m_s / np.maximum(speed, 1e-300))
        base = np.zeros_like(v)
        part = v
    else:
        base = saturate(v1, v_max_m_s)
        room = np.sqrt(np.maximum(v_max_m_s**2 - np.einsum("ni,ni->n", base, base), 0.0))
        rest = np.sqrt(np.einsum("ni,ni->n", v_rest, v_rest))
        factor = np.minimum(1.0, room / np.maximum(rest, 1e-300))
        part = v_rest
    if len(pairs) == 0 or np.all(factor >= 1.0):  # nobody scaled: every row as it was
        return base + part * factor[:, None]
    return _saturate_kernel(np.ascontiguousarray(base), np.ascontiguousarray(part),
                            np.ascontiguousarray(v1 + v_rest), factor,
                            pairs.first.astype(np.int64), pairs.second.astype(np.int64),
                            np.ascontiguousarray(pairs.unit), np.ascontiguousarray(floor_m_s))


@numba.njit(cache=True, nogil=True)
def _saturate_kernel(base: Any, part: Any, unsat: Any, factor: Any, first: Any, second: Any,
                     unit: Any, floor: Any) -> Any:
    """The loop of :func:`saturate_groups`: ``out = base + part f``; the rows that ``unsat``
    meets and ``out`` breaks join their vehicles' groups (union-find), each group takes
    its smallest factor, until no row breaks (at most N rounds)."""
    n, p_rows = base.shape[0], first.shape[0]
    met = np.empty(p_rows, np.bool_)
    for p in range(p_rows):
        a, b = first[p], second[p]
        rate = (unit[p, 0] * (unsat[a, 0] - unsat[b, 0]) + unit[p, 1] * (unsat[a, 1] - unsat[b, 1])
                + unit[p, 2] * (unsat[a, 2] - unsat[b, 2]))
        met[p] = rate >= floor[p] - 1e-9
    parent = np.arange(n)
    f = factor.copy()
    out = np.empty_like(base)
    for _ in range(n):
        for i in range(n):
            for c in range(3):
                out[i, c] = base[i, c] + part[i, c] * f[i]
        broken = False
        for p in range(p_rows):
            if not met[p]:
                continue
            a, b = first[p], second[p]
            rate = (unit[p, 0] * (out[a, 0] - out[b, 0]) + unit[p, 1] * (out[a, 1] - out[b, 1])
                    + unit[p, 2] * (out[a, 2] - out[b, 2]))
            if rate < floor[p] - 1e-9:
                broken = True
                while parent[a] != a:
                    a = parent[a]
                while parent[b] != b:
                    b = parent[b]
                if a != b:
                    parent[max(a, b)] = min(a, b)
        if not broken:
            return out
        low = np.full(n, np.inf)
        for i in range(n):
            r = i
            while parent[r] != r:
                r = parent[r]
            parent[i] = r
            low[r] = min(low[r], factor[i])
        for i in range(n):
            f[i] = low[parent[i]]
    for i in range(n):
        for c in range(3):
            out[i, c] = base[i, c] + part[i, c] * f[i]
    return out


def least_distance(G: Array, f: Array) -> tuple[Array, Array] | None:
    """``min |z|`` subject to ``G z >= f`` (least-distance programming), exactly.

    Lawson and Hanson's reduction to non-negative least squares: with ``E = [G^T; f^T]``
    and ``F = (0, .., 0, 1)``, ``u = argmin_{u >= 0} |E u - F|``, ``r = E u - F``, the
    solution is ``z = -r[:q] / r[q]``, and the constraints with ``u > 0`` are the ones
    that hold with equality. Returns ``(z (q,), u (P,))``, or None if no z exists.
    """
    G = np.asarray(G, dtype=float)
    f = np.asarray(f, dtype=float)
    p, q = G.shape
    if p == 0:
        return np.zeros(q), np.zeros(0)
    scale = max(float(np.abs(f).max()), 1e-300)  # f and r are in m/s; keep F of order 1
    E = np.vstack([G.T, f[None, :] / scale])
    F = np.zeros(q + 1)
    F[q] = 1.0
    u, _ = nnls(E, F, maxiter=50 * (p + q + 1))
    r = E @ u - F
    if not r[q] < -1e-9:  # |r| = 0 or r[q] >= 0: the constraints are inconsistent
        return None
    return -r[:q] / r[q] * scale, u


class _PairSystem:
    """The pair rows ``g_first . v_first + g_second . v_second >= h`` (P,) as the nearest-
    velocity problem sees them, with each vehicle free only in ``proj`` (N, 3, 3), the null
    space of its obstacle rows: ``v = v_0 + sum_p lam_p (P g)_p`` moves vehicle i by
    ``P_i g``, and ``Q = A P A^T`` (the rows' Gram matrix in that metric) is what a change
    of the multipliers does to the rows' rates, ``A v = A v_0 + Q lam``.
    """

    def __init__(self, first: NDArray[np.intp], second: NDArray[np.intp], g_first: Array,
                 g_second: Array, proj: Array, n: int, rcond: float,
                 free: NDArray[np.bool_] | None = None) -> None:
        """``free`` (N,): the vehicles without obstacle rows (``P_i = I``, ``P g = g``)."""
        self.first, self.second = first, second
        self.g_first, self.g_second = g_first, g_second
        self.pg_first = self._projected(proj, first, g_first, free)
        self.pg_second = self._projected(proj, second, g_second, free)
        self.n = n
        self.rcond = rcond
        # each row's vehicles (P, 2) and its g_first, g_second, P g_first, P g_second
        # (P, 12), side by side for the compiled kernel
        self.ends = np.stack([first, second], axis=1).astype(np.int64)
        self.rows = np.concatenate([g_first, g_second, self.pg_first, self.pg_second], axis=1)
        # the scale of the singularity test: Q's largest diagonal is at most
        # |g_first|^2 + |g_second|^2 = 2
        self.scale = 2.0

    @staticmethod
    def _projected(proj: Array, ends: NDArray[np.intp], g: Array,
                   free: NDArray[np.bool_] | None) -> Array:
        """``P_i g`` of each row at its vehicle i (``ends``)."""
        if free is None:
            return np.einsum("pij,pj->pi", proj[ends], g)
        held = np.nonzero(~free[ends])[0]
        out = g.copy()
        if held.size:
            out[held] = np.einsum("pij,pj->pi", proj[ends[held]], g[held])
        return out

    def rate(self, v: Array) -> Array:
        """``A v`` (P,): ``g_first . v_first + g_second . v_second``."""
        return (np.einsum("pi,pi->p", self.g_first, v[self.first])
                + np.einsum("pi,pi->p", self.g_second, v[self.second]))

    def rate_of(self, rows: NDArray[np.intp], v: Array) -> Array:
        """``A v`` of ``rows`` only."""
        return (np.einsum("pi,pi->p", self.g_first[rows], v[self.first[rows]])
                + np.einsum("pi,pi->p", self.g_second[rows], v[self.second[rows]]))

    def gram(self, a: NDArray[np.intp], b: NDArray[np.intp]) -> Array:
        """``Q[a][:, b]``: over the vehicles rows p and q share, the sum of ``g_p . P_i g_q``
        (their ends' products, masked where the ends are different vehicles)."""
        ka, kb = a.shape[0], b.shape[0]
        ends_a = np.concatenate([self.first[a], self.second[a]])
        ends_b = np.concatenate([self.first[b], self.second[b]])
        prod = (np.concatenate([self.g_first[a], self.g_second[a]])
                @ np.concatenate([self.pg_first[b], self.pg_second[b]]).T)
        prod *= ends_a[:, None] == ends_b[None, :]
        return prod.reshape(2, ka, 2, kb).sum(axis=(0, 2))

    def _chol(self, q: Array) -> Array | None:
        """Upper Cholesky factor R of q (``q = R^T R``), or None when q is singular to
        ``rcond`` (the relative singular-value cut-off of the pseudo-inverses, squared for
        a Gram matrix)."""
        if q.shape[0] == 0:
            return q
        upper, info = dpotrf(q, lower=0, clean=1)
        if info != 0:
            return None
        d = np.diagonal(upper)
        if not np.all(d * d > self.rcond**2 * self.scale):
            return None
        return upper

    def factor(self, rows: NDArray[np.intp]) -> Array | None:
        return self._chol(self.gram(rows, rows))

    @staticmethod
    def solve(upper: Array, rhs: Array) -> Array:
        """``Q^-1 rhs`` from its factor."""
        if upper.shape[0] == 0:
            return np.zeros(0)
        return dpotrs(upper, rhs[:, None], lower=0)[0][:, 0]


_EMPTY_ROWS = np.zeros(0, dtype=np.intp)
_REASSOC = {"reassoc", "contract"}  # sums in any order (SIMD), no other fast-math liberty


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _gram_entry(ends: Any, rows: Any, p: int, q: int) -> float:
    """``Q_pq``: over the vehicles rows p and q share, ``g_p . P_i g_q``. ``ends`` (P, 2)
    are each row's vehicles, ``rows`` (P, 12) its ``g_first, g_second, P g_first,
    P g_second``, side by side so that one row is one read."""
    fp, sp, fq, sq = ends[p, 0], ends[p, 1], ends[q, 0], ends[q, 1]
    val = 0.0
    if fp == fq:
        val += rows[p, 0] * rows[q, 6] + rows[p, 1] * rows[q, 7] + rows[p, 2] * rows[q, 8]
    if fp == sq:
        val += rows[p, 0] * rows[q, 9] + rows[p, 1] * rows[q, 10] + rows[p, 2] * rows[q, 11]
    if sp == fq:
        val += rows[p, 3] * rows[q, 6] + rows[p, 4] * rows[q, 7] + rows[p, 5] * rows[q, 8]
    if sp == sq:
        val += rows[p, 3] * rows[q, 9] + rows[p, 4] * rows[q, 10] + rows[p, 5] * rows[q, 11]
    return val


@numba.njit(cache=True, nogil=True)
def _row_order(ends: Any, n: int, graph: Any) -> Any:
    """(P,) each row's place in an order in which ``Q_WW`` is nearly banded for W near
    ``graph`` (rows): the vehicles in reverse Cuthill-McKee order over the graph those
    rows make (each component from a vehicle of least degree, neighbours by increasing
    degree), every row by its ends' places (the nearer end, then the farther). A row of
    ``Q`` couples only rows that share a vehicle, so in this order each row's first
    coupling is a few rows back, and the factor of ``Q_WW`` (kept from its first nonzero
    column, see :func:`_binding_kernel`) stays that narrow."""
    p_rows = ends.shape[0]
    deg = np.zeros(n + 1, np.int64)
    for p in graph:
        deg[ends[p, 0] + 1] += 1
        deg[ends[p, 1] + 1] += 1
    ptr = np.cumsum(deg)
    fill = ptr[:-1].copy()
    adj = np.empty(ptr[n], np.int64)
    for p in graph:
        a, b = ends[p, 0], ends[p, 1]
        adj[fill[a]] = b
        fill[a] += 1
        adj[fill[b]] = a
        fill[b] += 1
    degree = ptr[1:] - ptr[:-1]
    order = np.empty(n, np.int64)
    seen = np.zeros(n, np.bool_)
    head, tail = 0, 0
    while tail < n:
        root, best = -1, -1
        for v in range(n):
            if not seen[v] and (root < 0 or degree[v] < best):
                root, best = v, degree[v]
        seen[root] = True
        order[tail] = root
        tail += 1
        while head < tail:
            v = order[head]
            head += 1
            first = tail
            for e in range(ptr[v], ptr[v + 1]):
                u = adj[e]
                if not seen[u]:
                    seen[u] = True
                    order[tail] = u
                    tail += 1
            for i in range(first + 1, tail):  # the new ones by degree (insertion sort)
                u = order[i]
                j = i - 1
                while j >= first and degree[order[j]] > degree[u]:
                    order[j + 1] = order[j]
                    j -= 1
                order[j + 1] = u
    place = np.empty(n, np.int64)
    for i in range(n):
        place[order[n - 1 - i]] = i
    key = np.empty(p_rows, np.int64)
    for p in range(p_rows):
        a, b = place[ends[p, 0]], place[ends[p, 1]]
        key[p] = min(a, b) * n + max(a, b)
    by_key = np.argsort(key, kind="mergesort")
    rank = np.empty(p_rows, np.int64)
    for i in range(p_rows):
        rank[by_key[i]] = i
    return rank


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _factor_solve(low: Any, fst: Any, k: int, rhs: Any, out: Any) -> None:
    """``out[:k] = Q^-1 rhs[:k]``, ``Q = L L^T``, L lower (k, k) whose row i is zero left of
    column ``fst[i]`` (and not read there)."""
    for i in range(k):  # L y = rhs
        acc = rhs[i]
        for j in range(fst[i], i):
            acc -= low[i, j] * out[j]
        out[i] = acc / low[i, i]
    _back_solve(low, fst, k, out)


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _back_solve(low: Any, fst: Any, k: int, out: Any) -> None:
    """``out[:k] = L^-T out[:k]``, column by column."""
    for j in range(k - 1, -1, -1):
        out[j] /= low[j, j]
        xj = out[j]
        for i in range(fst[j], j):
            out[i] -= low[j, i] * xj


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _factor_drop(low: Any, fst: Any, k: int, j: int, x: Any) -> None:
    """Remove row and column j of ``Q = L L^T`` from L (k, k), in place: delete row j and
    column j of L, then the rows below hold one column too many, ``x = L[j+1:, j]``, which
    a rank-one update of the trailing factor takes in (``T T^T + x x^T``, rotations).
    A row below j keeps its first column if that was left of j (its x is nonzero, and the
    rotations fill it only from there); otherwise its columns move one left."""
    m = k - 1 - j
    for i in range(m):
        row = j + 1 + i
        x[i] = low[row, j] if fst[row] <= j else 0.0
    for i in range(j, k - 1):
        f = fst[i + 1]
        f_new = f if f < j else max(j, f - 1)
        for c in range(f_new, i + 1):
            low[i, c] = low[i + 1, c if c < j else c + 1]
        fst[i] = f_new
    # column cc's rotation changes the rows below it that reach it (fst <= cc): visit
    # only those, taking rows in as cc reaches their first column (a row right of it has
    # x = 0 there and nothing to change)
    by_first = np.argsort(fst[j:k - 1], kind="mergesort")
    live = np.empty(m, np.int64)
    n_live, nxt = 0, 0
    for c in range(m):
        cc = j + c
        while nxt < m and fst[j + by_first[nxt]] <= cc:
            if by_first[nxt] > c:
                live[n_live] = by_first[nxt]
                n_live += 1
            nxt += 1
        if x[c] == 0.0:
            continue  # no rotation
        d = low[cc, cc]
        r = math.hypot(d, x[c])
        cs, sn = r / d, x[c] / d
        inv = d / r  # 1 / cs
        low[cc, cc] = r
        q = 0
        while q < n_live:
            i = live[q]
            if i <= c:  # its own diagonal was reached: no longer below
                n_live -= 1
                live[q] = live[n_live]
                continue
            ii = j + i
            lnew = (low[ii, cc] + sn * x[i]) * inv
            x[i] = cs * x[i] - sn * lnew
            low[ii, cc] = lnew
            q += 1


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _kernel_add(ends: Any, rows: Any, work: Any, lam: Any, low: Any, fst: Any, col: Any,
                in_work: Any, worked: Any, k: int, t: int, singular: float,
                vfirst: Any) -> int:
    """Append row t to the working set of k rows and its factor: ``L l = Q_Wt`` (l zero
    before the first row of W that shares a vehicle with t: the new row's first column),
    ``L_tt = sqrt(Q_tt - l . l)``. Returns 1 when added (``lam_t = 0``), 0 when that is not
    above ``singular`` (t depends on W; nothing changed, ``col[:k] = l``), -1 when W is
    full. ``vfirst`` (N,), when W was only appended to: each vehicle's first row in W
    (``k`` for none; kept up to date), else empty (W is searched)."""
    if k >= work.shape[0] - 1:
        return -1
    a, b = ends[t, 0], ends[t, 1]
    i0 = k
    if vfirst.shape[0]:
        i0 = min(vfirst[a], vfirst[b], k)
    else:
        for i in range(k):  # the first row of W that shares a vehicle with t
            p = work[i]
            if ends[p, 0] == a or ends[p, 0] == b or ends[p, 1] == a or ends[p, 1] == b:
                i0 = i
                break
    for i in range(i0, k):
        col[i] = _gram_entry(ends, rows, work[i], t)
    for i in range(i0, k):
        acc = col[i]
        for j in range(max(fst[i], i0), i):
            acc -= low[i, j] * col[j]
        col[i] = acc / low[i, i]
    d = _gram_entry(ends, rows, t, t)
    for i in range(i0, k):
        d -= col[i] * col[i]
    if not d > singular:
        return 0
    for i in range(i0, k):
        low[k, i] = col[i]
    low[k, k] = math.sqrt(d)
    fst[k] = i0
    work[k] = t
    lam[k] = 0.0
    in_work[t] = True
    worked[t] = True
    if vfirst.shape[0]:
        vfirst[a] = min(vfirst[a], k)
        vfirst[b] = min(vfirst[b], k)
    return 1


@numba.njit(cache=True, nogil=True)
def _kernel_drop(low: Any, fst: Any, work: Any, lam: Any, in_work: Any, k: int, j: int,
                 x: Any) -> None:
    """Remove entry j of the working set of k rows and from its factor."""
    _factor_drop(low, fst, k, j, x)
    in_work[work[j]] = False
    for i in range(j, k - 1):
        work[i] = work[i + 1]
        lam[i] = lam[i + 1]


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _kernel_start(ends: Any, rows: Any, lack0: Any, start: Any, rank: Any, work: Any,
                  lam: Any, s: Any, low: Any, fst: Any, col: Any, in_work: Any, worked: Any,
                  singular: float, vehicles: int) -> int:
    """The first working set: the rows of ``start`` in ``rank`` order, each taken in
    unless it depends on those before it, then, while a multiplier
    (``Q_WW^-1 lack0_W``) is not positive, less the row with the least. Returns |W|."""
    cand = start[np.argsort(rank[start], kind="mergesort")]
    vfirst = np.empty(vehicles, np.int64)
    vfirst[:] = work.shape[0]
    k = 0
    for i in range(cand.shape[0]):
        t = cand[i]
        if not in_work[t]:
            if _kernel_add(ends, rows, work, lam, low, fst, col, in_work, worked, k,
                           t, singular, vfirst) == 1:
                k += 1
    rhs = np.empty(k)
    while k > 0:
        for i in range(k):
            rhs[i] = lack0[work[i]]
        _factor_solve(low, fst, k, rhs, s)
        j = 0
        for i in range(1, k):
            if s[i] < s[j]:
                j = i
        if s[j] > 0.0:
            break
        _kernel_drop(low, fst, work, lam, in_work, k, j, col)
        k -= 1
    for i in range(k):
        lam[i] = s[i]
    return k


@numba.njit(cache=True, nogil=True)
def _width(fst: Any, k: int) -> int:
    """The factor's size: the entries of its k rows from their first columns."""
    total = 0
    for i in range(k):
        total += i - fst[i] + 1
    return total


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _binding_kernel(ends: Any, rows: Any, lack0: Any, n: int, start: Any, tol: float,
                    singular: float, max_pivots: int) -> Any:
    """Lawson and Hanson's active-set iteration on the dual of the nearest-velocity
    problem (see :func:`_binding_rows`). Returns (status, W, lam_W, L, worked),
    ``Q_WW = L L^T``: status 0 solved, 1 no velocity meets the rows, 2 out of pivots (or
    no progress, to rounding).

    ``Q_WW``'s factor L is kept row by row from each row's first nonzero column
    (``fst``): the start is taken in the order of :func:`_row_order`, so its factor is
    about as narrow as ``Q``'s band, and every solve, append and removal works only right
    of ``fst``. A row to add that depends on W (Goldfarb and Idnani's partial step): with
    ``r = Q_WW^-1 Q_Wt``, moving the multipliers by ``tau (e_t - r)`` leaves v as it is
    and raises the dual objective by ``tau`` times the row's lack, so tau grows until the
    first multiplier with ``r_i > 0`` reaches zero; that row leaves and t comes in with
    ``lam_t = tau``. With no ``r_i > 0`` the dual is unbounded: the rows cannot all be met.
    """
    p_rows = lack0.shape[0]
    cap = min(p_rows, 3 * n) + 1
    work = np.empty(cap, np.int64)
    lam = np.zeros(cap)
    s = np.zeros(cap)
    rhs = np.zeros(cap)
    col = np.zeros(cap)
    fst = np.zeros(cap, np.int64)
    low = np.empty((cap, cap))
    in_work = np.zeros(p_rows, np.bool_)
    worked = np.zeros(p_rows, np.bool_)
    dv = np.zeros((n, 3))
    no_vfirst = np.empty(0, np.int64)
    # the order of the rows that bound at the last tick and of those v_0 breaks
    near = np.zeros(p_rows, np.bool_)
    near[start] = True
    near |= lack0 > tol
    rank = _row_order(ends, n, np.nonzero(near)[0])
    k = 0
    if start.shape[0]:
        k = _kernel_start(ends, rows, lack0, start, rank, work, lam, s, low, fst, col,
                          in_work, worked, singular, n)
    # spare factor for rebuilding W in rank order when appended rows (each from its
    # first coupling, which may be far back) have made it wide
    low2 = np.empty((cap, cap))
    fst2 = np.zeros(cap, np.int64)
    work2 = np.empty(cap, np.int64)
    lam2 = np.zeros(cap)
    in2 = np.zeros(p_rows, np.bool_)
    vfirst = np.empty(n, np.int64)
    built = _width(fst, k)

    status = 2
    for _ in range(max_pivots):
        # v = v0 + dv, dv = sum_W lam_p (P g)_p; the most broken row outside W
        dv[:] = 0.0
        for i in range(k):
            p = work[i]
            a, b = ends[p, 0], ends[p, 1]
            for c in range(3):
                dv[a, c] += lam[i] * rows[p, 6 + c]
                dv[b, c] += lam[i] * rows[p, 9 + c]
        t, worst = -1, tol
        for p in range(p_rows):
            if in_work[p]:
                continue
            a, b = ends[p, 0], ends[p, 1]
            lack = lack0[p] - (rows[p, 0] * dv[a, 0] + rows[p, 1] * dv[a, 1]
                               + rows[p, 2] * dv[a, 2] + rows[p, 3] * dv[b, 0]
                               + rows[p, 4] * dv[b, 1] + rows[p, 5] * dv[b, 2])
            if lack > worst:
                t, worst = p, lack
        if t < 0:
            status = 0
            break
        added = _kernel_add(ends, rows, work, lam, low, fst, col, in_work, worked, k, t,
                            singular, no_vfirst)
        tau = 0.0
        while added == 0:  # t depends on W: the partial step
            _back_solve(low, fst, k, col)  # r = Q_WW^-1 Q_Wt
            j, step = -1, np.inf
            for i in range(k):
                if col[i] > 0.0 and lam[i] / col[i] < step:
                    j, step = i, lam[i] / col[i]
            if j < 0:
                break
            for i in range(k):
                lam[i] -= step * col[i]
            lam[j] = 0.0
            tau += step
            _kernel_drop(low, fst, work, lam, in_work, k, j, rhs)
            k -= 1
            added = _kernel_add(ends, rows, work, lam, low, fst, col, in_work, worked, k,
                                t, singular, no_vfirst)
        if added != 1:
            status = 1
            break
        lam[k] = tau
        k += 1
        if _width(fst, k) > 2 * built + 8 * k:
            # W again, in rank order, into the spare factor (kept only if every row
            # still comes in: to rounding, an order can judge a row dependent)
            order = work[:k][np.argsort(rank[work[:k]], kind="mergesort")]
            vfirst[:] = cap
            m = 0
            for i in range(k):
                if _kernel_add(ends, rows, work2, lam2, low2, fst2, col, in2, worked, m,
                               order[i], singular, vfirst) != 1:
                    break
                m += 1
            for i in range(m):
                in2[work2[i]] = False
            if m == k:
                by_row = np.argsort(work[:k])  # the multipliers follow their rows
                by_row2 = np.argsort(work2[:k])
                for i in range(k):
                    lam2[by_row2[i]] = lam[by_row[i]]
                low, low2 = low2, low
                fst, fst2 = fst2, fst
                work, work2 = work2, work
                lam, lam2 = lam2, lam
            built = _width(fst, k)  # kept or not: not tried again until it widens as much
        progress = True
        while True:  # towards the optimum on W, keeping lam >= 0
            for i in range(k):
                rhs[i] = lack0[work[i]]
            _factor_solve(low, fst, k, rhs, s)
            alpha, j = 2.0, -1
            for i in range(k):
                if s[i] <= 0.0:
                    ratio = lam[i] / (lam[i] - s[i])
                    if ratio < alpha:
                        alpha, j = ratio, i
            if j < 0:
                for i in range(k):
                    lam[i] = s[i]
                break
            if work[j] == t and lam[j] == 0.0 and j == k - 1 and alpha == 0.0:
                progress = False  # the row just added would leave at once: rounding
                break
            for i in range(k):
                lam[i] += alpha * (s[i] - lam[i])
            lam[j] = 0.0
            for i in range(k - 1, -1, -1):
                if lam[i] <= 0.0 and s[i] <= 0.0:
                    _kernel_drop(low, fst, work, lam, in_work, k, i, col)
                    k -= 1
            if k == 0:
                break
        if not progress:
            break
    out = np.zeros((k, k))
    for i in range(k):
        for j in range(fst[i], i + 1):
            out[i, j] = low[i, j]
    return status, work[:k].copy(), lam[:k].copy(), out, worked


@numba.njit(cache=True, nogil=True)
def _binding_steps(ends: Any, rows: Any, work: Any, coef: Any, n: int) -> Any:
    """``(sum_W c_p0 (P g)_p, sum_W c_p1 (P g)_p)`` on the vehicles, side by side (N, 6)."""
    out = np.zeros((n, 6))
    for i in range(work.shape[0]):
        p = work[i]
        a, b = ends[p, 0], ends[p, 1]
        for r in range(2):
            for c in range(3):
                out[a, 3 * r + c] += coef[i, r] * rows[p, 6 + c]
                out[b, 3 * r + c] += coef[i, r] * rows[p, 9 + c]
    return out


_KERNELS_LOADED = False


def kernels_cached() -> bool | None:
    """Whether numba's cache holds every compiled kernel of this module for this source
    and numba (None: it cannot tell). Without them, the planner's construction compiles
    them first: the first run after an install spends seconds there before it flies."""
    try:
        from numba.core.registry import CPUDispatcher

        kernels = [v for v in globals().values() if isinstance(v, CPUDispatcher)]
        # numba's own index of a kernel's cached versions; empty when the source or the
        # numba version changed since (numba's private API: any surprise is "cannot tell")
        return bool(kernels) and all(k._cache._cache_file._load_index()  # type: ignore[attr-defined]
                                     for k in kernels)
    except Exception:
        return None


def _load_kernels() -> None:
    """Load the compiled kernels (compiling them, the first time on a machine: seconds;
    numba keeps them in its cache) once per process, through the calls a tick makes: a
    pressed pair solved from nothing, then from rows that cannot be factored together (the
    reference and vehicle rows of a pair whose references are on their vehicles) and
    saturated, so that no argument type is first met in flight."""
    global _KERNELS_LOADED
    if _KERNELS_LOADED:
        return
    pos = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.2, 0.0], [9.0, 0.0, 0.0]])
    act = np.ones(4, dtype=bool)
    lower = np.array([[0.5, 0.2, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 0.0]])
    ref_rows, veh_rows = neighbour_pairs(pos, act, pos.copy(), 1.0)
    J_o, s_o = np.zeros((4, 1, 3)), np.zeros((4, 1))
    J_o[3, 0], s_o[3, 0] = (1.0, 0.0, 0.0), 1.0  # one vehicle with an obstacle row
    keys: NDArray[np.int64] | None = None
    for v_max in (100.0, 0.5):  # the second saturates, in groups
        res = reciprocal_avoidance(J_o, s_o, lower, ref_rows, veh_rows, act, 2.5, 5.0, 2.0,
                                   v_max, 1.0, start_keys=keys)
        keys = res.row_keys
    _KERNELS_LOADED = True


def _binding_rows(system: _PairSystem, lack0: Array, start: NDArray[np.intp], tol: float,
                  max_pivots: int
                  ) -> tuple[NDArray[np.intp], Array, Array, NDArray[np.bool_]] | None:
    """The rows that bind at the nearest velocity, by a dual active-set method.

    ``lack0`` (P,) is ``h - A v_0``. With a working set W, ``lam_W = Q_WW^-1 lack0_W`` puts
    every row of W on its floor (``A_W v = h_W``, ``v = v_0 + sum_W lam_p (P g)_p``).
    Lawson and Hanson's iteration on the dual of :func:`least_distance`: add the row that
    ``v`` breaks the most, and whenever a multiplier would turn negative, step back to
    where the first reaches zero and drop that row. It ends when no row breaks (by more
    than ``tol``) and every multiplier is positive: the KKT conditions of
    ``min |v - v_0|^2`` subject to every row, so v is that problem's (unique) solution,
    however the working set was reached. ``start`` (rows thought to bind, e.g. those that
    bound at the last tick) is the first working set, less the rows that depend on those
    before it and those whose multiplier is not positive. A row to add that depends on W
    is taken in by a partial step (Goldfarb and Idnani's), so dependent rows (a straight
    line of vehicles, a pair's reference and vehicle rows along one direction) need no
    other method. ``Q_WW = L L^T`` is kept factored and changed one row at a time (a row
    appended; a row removed, then the rows after it take in its column by a rank-one
    update), in a compiled kernel, each row of L from its first nonzero column: in the
    order of :func:`_row_order` the start's factor is about as narrow as ``Q``'s band, so
    a pivot costs about O(|W| band) rather than O(|W|^2), and the rows outside W are only
    read to find the most broken one. Returns ``(W, lam_W, R, worked)``, ``Q_WW = R^T R``
    (``R = L^T``), ``worked`` (P,) the rows ever in W; or None when no velocity meets the
    rows (to ``rcond``) or after ``max_pivots``.
    """
    status, work, lam, lower, worked = _binding_kernel(
        system.ends, system.rows, np.ascontiguousarray(lack0, dtype=float), system.n,
        np.ascontiguousarray(start, dtype=np.int64), tol, system.rcond**2 * system.scale,
        max_pivots)
    if status != 0:
        return None
    return work.astype(np.intp), lam, lower.T, worked  # R = L^T, Fortran order as LAPACK's


@dataclass(frozen=True)
class ReciprocalResult:
    """What :func:`reciprocal_avoidance` computed."""

    vel_ned_m_s: Array  # (N, 3) the fused velocity, saturated
    unsaturated_ned_m_s: Array  # (N, 3) v_1 + N(J_1) w', before saturation
    v1_ned_m_s: Array  # (N, 3) its avoidance part J_1^+ sigma_dot_1
    lower_ned_m_s: Array  # (N, 3) the lower tasks with the roundabout turn, w'
    pairs: NeighbourPairs  # the pair rows considered
    floor_m_s: Array  # (P,) h(D) + bias of each row
    on: NDArray[np.bool_]  # (P,) the pair rows that are on
    feasible: bool  # False when the pair rows had to be fused by least squares
    # (P,) each row's name across ticks; (P,) the rows the solution worked with
    row_keys: NDArray[np.int64] = field(default_factory=lambda: _EMPTY_KEYS)
    worked: NDArray[np.bool_] = field(default_factory=lambda: _EMPTY_MASK)

    @property
    def on_keys(self) -> NDArray[np.int64]:
        """The names of the rows that are on: ``start_keys`` of the next tick."""
        return self.row_keys[self.on]

    def groups(self) -> list[NDArray[np.intp]]:
        """The vehicles the solution worked on, one array per group tied by the rows it
        worked with (``worked``): the vehicles whose velocities were solved together."""
        rows = self.pairs.select(self.worked)
        ends = np.concatenate([rows.first, rows.second])
        if ends.size == 0:
            return []
        n = int(ends.max()) + 1
        labels = _groups(n, rows.first, rows.second)
        touched = np.unique(ends)
        return [touched[labels[touched] == g] for g in np.unique(labels[touched])]


def _row_keys(pairs: NeighbourPairs, n: int, kind: int) -> NDArray[np.int64]:
    """``2 (N first + second) + kind`` (kind 0: reference pair, 1: vehicle pair)."""
    return 2 * (n * pairs.first.astype(np.int64) + pairs.second) + kind


def _tied_components(J_o: Array, s_o: Array, w: Array, v1: Array, rest: Array,
                     pairs: NeighbourPairs, h: Array, late: NDArray[np.bool_],
                     act: NDArray[np.bool_], rcond: float
                     ) -> tuple[NDArray[np.bool_], bool, NDArray[np.bool_]]:
    """Every vehicle of a component (over all the rows) with a late row fused at once:
    the least-distance problem of the component's rows (:func:`least_distance`), then the
    NSB fusion of the rows that bind. Writes ``v1`` and ``rest`` (N, 3) in place; returns
    (on, feasible, the rows of the components). Used when the working-set method finds
    the rows inconsistent or runs out of pivots; exact, and its cost grows with the
    components."""
    n = act.shape[0]
    both = act[pairs.first] & act[pairs.second]
    labels = _groups(n, pairs.first[both], pairs.second[both])
    row_label = np.where(act[pairs.first], labels[pairs.first], labels[pairs.second])
    on = np.zeros(len(pairs), dtype=bool)
    feasible = True
    tied_labels = np.unique(row_label[late])
    idx = np.nonzero(np.isin(labels, tied_labels) & act)[0]
    cand = np.isin(row_label, tied_labels)
    m = idx.shape[0]
    # obstacle rows of the tied vehicles on their blocks of the fleet Jacobian: E v = e
    own, slot = np.nonzero(np.any(J_o[idx] != 0.0, axis=2))
    E_blocks = np.zeros((own.shape[0], m, 3))
    E_blocks[np.arange(own.shape[0]), own] = J_o[idx[own], slot]
    E = E_blocks.reshape(-1, 3 * m)
    e = s_o[idx[own], slot]
    A = pair_jacobian(pairs.select(cand), act, n).reshape(-1, n, 3)[:, idx]
    A = A.reshape(-1, 3 * m)
    wt = w[idx].reshape(3 * m)
    # v = w' + x_e + Z z: x_e meets E v = e, Z spans the null space of E
    if E.shape[0]:
        x_e = _pinv(E, rcond) @ (e - E @ wt)
        _, sv, vt = np.linalg.svd(E, full_matrices=True)
        rank = int(np.count_nonzero(sv > rcond * sv[0]))
        Z = vt[rank:].T
    else:
        x_e = np.zeros(3 * m)
        Z = np.eye(3 * m)
    sol = least_distance(A @ Z, h[cand] - A @ (wt + x_e))
    if sol is not None:
        u = sol[1]
        on[np.nonzero(cand)[0]] = u > 1e-12 * max(float(u.max()), 1e-300)
    else:
        feasible = False
        on = late.copy()
    J_p = pair_jacobian(pairs.select(on), act, n).reshape(-1, n, 3)[:, idx]
    J1 = np.concatenate([E, J_p.reshape(-1, 3 * m)], axis=0)
    s1 = np.concatenate([e, h[on]])
    Jp = _pinv(J1, rcond)
    v1[idx] = (Jp @ s1).reshape(m, 3)  # v_1 = J_1^+ sigma_dot_1
    rest[idx] = (wt - Jp @ (J1 @ wt)).reshape(m, 3)  # N(J_1) w'
    return on, feasible, cand


def _fuse_binding(system: _PairSystem, work: NDArray[np.intp], lam: Array, upper: Array,
                  h: Array, v0: Array, v1: Array, rest: Array, J_o: Array, s_o: Array,
                  act: NDArray[np.bool_], on: NDArray[np.bool_]) -> bool:
    """The NSB fusion of the binding rows ``work`` (multipliers ``lam``, ``Q = R^T R``):
    ``v = v_0 + P A_on^T lam`` and ``v_1 = x_E + P A_on^T mu``, the minimum-norm solutions of
    ``[E; A_on] v = [e; h_on]`` nearest w' and nearest 0, as ``J_1^+`` gives them, for the
    vehicles the rows move. Writes ``v1``, ``rest`` = v - v_1 and ``on`` in place. False
    (nothing written) when that is not the fusion ``J_1^+``: rows that only bind to
    rounding that leave the others dependent, or a moved vehicle whose obstacle rows are
    inconsistent (``x_E`` their least-squares solution)."""
    sel = lam > 1e-12 * max(float(lam.max(initial=0.0)), 1e-300)
    if not sel.all():  # multipliers at rounding level: those rows are not on
        work = work[sel]
        factor = system.factor(work)
        if factor is None:
            return False
        upper = factor
    mark = np.zeros(act.shape[0], dtype=bool)
    mark[system.first[work]] = True
    mark[system.second[work]] = True
    moved = np.nonzero(mark & act)[0]
    if J_o.shape[1]:
        resid = np.einsum("nkj,nj->nk", J_o[moved], v1[moved]) - s_o[moved]
        if resid.size and float(np.abs(resid).max()) > 1e-9:
            return False
    rhs = h[work, None] - np.stack([system.rate_of(work, v0), system.rate_of(work, v1)], axis=1)
    lam_mu = dpotrs(upper, rhs, lower=0)[0]  # Q [lam, mu] = [h - A v_0, h - A x_E]
    # the steps of both, sum_p lam_p (P g)_p and sum_p mu_p (P g)_p, side by side (N, 6)
    steps = _binding_steps(system.ends, system.rows, work.astype(np.int64),
                           np.ascontiguousarray(lam_mu), act.shape[0])
    v_new = v0[moved] + steps[moved, :3]
    v1[moved] = v1[moved] + steps[moved, 3:]
    rest[moved] = v_new - v1[moved]
    on[work] = True
    return True


def reciprocal_avoidance(
    J_o: Array,
    sigma_dot_o: Array,
    lower_ned_m_s: Array,
    ref_pairs: NeighbourPairs,
    vehicle_pairs: NeighbourPairs | None,
    active: NDArray[np.bool_],
    d_safe_vehicle_m: float,
    lambda_o: float,
    braking_m_s2: float,
    v_max_m_s: float,
    reaction_s: float = 0.0,
    saturation: str = "scale",
    sidestep_gain: float = 1.0,
    rcond: float = RCOND,
    start_keys: NDArray[np.int64] | None = None,
) -> ReciprocalResult:
    """The fleet's velocity under the reciprocal rule (see the comment above).

    ``J_o`` (N, K, 3), ``sigma_dot_o`` (N, K): each vehicle's obstacle rows (zero-padded,
    as :func:`avoidance_task` with no neighbour); ``lower_ned_m_s`` (N, 3): each vehicle's
    fused lower tasks ``w``; ``ref_pairs`` and ``vehicle_pairs`` (aligned, or None): the
    pair rows (:func:`neighbour_pairs`). With the roundabout turn, ``w' = w + turn``, each
    vehicle is first fused alone, ``v_0 = J_o^+ sigma_dot_o + N(J_o) w'``. If that breaks a
    pair row, the fleet gets the velocity nearest to ``w'`` that meets every vehicle's
    obstacle rows and every pair row; that is the NSB fusion ``v = J_1^+ sigma_dot_1 +
    N(J_1) w'`` whose ``J_1`` stacks the obstacle rows and the pair rows that bind. The
    binding rows are found by a working-set method (:func:`_binding_rows`) that only
    visits the rows ``v_0`` breaks and those that break as it goes, so only the vehicles
    those rows tie are solved together (``J_1`` is block diagonal over them); every
    other vehicle keeps ``v_0``. ``start_keys`` (the ``on_keys`` of the last tick) seeds
    the working set; the result does not depend on it. Should that method find that no
    velocity meets the rows (or run out of pivots), every component of the rows with a
    late row is solved at once by
    :func:`least_distance`; if its rows cannot all be met (a vehicle pinned by obstacle
    rows), its broken rows are all on and fused by least squares. Saturation:
    :func:`saturate_groups`. Inactive vehicles get 0.
    """
    act = np.asarray(active, dtype=bool)
    n = act.shape[0]
    w = np.where(act[:, None], np.asarray(lower_ned_m_s, dtype=float), 0.0)
    J_o = np.asarray(J_o, dtype=float)
    s_o = np.asarray(sigma_dot_o, dtype=float)

    def floor(rows: NeighbourPairs) -> Array:
        return pair_floor(rows, act, d_safe_vehicle_m, lambda_o, braking_m_s2, reaction_s)

    h_ref = floor(ref_pairs)
    h_veh = floor(vehicle_pairs) if vehicle_pairs is not None else None
    if sidestep_gain > 0.0 and len(ref_pairs):
        # the turn: the closing speed of w that each pair's row takes away,
        # min(h, 0) - rate(w), of the pair's row that takes away the most
        blocked = np.maximum(np.minimum(h_ref, 0.0) - ref_pairs.rate(w), 0.0)
        turn_rows = ref_pairs
        if vehicle_pairs is not None and h_veh is not None:
            blocked_veh = np.maximum(np.minimum(h_veh, 0.0) - vehicle_pairs.rate(w), 0.0)
            by_vehicle = blocked_veh > blocked
            turn_rows = NeighbourPairs(ref_pairs.first, ref_pairs.second,
                                       np.where(by_vehicle[:, None], vehicle_pairs.unit,
                                                ref_pairs.unit),
                                       ref_pairs.dist_m, ref_pairs.bias_m_s)
            blocked = np.maximum(blocked, blocked_veh)
        w = w + roundabout_sidestep(turn_rows, sidestep_gain * blocked, act, n)  # w'
    # rows that saturated velocities (closing at most 2 v_max) cannot break are dropped
    keep_ref = h_ref > -2.0 * v_max_m_s
    pairs, h = ref_pairs.select(keep_ref), h_ref[keep_ref]
    keys = _row_keys(pairs, n, 0)
    if vehicle_pairs is not None and h_veh is not None:
        keep_veh = h_veh > -2.0 * v_max_m_s
        veh = vehicle_pairs.select(keep_veh)
        pairs = NeighbourPairs.concat([pairs, veh])
        h = np.concatenate([h, h_veh[keep_veh]])
        keys = np.concatenate([keys, _row_keys(veh, n, 1)])

    # each vehicle alone: v_0 = J_o^+ sigma_dot_o + N(J_o) w' (inactive vehicles: 0)
    Jp_o = _pinv(J_o, rcond)
    v1 = np.where(act[:, None], np.einsum("nik,nk->ni", Jp_o, s_o), 0.0)
    proj = _EYE3 - Jp_o @ J_o  # N(J_o), (N, 3, 3)
    rest = np.einsum("nij,nj->ni", proj, w)
    on = np.zeros(len(pairs), dtype=bool)
    worked = np.zeros(len(pairs), dtype=bool)
    feasible = True
    v0 = v1 + rest
    late = pairs.rate(v0) < h - 1e-9
    if late.any():
        system = _PairSystem(pairs.first, pairs.second, pairs.unit * act[pairs.first, None],
                             -pairs.unit * act[pairs.second, None], proj, n, rcond,
                             ~np.any(J_o != 0.0, axis=(1, 2)))
        start = (_EMPTY_ROWS if start_keys is None or start_keys.size == 0
                 else np.nonzero(np.isin(keys, start_keys))[0])
        found = _binding_rows(system, h - system.rate(v0), start, 1e-9, 4 * len(pairs) + 8)
        if found is not None and _fuse_binding(system, found[0], found[1], found[2], h, v0,
                                               v1, rest, J_o, s_o, act, on):
            worked = found[3]
        else:
            on, feasible, worked = _tied_components(J_o, s_o, w, v1, rest, pairs, h, late,
                                                    act, rcond)
    v1 = np.where(act[:, None], v1, 0.0)
    rest = np.where(act[:, None], rest, 0.0)
    vel = saturate_groups(v1, rest, v_max_m_s, pairs, h, saturation)
    return ReciprocalResult(vel, v1 + rest, v1, w, pairs, h, on, feasible, keys, worked)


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

    def __init__(self, params: NsbParams | None = None) -> None:
        self.params = params if params is not None else NsbParams()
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
            # would turn the formation's correction into a lasting orbit (see above)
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
                                       self._binding_keys)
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
