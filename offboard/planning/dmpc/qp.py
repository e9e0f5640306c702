"""One vehicle's receding-horizon QP (seed 000, equations 10-16 and 18-19), on OSQP.

The decision vector is ``z = [s(1); ...; s(N); u(0); ...; u(N-1)]``: the states are kept
as variables and tied by the dynamics as equality rows, ``s(k+1) - A s(k) - B u(k) = C``
with ``s(0)`` the vehicle's state. This is the prediction model of equation 8 (the
states it gives are ``E s(0) + F U + G``) in its sparse form: the same solution, with
O(N) non-zeros where the condensed ``F`` has O(N^2).

* **Cost** (equations 10, 16, 18): ``sum_k u(k)' Q u(k)``, ``Q = diag(input_weights)``
  (seed 000: ``diag(1, 0, 0, 0)``), plus ``regularisation`` on every variable so that
  the inputs the seed leaves free (they cost nothing) have one solution.
* **Energy about hover** (``energy_about_hover``; not seed 000's): ``u_z - g`` in
  place of ``u_z`` in the cost. Seed 000's ``sum u_z^2`` pays for holding the vehicle
  up, and its linear part ``2 g sum (u_z - g)`` rewards sinking: a live plan sags and
  climbs back to every terminal point.
* **Tracking** (not in seed 000; zero there): ``tracking_weights`` (wp, wv) price each
  step's distance from a reference, ``wp |pos(k) - r(k)|^2 + wv |vel(k) - r'(k)|^2``.
  A live planner needs it: with the control energy alone, every horizontal path back to
  the terminal point costs next to nothing (the attitude inputs are cheap), and a plan
  is one of many near-optimal ones, different each decision.
* **Terminal formation** (equation 11): from step ``K`` on, the position and velocity
  are the target's: its point at step ``K``, then straight on at its velocity. The
  dynamics then hold the attitude level from ``K`` on. Steps before ``K`` are free. A
  live vehicle's state can make the rows unreachable (it lags its plan, or too few
  steps are left); so each row may miss, at ``terminal_weight`` times the miss squared
  (a smooth price, which ADMM converges on where an L1 price stalls it). Where the rows
  can be met the miss is of the order of the solver's tolerance. With an infinite
  ``terminal_weight`` the rows are hard, as equation 11 states them (no miss variables;
  an unreachable target is then an infeasible QP, and the caller's fallback).
* **Altitude floor** (not in seed 000): ``z(k) >= floor`` once :meth:`set_floor` is
  called, so that a plan that gives way does not dive into the ground.
* **Vertical speed** (not in seed 000): within ``QpLimits.vz_range_m_s``, an
  autopilot's climb and descent limits (PX4's MPC_Z_VEL_MAX_UP / _DN).
* **Speed polygon** (equation 12): ``vx cos(2 pi m / M) + vy sin(2 pi m / M) <= v_max``.
* **Attitude and input bounds** (equations 13-14).
* **Separation** (equation 15, in 3-D): against another vehicle's communicated plan
  ``q(k)``, linearised about this vehicle's last plan ``p(k)``, the half-plane
  ``n(k)' (pos(k) - q(k)) >= R`` with ``n(k) = (p(k) - q(k)) / |p(k) - q(k)|``. It
  implies ``|pos(k) - q(k)| >= R`` (Cauchy-Schwarz). The same rows keep the vehicle
  from an obstacle's predicted centre, at its radius plus a margin. Linearised about
  plans that still cross (the first iteration's), the half-planes of successive steps
  can face opposite ways and admit no trajectory; so each row has a slack ``>= 0``
  priced at ``slack_weight`` per metre (an exact penalty: with a large enough price the
  slack is zero whenever the rows can be met). The iteration goes on until no plan
  needs any.

The matrices' sparsity is fixed at construction: ``max_neighbours`` and
``max_obstacles`` slots of N rows each, switched off by their bounds when unused. Each
solve only updates vectors and matrix values (``update(q=, l=, u=, Ax=)``) and starts
from the last solution (OSQP's warm start). A new decision's first solve starts from
the last solution and its multipliers moved on in time by the decision interval
(:meth:`VehicleQP.set_state`'s ``shift_steps``), the usual warm start of a receding
horizon: seed 000's flight takes 24,150 ADMM iterations so, 37,475 from them unmoved.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from offboard.planning.dmpc.model import ATT, NU, NX, POS, VEL, LinearModel

__all__ = ["QpLimits", "QpResult", "SepRow", "VehicleQP", "separation_normals", "shifted"]

Array = NDArray[np.float64]
INF = np.inf
# a separation row: the other's positions (N, 3), the distance, [the normals (N, 3)]
SepRow = tuple[Array, float] | tuple[Array, float, Array | None]


def separation_normals(own_plan: Array, row: SepRow) -> Array:
    """The unit normals (N, 3) of one neighbour's separation rows: the row's own (its
    split planes), else from the neighbour's plan towards ``own_plan`` at each step
    (north where the two coincide)."""
    given = row[2] if len(row) > 2 else None
    if given is not None:
        return np.asarray(given, dtype=float)
    d = own_plan - row[0]
    norm = np.linalg.norm(d, axis=1)
    nrm = d / np.maximum(norm, 1e-9)[:, None]
    nrm[norm < 1e-9] = np.array([1.0, 0.0, 0.0])
    return nrm


def shifted(v: Array, blocks: list[tuple[int, int, int]], steps: int) -> Array:
    """``v`` a number of steps on in time. ``blocks`` are its per-step parts, (start,
    end, values per step): each part's step k takes its step k + steps, and the last
    steps repeat its last one (a receding horizon's guess for its next problem)."""
    out = v.copy()
    for a, b, w in blocks:
        blk = v[a:b].reshape(-1, w)
        out[a:b] = np.vstack([blk[steps:], np.repeat(blk[-1:], steps, axis=0)]).reshape(-1)
    return out


@dataclass(frozen=True)
class QpLimits:
    """The bounds of equations 12-14 (seed 000's frame and units)."""

    v_max_m_s: float
    polygon_sides: int  # M
    attitude_max_rad: tuple[float, float, float]  # phi, theta, psi
    uz_range_m_s2: tuple[float, float]
    rate_accel_max_rad_s2: tuple[float, float, float]  # u_phi, u_theta, u_psi
    # vertical speed (m/s, up): not in seed 000; an autopilot's climb and descent limits
    vz_range_m_s: tuple[float, float] = (-math.inf, math.inf)


@dataclass
class QpResult:
    status: str
    ok: bool
    states: Array  # (N, 12)
    inputs: Array  # (N, 4)
    cost: float  # sum u' Q u over the steps before the terminal one
    iterations: int
    solve_time_s: float  # OSQP's own (setup excluded)
    wall_s: float  # the call, Python included
    slack_m: float = 0.0  # the largest separation the plan still misses
    terminal_miss: float = 0.0  # the largest miss of a terminal row (m or m/s)


class VehicleQP:
    """The QP of one vehicle over ``n`` steps of ``model``."""

    def __init__(self, model: LinearModel, n: int, limits: QpLimits,
                 input_weights: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                 regularisation: float = 1e-6, max_neighbours: int = 8,
                 max_obstacles: int = 0, eps: float = 1e-6, max_iter: int = 10000,
                 polish: bool = True, slack_weight: float = 1e4,
                 terminal_weight: float = 1e4, accept_residual: float = 0.0,
                 tracking_weights: tuple[float, float] = (0.0, 0.0),
                 energy_about_hover: bool = False, separation_from_step: int = 1) -> None:
        self.model, self.n, self.limits = model, n, limits
        self.separation_from_step = max(1, int(separation_from_step))
        self.tracking = (float(tracking_weights[0]), float(tracking_weights[1]))
        self.accept_residual = accept_residual
        self.weights = np.asarray(input_weights, dtype=float)
        self.slots = max_neighbours + max_obstacles
        self.max_neighbours, self.max_obstacles = max_neighbours, max_obstacles
        self.n_slack = (max_neighbours + max_obstacles) * n
        # a terminal row's miss (either sign); none with an infinite price: hard rows
        self.hard_terminal = math.isinf(terminal_weight)
        self.n_tslack = 0 if self.hard_terminal else 6 * n
        nz = (NX + NU) * n + self.n_slack + self.n_tslack
        self.nz = nz
        ss = (NX + NU) * n  # where the separation slacks start
        ts = ss + self.n_slack  # where the terminal slacks start
        self._ts = ts
        su = NX * n  # where the inputs start
        self._su = su
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        r = 0

        def put(row: int, col: int, val: float) -> None:
            rows.append(row)
            cols.append(col)
            vals.append(float(val))

        # dynamics: s(k+1) - A s(k) - B u(k) = C
        A, B = model.A, model.B
        for k in range(n):
            for i in range(NX):
                put(r + i, NX * k + i, 1.0)
                if k > 0:
                    for j in np.flatnonzero(A[i]).tolist():
                        put(r + i, NX * (k - 1) + j, -A[i, j])
                for j in np.flatnonzero(B[i]).tolist():
                    put(r + i, su + NU * k + j, -B[i, j])
            r += NX
        self.r_dyn = (0, r)
        # terminal/track rows: position and velocity of every step
        self.r_term = r
        for k in range(n):
            for i in np.concatenate([POS, VEL]).tolist():
                put(r, NX * k + i, 1.0)
                if not self.hard_terminal:
                    put(r, ts + r - self.r_term, 1.0)
                r += 1
        # speed polygon
        self.r_poly = r
        m = limits.polygon_sides
        ang = 2.0 * math.pi * np.arange(1, m + 1) / m
        for k in range(n):
            for a in ang:
                put(r, NX * k + int(VEL[0]), math.cos(a))
                put(r, NX * k + int(VEL[1]), math.sin(a))
                r += 1
        # attitude
        self.r_att = r
        for k in range(n):
            for i in ATT.tolist():
                put(r, NX * k + i, 1.0)
                r += 1
        # altitude floor (off unless set_floor): z(k) >= floor
        self.r_alt = r
        for k in range(n):
            put(r, NX * k + int(POS[2]), 1.0)
            r += 1
        # vertical speed
        self.r_vz = r
        for k in range(n):
            put(r, NX * k + int(VEL[2]), 1.0)
            r += 1
        # inputs
        self.r_inp = r
        for k in range(n):
            for j in range(NU):
                put(r, su + NU * k + j, 1.0)
                r += 1
        # separation slots: slot s, step k -> row r_sep + s n + k; 3 values each
        self.r_sep = r
        self._sep_nnz_start = len(vals)
        for _s in range(self.slots):
            for k in range(n):
                for i in POS.tolist():
                    put(r, NX * k + i, 1.0)
                r += 1
        for j in range(self.n_slack):  # each row's slack (after the 3 position values)
            put(self.r_sep + j, ss + j, 1.0)
        self.m_sep = r
        # the slacks are >= 0
        self.r_slack = r
        for j in range(self.n_slack):
            put(r, ss + j, 1.0)
            r += 1
        self.m = r
        coo = sp.coo_matrix((np.arange(1, len(vals) + 1, dtype=float), (rows, cols)),
                            shape=(r, nz))
        csc = coo.tocsc()
        self._perm = csc.data.astype(np.int64) - 1  # CSC position -> COO index
        self._vals = np.asarray(vals, dtype=float)
        csc.data = self._vals[self._perm].copy()
        self.Acsc = csc

        pdiag = np.full(nz, 2.0 * regularisation)
        pdiag[su:ss] += 2.0 * np.tile(self.weights, n)
        if not self.hard_terminal:
            pdiag[ts:] = 2.0 * terminal_weight  # a quadratic price on the terminal miss
        wp, wv = self.tracking
        for k in range(n):  # the tracking stage cost (zero in seed 000's problem)
            pdiag[NX * k + POS] += 2.0 * wp
            pdiag[NX * k + VEL] += 2.0 * wv
        self.P = sp.diags(pdiag).tocsc()
        self.q = np.zeros(nz)
        self.q[ss:ts] = slack_weight  # an L1 price on every metre of separation missing
        # the energy about hover: u' Q u with u_z - g in place of u_z (a linear term)
        self.u_ref = np.array([model.g if energy_about_hover else 0.0, 0.0, 0.0, 0.0])
        self.q[su:ss] = np.tile(-2.0 * self.weights * self.u_ref, n)
        self.l = np.full(r, -INF)
        self.u = np.full(r, INF)
        lim = limits
        self.l[self.r_poly:self.r_att] = -INF
        self.u[self.r_poly:self.r_att] = lim.v_max_m_s
        att = np.tile(np.asarray(lim.attitude_max_rad, dtype=float), n)
        self.l[self.r_att:self.r_alt], self.u[self.r_att:self.r_alt] = -att, att
        self.floor = -INF  # the altitude floor, in the mission's frame (z up)
        self.l[self.r_vz:self.r_inp] = lim.vz_range_m_s[0]
        self.u[self.r_vz:self.r_inp] = lim.vz_range_m_s[1]
        lo = np.tile([lim.uz_range_m_s2[0], *(-np.asarray(lim.rate_accel_max_rad_s2))], n)
        hi = np.tile([lim.uz_range_m_s2[1], *lim.rate_accel_max_rad_s2], n)
        self.l[self.r_inp:self.r_sep], self.u[self.r_inp:self.r_sep] = lo, hi
        self.l[self.r_slack:] = 0.0
        self.solver = osqp.OSQP()
        self.solver.setup(P=self.P, q=self.q, A=csc, l=self.l, u=self.u,
                          verbose=False, eps_abs=eps, eps_rel=eps, max_iter=max_iter,
                          polishing=polish, warm_starting=True)
        self.origin = np.zeros(3)  # the frame's origin, in the mission's (set_state)
        self._x: Array | None = None  # the last solution, in the frame
        self._y: Array | None = None  # ... and its multipliers

    # ------------------------------------------------------------------ the warm start
    def x_blocks(self) -> list[tuple[int, int, int]]:
        """The decision vector's per-step blocks: (start, end, values per step)."""
        n, sl = self.n, self._su + NU * self.n
        return ([(0, self._su, NX), (self._su, sl, NU)]
                + [(sl + s * n, sl + (s + 1) * n, 1) for s in range(self.slots)]
                + [(self._ts, self.nz, 6)])

    def y_blocks(self) -> list[tuple[int, int, int]]:
        """The rows' per-step blocks, as :meth:`x_blocks`."""
        n = self.n
        return ([(0, self.r_term, NX), (self.r_term, self.r_poly, 6),
                 (self.r_poly, self.r_att, self.limits.polygon_sides),
                 (self.r_att, self.r_alt, 3), (self.r_alt, self.r_vz, 1),
                 (self.r_vz, self.r_inp, 1), (self.r_inp, self.r_sep, NU)]
                + [(self.r_sep + s * n, self.r_sep + (s + 1) * n, 1)
                   for s in range(self.slots)]
                + [(self.r_slack + s * n, self.r_slack + (s + 1) * n, 1)
                   for s in range(self.slots)])

    def shifted_solution(self, steps: int) -> tuple[Array, Array] | None:
        """The last solution and its multipliers, ``steps`` on in time (the frame not
        moved), or None before the first."""
        if self._x is None or self._y is None or not 0 < steps < self.n:
            return None
        return (shifted(self._x, self.x_blocks(), steps),
                shifted(self._y, self.y_blocks(), steps))

    # ------------------------------------------------------------------ set-up per solve
    def set_state(self, s0: Array, shift_steps: int = 0) -> None:
        """The first dynamics row block: ``s(1) - B u(0) = A s(0) + C``; the rest ``= C``.

        ``shift_steps``: the time since the last solve, in steps. The warm start is then
        the last solution and its multipliers moved on by that much, as a receding
        horizon's next problem is the last one moved on (the horizon's end repeats the
        last step): from the unshifted solution, OSQP would start that far off its plan.

        The problem is posed about ``s0``'s position (the model is the same wherever it
        starts): OSQP's relative tolerance then scales with the distances the vehicle
        covers, not with how far it is from the mission's origin. Set the state first:
        the terminal, reference and separation rows are given in the mission's frame."""
        s0 = np.asarray(s0, dtype=float).copy()
        origin = s0[POS].copy()
        shift = origin - self.origin
        self.origin = origin
        s0[POS] = 0.0
        rhs = np.tile(self.model.C, self.n)
        rhs[:NX] += self.model.A @ s0
        self.l[:NX * self.n] = rhs
        self.u[:NX * self.n] = rhs
        if self.floor > -INF:
            self._apply_floor()
        moved = self.shifted_solution(shift_steps)
        if moved is not None:
            self._x, self._y = moved
        if self._x is not None and (moved is not None or np.any(shift != 0.0)):
            # the last solution, moved into the new frame, is the warm start
            x = self._x.copy()
            xs = x[:self._su].reshape(self.n, NX)
            xs[:, POS] -= shift
            if moved is not None:
                self.solver.warm_start(x=x, y=self._y)
            else:
                self.solver.warm_start(x=x)
            self._x = x

    def set_terminal(self, k_term: int, target_pos: Array, target_vel: Array) -> None:
        """Steps ``k_term``.. (1-based, clamped to 1..N) at the target, flying on at its
        velocity; earlier steps free."""
        n, dt = self.n, self.model.dt_s
        k0 = min(max(int(k_term), 1), n)
        lo = self.l[self.r_term:self.r_poly].reshape(n, 6)
        hi = self.u[self.r_term:self.r_poly].reshape(n, 6)
        lo[:] = -INF
        hi[:] = INF
        p = np.asarray(target_pos, dtype=float) - self.origin
        v = np.asarray(target_vel, dtype=float)
        for k in range(k0, n + 1):
            val = np.concatenate([p + v * (k - k0) * dt, v])
            lo[k - 1] = hi[k - 1] = val

    def set_separation(self, own_plan: Array, others: list[SepRow]) -> int:
        """Half-planes against each of ``others``: their positions (N, 3), the distance to
        keep and, optionally, the planes' normals (N, 3; by default the direction from
        the other to ``own_plan``, the linearisation point, N x 3). At most ``slots`` of
        them (the nearest first). Returns the number of rows switched on."""
        n = self.n
        vals = self._vals
        base = self._sep_nnz_start
        lo = self.l[self.r_sep:self.m_sep].reshape(self.slots, n)
        lo[:] = -INF
        self.u[self.r_sep:self.m_sep] = INF
        on = 0
        for slot, row in enumerate(others[:self.slots]):
            q, dist = row[0], row[1]
            nrm = separation_normals(own_plan, row)
            i0 = base + 3 * n * slot
            vals[i0:i0 + 3 * n] = nrm.reshape(-1)
            lo[slot] = dist + np.einsum("ij,ij->i", nrm, q - self.origin)
            # steps whose position the start alone decides carry no row (a miss there
            # would only be slack the plan cannot remove)
            lo[slot, :self.separation_from_step - 1] = -INF
            on += n
        self.Acsc.data = vals[self._perm]
        return on

    def set_reference(self, pos: Array, vel: Array) -> None:
        """The tracking stage cost's reference: ``wp |pos(k) - pos_ref(k)|^2 + wv
        |vel(k) - vel_ref(k)|^2`` over the steps, (N, 3) each (a no-op with zero weights)."""
        wp, wv = self.tracking
        if wp == 0.0 and wv == 0.0:
            return
        qs = self.q[:self._su].reshape(self.n, NX)
        qs[:, POS] = -2.0 * wp * (np.asarray(pos, dtype=float) - self.origin)
        qs[:, VEL] = -2.0 * wv * np.asarray(vel, dtype=float)

    def set_floor(self, floor_z: float) -> None:
        """Every step at ``floor_z`` (m, up) or above; a start below it may stay as low
        as it is (a vehicle still climbing to it). Set after :meth:`set_state`."""
        self.floor = float(floor_z)
        self._apply_floor()

    def _apply_floor(self) -> None:
        lo = min(self.floor, float(self.origin[2]))  # the origin is the start position
        self.l[self.r_alt:self.r_vz] = lo - self.origin[2]

    def solve(self, k_term: int) -> QpResult:
        w0 = time.perf_counter()
        if self.tracking != (0.0, 0.0):
            self.solver.update(q=self.q, l=self.l, u=self.u, Ax=self.Acsc.data)
        else:
            self.solver.update(l=self.l, u=self.u, Ax=self.Acsc.data)
        res = self.solver.solve(raise_error=False)  # a failure is ours to handle: the fallback
        info = res.info
        status = str(info.status)
        # solved, solved inaccurate; or stopped at the iteration cap with the rows met to
        # accept_residual (a plan that keeps its constraints, if not quite optimal)
        # (by its name: OSQP 0.6 numbers the cap -2, OSQP 1.x numbers it 7)
        ok = info.status_val in (1, 2) or (status == "maximum iterations reached"
                                           and float(info.prim_res) <= self.accept_residual)
        x = np.asarray(res.x, dtype=float) if ok else np.full(self.nz, np.nan)
        states = x[:self._su].reshape(self.n, NX)
        inputs = x[self._su:self._su + NU * self.n].reshape(self.n, NU)
        slack = x[self._su + NU * self.n:self._ts]
        miss = x[self._ts:]
        k = min(max(int(k_term), 1), self.n)
        du = inputs[:k] - self.u_ref
        cost = float(np.einsum("kj,j,kj->", du, self.weights, du)) if ok \
            else math.nan
        if ok:
            self._x = x.copy()
            self._y = np.asarray(res.y, dtype=float).copy()
            states = states.copy()
            states[:, POS] += self.origin
        return QpResult(status, ok, states, inputs, cost, int(info.iter),
                        float(info.solve_time), time.perf_counter() - w0,
                        float(slack.max()) if ok and slack.size else 0.0,
                        float(np.abs(miss).max()) if ok and miss.size else 0.0)
