"""The least-distance problem of the reciprocal rule, and its solvers.

Each tick the reciprocal rule asks for the velocity nearest the lower tasks that meets
the pair rows (:mod:`~offboard.planning.nsb.reciprocal`). With each vehicle first fused
alone (``v_0``) and free only in the null space ``P_i`` of its obstacle rows, that is the
least-distance problem (LDP)

    min 1/2 |x|^2   subject to   G x >= f,        x = v - v_0  (3 N,),

``G = A P`` (P, 3 N): a pair row ``g_first . v_first + g_second . v_second >= h`` becomes
``(P g_first) . x_first + (P g_second) . x_second >= h - A v_0 = f``. Its KKT conditions:
``x = G^T u``, ``u >= 0``, ``u_p (G x - f)_p = 0``; the rows with ``u_p > 0`` are the ones
that bind, which the NSB fusion then stacks into ``J_1``.

A :class:`LeastDistanceSolver` takes G as a :class:`PairSystem` (its rows by their two
vehicles' blocks; ``G.matrix()`` is the dense G), f, and a guess of the binding rows, and
returns the binding rows and their multipliers (:class:`LeastDistance`), or None when no
x meets the rows (or it gave up). Backends:

* :class:`DualActiveSet` (the default): Lawson and Hanson's active-set iteration on the
  dual, compiled (:mod:`~offboard.planning.nsb.active_set`), working on the pair rows'
  sparsity and started from the guess;
* :class:`Daqp`: DAQP's dual active-set QP solver on the dense G (the optional ``daqp``
  package: ``pip install daqp``, or the ``bench`` extra).

:func:`least_distance` is the same problem for any dense G, by non-negative least
squares; the reciprocal rule's fallback uses it on a component's rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dpotrf, dpotrs
from scipy.optimize import nnls

from offboard.planning.nsb.active_set import _binding_kernel, _binding_steps
from offboard.planning.nsb.algebra import Array

__all__ = [
    "PairSystem",
    "LeastDistance",
    "LeastDistanceSolver",
    "DualActiveSet",
    "Daqp",
    "DEFAULT_SOLVER",
    "least_distance",
]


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


class PairSystem:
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

    def __len__(self) -> int:
        return int(self.first.shape[0])

    def matrix(self, vehicles: NDArray[np.intp] | None = None) -> Array:
        """The dense ``G = A P`` (P, 3 m) over the blocks of ``vehicles`` (m,), sorted
        (default: all N); a row's block of a vehicle not in ``vehicles`` is left out."""
        if vehicles is None:
            vehicles = np.arange(self.n, dtype=np.intp)
        col = np.full(self.n, -1, dtype=np.intp)
        col[vehicles] = np.arange(vehicles.shape[0])
        out = np.zeros((len(self), vehicles.shape[0], 3))
        rows = np.arange(len(self))
        for ends, pg in ((self.first, self.pg_first), (self.second, self.pg_second)):
            held = col[ends] >= 0
            out[rows[held], col[ends[held]]] += pg[held]
        return out.reshape(len(self), -1)

    def change(self, rows: NDArray[np.intp], multipliers: Array) -> Array:
        """``x = G^T u`` (N, 3) of the multipliers of ``rows``: the velocity change
        ``sum_p u_p (P g)_p`` on the vehicles."""
        coef = np.zeros((rows.shape[0], 2))
        coef[:, 0] = multipliers
        return _binding_steps(self.ends, self.rows, rows.astype(np.int64), coef, self.n)[:, :3]


def _binding_rows(system: PairSystem, lack0: Array, start: NDArray[np.intp], tol: float,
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
class LeastDistance:
    """A solution of the LDP: the rows that bind and their multipliers, ``x = G^T u``.

    ``rows`` (W,) in the solver's order, ``multipliers`` (W,) >= 0 (a multiplier at
    rounding level is the caller's to drop); ``factor``: R (W, W) upper with
    ``G_W G_W^T = R^T R``, when the solver kept it (None: the caller factors); ``worked``
    (P,): the rows the solver worked with (the vehicles it solved together)."""

    rows: NDArray[np.intp]
    multipliers: Array
    factor: Array | None
    worked: NDArray[np.bool_]

    def x(self, G: PairSystem) -> Array:
        """The solution ``x = G^T u`` (N, 3), the change to each vehicle's velocity."""
        return G.change(self.rows, self.multipliers)


class LeastDistanceSolver(Protocol):
    """``min 1/2 |x|^2`` subject to ``G x >= f`` (see the module docstring)."""

    @property
    def name(self) -> str:
        """The backend's name, as benchmarks print it."""
        ...

    def __call__(self, G: PairSystem, f: Array, start: NDArray[np.intp]
                 ) -> LeastDistance | None:
        """``f`` (P,) the rows' lack, ``start`` the rows thought to bind (e.g. those that
        bound at the last tick; the solution does not depend on it). None when no x meets
        the rows, or the solver gave up."""
        ...


@dataclass(frozen=True)
class DualActiveSet:
    """The compiled dual active-set method (:func:`_binding_rows`): a row counts as broken
    when it lacks more than ``tol``; at most ``4 P + 8`` pivots."""

    tol: float = 1e-9
    name: str = "dual_active_set"

    def __call__(self, G: PairSystem, f: Array, start: NDArray[np.intp]
                 ) -> LeastDistance | None:
        found = _binding_rows(G, f, start, self.tol, 4 * len(G) + 8)
        if found is None:
            return None
        return LeastDistance(*found)


@dataclass(frozen=True)
class Daqp:
    """DAQP (Arnström, Bemporad and Axehill's dual active-set QP solver) on the dense G,
    over the vehicles the rows touch: ``min 1/2 x^T I x`` subject to ``f <= G x``. The
    rows of ``start`` are its first working set (``sense`` 1); should it fail from there,
    it starts again from none. ``primal_tol`` is DAQP's feasibility tolerance; a
    multiplier above ``multiplier_tol`` marks a binding row. Needs the ``daqp`` package,
    imported on the first solve."""

    primal_tol: float = 1e-9
    multiplier_tol: float = 0.0
    name: str = "daqp"

    def __call__(self, G: PairSystem, f: Array, start: NDArray[np.intp]
                 ) -> LeastDistance | None:
        solve = _daqp_solve()
        vehicles = np.unique(np.concatenate([G.first, G.second]))
        A = G.matrix(vehicles)
        q = A.shape[1]
        lower = np.ascontiguousarray(f, dtype=float)
        upper = np.full(lower.shape[0], 1e30)  # DAQP's infinity
        sense = np.zeros(lower.shape[0], dtype=np.int32)
        sense[start] = 1  # active: the first working set
        H, c = np.eye(q), np.zeros(q)
        _, _, flag, info = solve(H, c, A, upper, lower, sense, primal_tol=self.primal_tol)
        if flag < 0 and start.size:
            _, _, flag, info = solve(H, c, A, upper, lower, np.zeros_like(sense),
                                     primal_tol=self.primal_tol)
        if flag not in (1, 2):  # 1 optimal, 2 soft optimal; < 0 infeasible or gave up
            return None
        u = -np.asarray(info["lam"], dtype=float)  # a lower bound's multiplier is <= 0
        rows = np.nonzero(u > self.multiplier_tol)[0].astype(np.intp)
        return LeastDistance(rows, u[rows], None, u > self.multiplier_tol)


def _daqp_solve() -> Any:
    try:
        import daqp
    except ImportError:
        raise ImportError("the Daqp least-distance backend needs the daqp package, a "
                          "dependency of the project: pip install daqp") from None
    return daqp.solve


DEFAULT_SOLVER: LeastDistanceSolver = DualActiveSet()
"""The backend the reciprocal rule uses unless it is given one: on the planner's own
problems DAQP takes 6x its time at 20 vehicles and 40x or more at 100
(``tools/bench_nsb_solver.py``, docs/benchmarks.md)."""
