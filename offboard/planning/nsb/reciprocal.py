"""Task 1 under the reciprocal rule (``neighbour_rule = 'reciprocal'``): the fleet's
velocity nearest the lower tasks that meets every obstacle row and every pair row.

The distance of a pair is a task of the fleet, not of one vehicle:

  sigma = D = |p_i - p_j|,   J = dD/d(p_1 .. p_N) = [.. u^T (block i) .. -u^T (block j) ..],
  u = (p_i - p_j) / D,   |J|^2 = 2,   J^+ h = (u h / 2 at i, -u h / 2 at j):

the minimum-norm solution gives each vehicle half of the pair's rate, and
N(J) = I - J^+ J removes only the pair's relative motion along u, leaving its common
motion and its rotation free. Stacking every obstacle row (on its vehicle's block) and
the pair rows that are on into J_1, v = J_1^+ sigma_dot_1 + N(J_1) w, with w the fused
lower tasks, and J_1 v = sigma_dot_1: an on pair's distance follows

  dD/dt = u . (v_i - v_j) = h(D)                                     (one pair, one law)

A pair row is on when the pair would otherwise close faster than the law allows: the
velocity is the one nearest to w that meets the obstacle rows and keeps every pair at

  dD/dt >= h(D),  h(D) = lambda_o (d_safe - D)                   D <= d_safe (seed 002),
                  h(D) = -(sqrt(2 a x + b^2) - b),  x = D - d_safe,   D > d_safe,
                  b = a (1/lambda_o + t_r),

and the rows that bind at that velocity are the ones on (a least-distance problem,
solved exactly). Its solution touches only the vehicles that rows tie: with each vehicle
first fused alone (v_0), the rows v_0 breaks are taken in, then any row the new velocity
breaks, one at a time, dropping a row whose multiplier would turn negative, until no row
breaks (Lawson and Hanson's active-set iteration on the dual;
:class:`~offboard.planning.nsb.solver.DualActiveSet`).
J_1 is then block diagonal over the groups that the binding rows tie, and a vehicle no
row holds keeps v_0. Outside d_safe, -h is a closing-speed limit:
the largest closing speed from which the pair, reacting after t_r + 1/lambda_o and then
decelerating at a, stops at d_safe (x = c (t_r + 1/lambda_o) + c^2 / (2 a)). a is
2 braking_m_s2 (each vehicle braking at braking_m_s2), or braking_m_s2 alone when the
neighbour is inactive and the one active vehicle takes the whole rate; t_r is
reaction_s. h is continuous at d_safe, -h(x) <= lambda_o |x| on both sides, and along
dD/dt = h(D) outside, d^2D/dt^2 = h' h = a (1 - b / sqrt(2 a x + b^2)) < a.

The vehicles are sent v + k (p_ref - p) (the reference integrated, see NsbParams), so
each pair is held to the law twice: its references, u_r . (v_i - v_j) >= h(D_r), and,
with avoid_closer_position, the vehicles themselves under the velocities they are sent,
u_p . (v_i - v_j + k (l_i - l_j)) >= h(D_p), l = p_ref - p: a reference running ahead of
its vehicle towards a neighbour no longer pulls the vehicle in faster than the law.

No oscillation (seed 002's concern, which its lower-ID rule answers by letting only one
vehicle of a pair avoid): a mutual repulsion loop comes from each vehicle reacting to
the other as to an obstacle, both taking the whole rate (the pair then separates at
2 lambda_o (d_safe - D), twice the law) or each feeding the other's velocity forward
(each reacts to the other's reaction). Here a pair has one task and one rate, and every
row is a function of positions only (the references', the vehicles' and the lower
tasks at this tick): no vehicle's velocity enters any row, and an on pair's distance
obeys a scalar first-order law, whose solutions are monotone in time. Per tick, with
p += v dt (the reference, or a vehicle flying its command), the triangle inequality gives

  D_{k+1} = |p_i - p_j + dt (v_i - v_j)| >= D_k + dt u . (v_i - v_j) >= D_k + dt h(D_k),

so x_{k+1} >= (1 - lambda_o dt) x_k: for lambda_o dt < 1 a pair at or outside d_safe
stays outside, and a pair inside moves out without turning back. D crosses d_safe at
most once, outwards, and never oscillates about it.

Symmetric deadlock (a vehicle's goal straight behind its neighbour, the whole row
blocked) is broken by a roundabout when the vehicles fly to goals of their own: each
vehicle of a pair turns its share of the closing speed the pair law takes from the lower
tasks, g max(0, min(h, 0) - u . (w_i - w_j)), to its right as seen from above facing
the neighbour, r_i = z_down x (p_j - p_i) / D. The two turn opposite ways, so the pair
rotates about its middle; every vehicle turns the same way, so a crowd circles one way
round, and a ring rotating rigidly keeps its distances (its rows do not stop it). The turn is added to w,
below the avoidance task, so it never breaks a pair law. In a formation there is no
turn: it would turn the formation's correction, which does not fade as the pair
rotates, into a lasting orbit (seed 002's mission, turn on: the vehicles circled each
other behind the second obstacle until the time limit).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dpotrs

from offboard.planning.nsb.active_set import _binding_steps
from offboard.planning.nsb.algebra import _EYE3, RCOND, Array, _pinv
from offboard.planning.nsb.pairs import (
    NeighbourPairs,
    _groups,
    neighbour_pairs,
    pair_floor,
    pair_jacobian,
    roundabout_sidestep,
    saturate_groups,
)
from offboard.planning.nsb.solver import (
    DEFAULT_SOLVER,
    LeastDistanceSolver,
    PairSystem,
    least_distance,
)

__all__ = ["ReciprocalResult", "reciprocal_avoidance"]

_EMPTY_KEYS = np.zeros(0, dtype=np.int64)
_EMPTY_MASK = np.zeros(0, dtype=bool)
_EMPTY_ROWS = np.zeros(0, dtype=np.intp)


_KERNELS_LOADED = False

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


def _fuse_binding(system: PairSystem, work: NDArray[np.intp], lam: Array,
                  upper: Array | None, h: Array, v0: Array, v1: Array, rest: Array,
                  J_o: Array, s_o: Array, act: NDArray[np.bool_], on: NDArray[np.bool_]
                  ) -> bool:
    """The NSB fusion of the binding rows ``work`` (multipliers ``lam``, ``Q = R^T R``;
    ``upper`` None: factored here): ``v = v_0 + P A_on^T lam`` and ``v_1 = x_E + P A_on^T mu``,
    the minimum-norm solutions of ``[E; A_on] v = [e; h_on]`` nearest w' and nearest 0, as
    ``J_1^+`` gives them, for the vehicles the rows move. Writes ``v1``, ``rest`` = v - v_1
    and ``on`` in place. False (nothing written) when that is not the fusion ``J_1^+``:
    rows that only bind to rounding that leave the others dependent, or a moved vehicle
    whose obstacle rows are inconsistent (``x_E`` their least-squares solution)."""
    sel = lam > 1e-12 * max(float(lam.max(initial=0.0)), 1e-300)
    if upper is None or not sel.all():  # multipliers at rounding level: those rows are not on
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
    solver: LeastDistanceSolver = DEFAULT_SOLVER,
) -> ReciprocalResult:
    """The fleet's velocity under the reciprocal rule (see the module docstring).

    ``J_o`` (N, K, 3), ``sigma_dot_o`` (N, K): each vehicle's obstacle rows (zero-padded,
    as :func:`avoidance_task` with no neighbour); ``lower_ned_m_s`` (N, 3): each vehicle's
    fused lower tasks ``w``; ``ref_pairs`` and ``vehicle_pairs`` (aligned, or None): the
    pair rows (:func:`neighbour_pairs`). With the roundabout turn, ``w' = w + turn``, each
    vehicle is first fused alone, ``v_0 = J_o^+ sigma_dot_o + N(J_o) w'``. If that breaks a
    pair row, the fleet gets the velocity nearest to ``w'`` that meets every vehicle's
    obstacle rows and every pair row; that is the NSB fusion ``v = J_1^+ sigma_dot_1 +
    N(J_1) w'`` whose ``J_1`` stacks the obstacle rows and the pair rows that bind. The
    binding rows are those of the least-distance problem that ``solver`` solves
    (:mod:`~offboard.planning.nsb.solver`; the default, a working-set method, only visits
    the rows ``v_0`` breaks and those that break as it goes, so only the vehicles those
    rows tie are solved together: ``J_1`` is block diagonal over them); every other
    vehicle keeps ``v_0``. ``start_keys`` (the ``on_keys`` of the last tick) seeds the
    working set; the result does not depend on it. Should the solver find that no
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
        system = PairSystem(pairs.first, pairs.second, pairs.unit * act[pairs.first, None],
                            -pairs.unit * act[pairs.second, None], proj, n, rcond,
                            ~np.any(J_o != 0.0, axis=(1, 2)))
        start = (_EMPTY_ROWS if start_keys is None or start_keys.size == 0
                 else np.nonzero(np.isin(keys, start_keys))[0])
        found = solver(system, h - system.rate(v0), start)  # min |x| s.t. A P x >= lack
        if found is not None and _fuse_binding(system, found.rows, found.multipliers,
                                               found.factor, h, v0, v1, rest, J_o, s_o,
                                               act, on):
            worked = found.worked
        else:
            on, feasible, worked = _tied_components(J_o, s_o, w, v1, rest, pairs, h, late,
                                                    act, rcond)
    v1 = np.where(act[:, None], v1, 0.0)
    rest = np.where(act[:, None], rest, 0.0)
    vel = saturate_groups(v1, rest, v_max_m_s, pairs, h, saturation)
    return ReciprocalResult(vel, v1 + rest, v1, w, pairs, h, on, feasible, keys, worked)
