"""Seed 000's circular-constraint variant (its Table 2): each vehicle's problem as a
nonlinear program, solved by IPOPT through CasADi.

The same problem as :class:`~offboard.planning.dmpc.qp.VehicleQP` (the dynamics, the
cost, the terminal rows at the same quadratic price for a miss or, with an infinite
price, hard, as bounds on the states they fix, the speed polygon, the
attitude and input bounds), but the separation is the circle itself,
``|pos(k) - q(k)|^2 >= R^2`` against each neighbour's plan ``q``, not its half-plane:
the problem is no longer convex. Each row may miss at ``slack_weight`` per m^2.

The same interface as VehicleQP (``set_state``, ``set_terminal``, ``set_separation``,
``solve``), so :class:`~offboard.planning.dmpc.nash.DistributedMPC` iterates it as it does
the QPs (``NashSettings.solver = "nlp"``). The NLP is built once, with the state, the
targets and the neighbours' plans as parameters, and each solve starts from the last
solution (IPOPT's warm start of the primal point; a new decision's, moved on by the
decision interval).
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from offboard.planning.dmpc.model import ATT, NU, NX, POS, VEL, LinearModel
from offboard.planning.dmpc.qp import QpLimits, QpResult, SepRow, shifted

__all__ = ["VehicleNLP"]

Array = NDArray[np.float64]
FAR = 1e6  # an unused neighbour slot's plan: never within reach


class VehicleNLP:
    """The circular-constraint NLP of one vehicle over ``n`` steps of ``model``."""

    def __init__(self, model: LinearModel, n: int, limits: QpLimits,
                 input_weights: tuple[float, float, float, float] = (1.0, 0.1, 0.1, 0.1),
                 regularisation: float = 1e-6, max_neighbours: int = 8,
                 slack_weight: float = 1e4, terminal_weight: float = 1e4,
                 tol: float = 1e-6, max_iter: int = 3000) -> None:
        self.model, self.n, self.limits = model, n, limits
        self.hard_terminal = math.isinf(terminal_weight)
        self.weights = np.asarray(input_weights, dtype=float)
        self.u_ref = np.zeros(NU)
        self.max_neighbours = max_neighbours
        S = max_neighbours
        A, B, C = (ca.DM(model.A), ca.DM(model.B), ca.DM(model.C))
        X = ca.SX.sym("X", NX, n)
        U = ca.SX.sym("U", NU, n)
        sig = ca.SX.sym("sig", max(S * n, 1))
        s0 = ca.SX.sym("s0", NX)
        tgt = ca.SX.sym("tgt", 6, n)  # position and velocity rows of every step
        mask = ca.SX.sym("mask", n)  # 1 where a step has terminal rows
        q = ca.SX.sym("q", 3, S * n)  # the neighbours' positions, slot-major
        d2 = ca.SX.sym("d2", max(S, 1))  # the distances to keep, squared
        pv = list(POS) + list(VEL)
        cost: Any = 0
        g, lbg, ubg = [], [], []
        prev = s0
        for k in range(n):
            # dynamics: s(k+1) = A s(k) + B u(k) + C
            g.append(X[:, k] - (A @ prev + B @ U[:, k] + C))
            lbg += [0.0] * NX
            ubg += [0.0] * NX
            prev = X[:, k]
            cost += ca.dot(ca.DM(self.weights) * U[:, k], U[:, k])
            if not self.hard_terminal:  # else bounds on the states (solve)
                miss = X[pv, k] - tgt[:, k]
                cost += terminal_weight * mask[k] * ca.dot(miss, miss)
            cost += regularisation * (ca.dot(X[:, k], X[:, k]) + ca.dot(U[:, k], U[:, k]))
            # speed polygon (equation 12)
            m = limits.polygon_sides
            for a in 2.0 * math.pi * np.arange(1, m + 1) / m:
                g.append(X[int(VEL[0]), k] * math.cos(a) + X[int(VEL[1]), k] * math.sin(a))
                lbg.append(-ca.inf)
                ubg.append(limits.v_max_m_s)
            # the circles (equation 15's own, not its half-plane)
            for s in range(S):
                dpos = X[POS, k] - q[:, s * n + k]
                g.append(ca.dot(dpos, dpos) - d2[s] + sig[s * n + k])
                lbg.append(0.0)
                ubg.append(ca.inf)
        cost += slack_weight * ca.sum1(sig)
        self._lbx = np.concatenate([
            np.tile(np.full(NX, -np.inf), n), np.tile(np.full(NU, -np.inf), n),
            np.zeros(sig.shape[0])])
        self._ubx = np.concatenate([
            np.tile(np.full(NX, np.inf), n), np.tile(np.full(NU, np.inf), n),
            np.full(sig.shape[0], np.inf)])
        att = np.asarray(limits.attitude_max_rad, dtype=float)
        lo_u = np.array([limits.uz_range_m_s2[0], *(-np.asarray(limits.rate_accel_max_rad_s2))])
        hi_u = np.array([limits.uz_range_m_s2[1], *limits.rate_accel_max_rad_s2])
        for k in range(n):
            self._lbx[NX * k + ATT] = -att
            self._ubx[NX * k + ATT] = att
            self._lbx[NX * n + NU * k:NX * n + NU * (k + 1)] = lo_u
            self._ubx[NX * n + NU * k:NX * n + NU * (k + 1)] = hi_u
        z = ca.vertcat(ca.vec(X), ca.vec(U), sig)
        p = ca.vertcat(s0, ca.vec(tgt), mask, ca.vec(q), d2)
        self.solver = ca.nlpsol("dmpc_nlp", "ipopt", {"x": z, "p": p, "f": cost,
                                                      "g": ca.vertcat(*g)},
                                {"ipopt.print_level": 0, "print_time": False,
                                 "ipopt.sb": "yes", "ipopt.tol": tol,
                                 "ipopt.max_iter": max_iter,
                                 "ipopt.warm_start_init_point": "yes"})
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self.nz = int(z.shape[0])
        self._x0 = np.zeros(self.nz)
        self._lam_g: Array | None = None
        self.origin = np.zeros(3)
        self._s0 = np.zeros(NX)
        self._tgt = np.zeros((n, 6))
        self._mask = np.zeros(n)
        self._q = np.full((S * n, 3), FAR)
        self._d2 = np.zeros(max(S, 1))

    def set_state(self, s0: Array, shift_steps: int = 0) -> None:
        """As VehicleQP's: the warm start is the last solution ``shift_steps`` on in
        time, in the new frame. The multipliers stay as they were: IPOPT's interior
        point took longer from shifted ones (seed 000's flight: 11.5 s against 8.3 s)."""
        s0 = np.asarray(s0, dtype=float).copy()
        if 0 < shift_steps < self.n:
            n = self.n
            xb = [(0, NX * n, NX), (NX * n, (NX + NU) * n, NU)]
            xb += [((NX + NU) * n + s * n, (NX + NU) * n + (s + 1) * n, 1)
                   for s in range(self.max_neighbours)]
            self._x0 = shifted(self._x0, xb, shift_steps)
        shift = s0[POS] - self.origin
        self.origin = s0[POS].copy()
        s0[POS] = 0.0
        self._s0 = s0
        xs = self._x0[:NX * self.n].reshape(self.n, NX)
        xs[:, POS] -= shift  # the last solution, in the new frame: the warm start

    def set_terminal(self, k_term: int, target_pos: Array, target_vel: Array) -> None:
        n, dt = self.n, self.model.dt_s
        k0 = min(max(int(k_term), 1), n)
        p = np.asarray(target_pos, dtype=float) - self.origin
        v = np.asarray(target_vel, dtype=float)
        self._mask[:] = 0.0
        for k in range(k0, n + 1):
            self._tgt[k - 1] = np.concatenate([p + v * (k - k0) * dt, v])
            self._mask[k - 1] = 1.0

    def set_separation(self, own_plan: Array, others: list[SepRow]) -> int:
        """Circles about each of ``others`` (positions (N, 3), the distance to keep);
        ``own_plan`` and any given normals are not needed: nothing is linearised."""
        n = self.n
        self._q[:] = FAR
        self._d2[:] = 0.0
        for s, row in enumerate(others[:self.max_neighbours]):
            self._q[s * n:(s + 1) * n] = np.asarray(row[0], dtype=float) - self.origin
            self._d2[s] = float(row[1]) ** 2
        return min(len(others), self.max_neighbours) * n

    def solve(self, k_term: int) -> QpResult:
        w0 = time.perf_counter()
        p = np.concatenate([self._s0, self._tgt.T.reshape(-1, order="F"), self._mask,
                            self._q.T.reshape(-1, order="F"), self._d2])
        lbx, ubx = self._lbx, self._ubx
        if self.hard_terminal:  # the terminal rows as bounds on the states they fix
            steps = np.flatnonzero(self._mask > 0)
            idx = NX * steps[:, None] + np.concatenate([POS, VEL])[None, :]
            lbx, ubx = lbx.copy(), ubx.copy()
            lbx[idx] = ubx[idx] = self._tgt[steps]
        kw = {"x0": self._x0, "p": p, "lbx": lbx, "ubx": ubx,
              "lbg": self._lbg, "ubg": self._ubg}
        if self._lam_g is not None:
            kw["lam_g0"] = self._lam_g
        res = self.solver(**kw)
        stats = self.solver.stats()
        wall = time.perf_counter() - w0
        ok = bool(stats.get("success", False))
        status = str(stats.get("return_status", ""))
        x = np.asarray(res["x"], dtype=float).reshape(-1)
        n = self.n
        states = x[:NX * n].reshape(n, NX).copy()
        inputs = x[NX * n:NX * n + NU * n].reshape(n, NU).copy()
        if ok:
            self._x0 = x.copy()
            self._lam_g = np.asarray(res["lam_g"], dtype=float).reshape(-1)
        else:
            states[:] = np.nan
            inputs[:] = np.nan
        states[:, POS] += self.origin
        k = min(max(int(k_term), 1), n)
        cost = float(np.einsum("kj,j,kj->", inputs[:k], self.weights, inputs[:k])) if ok \
            else math.nan
        sig = x[NX * n + NU * n:]
        t_solver = float(stats.get("t_wall_total", wall))
        return QpResult(status, ok, states, inputs, cost, int(stats.get("iter_count", 0)),
                        t_solver, wall, float(sig.max()) if ok and sig.size else 0.0, 0.0)
