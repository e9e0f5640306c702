"""Seed 000's centralised variant (its Table 1): one QP over the whole fleet.

The same formulation as :mod:`offboard.planning.dmpc.nash`, per vehicle (each block is a
:class:`~offboard.planning.dmpc.qp.VehicleQP` without separation slots: dynamics,
terminal rows, the speed polygon, the attitude and input bounds), stacked into one
problem, with the separation as coupling rows between every pair at every step:
``n(k)' (pos_i(k) - pos_j(k)) >= R`` with ``n(k)`` the unit vector from j to i in the
last iterate (equation 15, linearised about both plans at once). Each row has a slack
priced per metre, as the distributed rows do. The first solve has no coupling rows
(seed 000's start); then the rows are re-linearised about the last solution until no
plan moves more than ``tol_m`` or the cost by no more than ``tol_cost_rel``, with no
slack, or ``max_iterations`` solves.

The structure is built once; each solve updates vectors and the coupling rows' values,
and OSQP warm-starts from the last solution (a new decision's first solve from the last
solution and multipliers moved on by the decision interval, as the distributed QPs').
"""

from __future__ import annotations

import math
import time

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from offboard.planning.dmpc.model import NU, NX, POS, LinearModel
from offboard.planning.dmpc.nash import Decision, NashSettings
from offboard.planning.dmpc.qp import QpLimits, VehicleQP, shifted

__all__ = ["CentralisedMPC"]

Array = NDArray[np.float64]
INF = np.inf


class CentralisedMPC:
    """One QP for ``n_vehicles`` over ``n`` steps; :meth:`decide` as DistributedMPC's."""

    def __init__(self, model: LinearModel, n: int, n_vehicles: int, limits: QpLimits,
                 settings: NashSettings) -> None:
        self.model, self.n, self.settings = model, n, settings
        V = n_vehicles
        self.blocks = [VehicleQP(model, n, limits, settings.input_weights,
                                 settings.regularisation, max_neighbours=0, max_obstacles=0,
                                 eps=settings.eps, polish=settings.polish,
                                 max_iter=settings.osqp_max_iter,
                                 slack_weight=settings.slack_weight,
                                 terminal_weight=settings.terminal_weight)
                       for _ in range(V)]
        b = self.blocks[0]
        self.nz_i, self.m_i = b.nz, b.m
        self.pairs = [(i, j) for i in range(V) for j in range(i + 1, V)]
        n_c = len(self.pairs) * n  # coupling rows, one slack each
        nz = V * self.nz_i + n_c
        self.nz, self.n_c = nz, n_c
        P = sp.block_diag([q.P for q in self.blocks] + [sp.csc_matrix((n_c, n_c))], format="csc")
        # A as one COO list: every block's rows, then the coupling rows (3 values of
        # vehicle i, 3 of vehicle j, the slack; in that order, 7 a row), then slack >= 0
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        for i, q in enumerate(self.blocks):
            c = q.Acsc.tocoo()
            rows += (c.row + i * self.m_i).tolist()
            cols += (c.col + i * self.nz_i).tolist()
            vals += c.data.tolist()
        self._c0 = len(vals)  # where the coupling values start
        r0 = V * self.m_i
        for p, (i, j) in enumerate(self.pairs):
            for k in range(n):
                r = p * n + k
                for d in POS.tolist():
                    rows += [r0 + r, r0 + r]
                    cols += [i * self.nz_i + NX * k + d, j * self.nz_i + NX * k + d]
                    vals += [1.0, -1.0]
                rows.append(r0 + r)
                cols.append(V * self.nz_i + r)
                vals.append(1.0)
        for r in range(n_c):
            rows.append(r0 + n_c + r)
            cols.append(V * self.nz_i + r)
            vals.append(1.0)
        self.m = r0 + 2 * n_c
        coo = sp.coo_matrix((np.arange(1, len(vals) + 1, dtype=float), (rows, cols)),
                            shape=(self.m, nz))
        A = coo.tocsc()
        self._perm = A.data.astype(np.int64) - 1  # CSC position -> COO index
        self._vals = np.asarray(vals, dtype=float)
        A.data = self._vals[self._perm].copy()
        self.A = A
        self.q = np.zeros(nz)
        self.q[V * self.nz_i:] = settings.slack_weight
        self.l = np.full(self.m, -INF)
        self.u = np.full(self.m, INF)
        self.solver = osqp.OSQP()
        self.solver.setup(P=P, q=self.q, A=A, l=self.l, u=self.u, verbose=False,
                          eps_abs=settings.eps, eps_rel=settings.eps,
                          max_iter=settings.osqp_max_iter, polishing=settings.polish,
                          warm_starting=True)
        self.last: Decision | None = None
        self._x: Array | None = None  # the last solution, and its multipliers
        self._y: Array | None = None

    def _warm_start(self, steps: int, moved: Array) -> None:
        """As the distributed QPs': the last solution and its multipliers ``steps`` on
        in time, each block's positions in its new frame (``moved``, its origin's move)."""
        if self._x is None or self._y is None or not 0 < steps < self.n:
            return
        V, n, b0 = len(self.blocks), self.n, self.blocks[0]
        xb = [(i * self.nz_i + a, i * self.nz_i + b, w) for i in range(V)
              for a, b, w in b0.x_blocks()]
        xb += [(V * self.nz_i + p * n, V * self.nz_i + (p + 1) * n, 1)
               for p in range(len(self.pairs))]
        yb = [(i * self.m_i + a, i * self.m_i + b, w) for i in range(V)
              for a, b, w in b0.y_blocks()]
        yb += [(V * self.m_i + p * n, V * self.m_i + (p + 1) * n, 1)
               for p in range(2 * len(self.pairs))]  # the coupling rows, their slacks'
        x = shifted(self._x, xb, steps)
        for i in range(V):
            x[i * self.nz_i:i * self.nz_i + NX * n].reshape(n, NX)[:, POS] -= moved[i]
        self.solver.warm_start(x=x, y=shifted(self._y, yb, steps))

    def _gather(self, coupling_on: bool, lo_c: Array) -> None:
        V, mi = len(self.blocks), self.m_i
        for i, b in enumerate(self.blocks):
            self.l[i * mi:(i + 1) * mi] = b.l
            self.u[i * mi:(i + 1) * mi] = b.u
            self.q[i * self.nz_i:(i + 1) * self.nz_i] = b.q
        base = V * mi
        self.l[base:base + self.n_c] = lo_c if coupling_on else -INF
        self.u[base:base + self.n_c] = INF
        self.l[base + self.n_c:] = 0.0

    def _set_normals(self, plans: Array, origins: Array) -> Array:
        """The coupling rows' values from ``plans`` (V, N, 12); returns their bounds."""
        n = self.n
        vals = self._vals
        lo = np.empty(self.n_c)
        for p, (i, j) in enumerate(self.pairs):
            d = plans[i][:, POS] - plans[j][:, POS]
            norm = np.linalg.norm(d, axis=1)
            nrm = d / np.maximum(norm, 1e-9)[:, None]
            nrm[norm < 1e-9] = np.array([1.0, 0.0, 0.0])
            for k in range(n):
                r = p * n + k
                v0 = self._c0 + 7 * r
                vals[v0:v0 + 6:2] = nrm[k]
                vals[v0 + 1:v0 + 6:2] = -nrm[k]
                # each block is posed about its start: the rows shift by the origins
                lo[r] = self.settings.separation_m - float(nrm[k] @ (origins[i] - origins[j]))
        self.A.data = vals[self._perm]
        return lo

    def decide(self, states: Array, k_term: int | Array, target_pos: Array, target_vel: Array,
               active: NDArray[np.bool_] | None = None, t_shift_steps: int = 2) -> Decision:
        st = self.settings
        w0 = time.perf_counter()
        V, n = len(self.blocks), self.n
        kt = np.broadcast_to(np.asarray(k_term, dtype=int), (V,))
        before = np.array([b.origin for b in self.blocks])
        for i, b in enumerate(self.blocks):
            b.set_state(states[i])
            b.set_terminal(int(kt[i]), target_pos[i], target_vel[i])
            b.set_separation(np.zeros((n, 3)), [])
        origins = np.array([b.origin for b in self.blocks])
        self._warm_start(t_shift_steps, origins - before)
        dec = Decision(np.full((V, n, NX), np.nan), np.full((V, n, NU), np.nan),
                       np.zeros(V), 0, False)
        plans = None
        for it in range(st.max_iterations + 1):
            if plans is None:
                self._gather(False, np.zeros(self.n_c))
                self.solver.update(q=self.q, l=self.l, u=self.u)
            else:
                lo = self._set_normals(plans, origins)
                self._gather(True, lo)
                self.solver.update(q=self.q, l=self.l, u=self.u, Ax=self.A.data)
            q0 = time.perf_counter()
            res = self.solver.solve(raise_error=False)
            dec.qp_wall_s += time.perf_counter() - q0
            dec.solves += 1
            dec.osqp_solve_s += float(res.info.solve_time)
            status = str(res.info.status)
            if res.info.status_val not in (1, 2):
                dec.fallbacks.append(f"fleet: {status}")
                break
            x = np.asarray(res.x, dtype=float)
            self._x, self._y = x.copy(), np.asarray(res.y, dtype=float).copy()
            new = np.empty((V, n, NX))
            inputs = np.empty((V, n, NU))
            for i in range(V):
                z = x[i * self.nz_i:(i + 1) * self.nz_i]
                new[i] = z[:NX * n].reshape(n, NX)
                new[i][:, POS] += origins[i]
                inputs[i] = z[NX * n:NX * n + NU * n].reshape(n, NU)
            moved = math.inf if plans is None else float(np.abs(new[:, :, POS]
                                                                - plans[:, :, POS]).max())
            plans = new
            dec.plans, dec.inputs = plans, inputs
            for i, b in enumerate(self.blocks):
                k = int(kt[i])
                du = inputs[i][:k] - b.u_ref
                dec.costs[i] = float(np.einsum("kj,j,kj->", du, b.weights, du))
            dec.iterations = it
            dec.cost_history.append(float(dec.costs.sum()))
            slack = float(x[V * self.nz_i:].max()) if self.n_c else 0.0
            h = dec.cost_history
            d_cost = abs(h[-1] - h[-2]) / max(abs(h[-2]), 1e-9) if len(h) > 1 else math.inf
            # as the Nash iteration's test: no plan moves, or the cost does not
            if it >= 1 and (moved <= st.tol_m or d_cost <= st.tol_cost_rel) and slack <= 1e-2:
                dec.converged = True
                break
        dec.status = [status] * V
        dec.wall_s = time.perf_counter() - w0
        self.last = dec
        return dec
