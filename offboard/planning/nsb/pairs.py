"""The pair rows of the reciprocal rule: a vehicle pair's distance as one task of both
vehicles (see :mod:`offboard.planning.nsb.reciprocal`), the pairs within reach (a compiled
search), their rates ``h(D)``, Jacobians and shares, the roundabout turn, and the
saturation that keeps the rows a velocity met."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from offboard.planning.nsb.algebra import _UP_NED, Array, saturate

__all__ = [
    "NeighbourPairs",
    "pair_rate",
    "pair_floor",
    "pair_reach_m",
    "neighbour_pairs",
    "pair_jacobian",
    "pair_shares",
    "roundabout_sidestep",
    "saturate_groups",
]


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
