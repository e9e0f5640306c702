"""One vehicle's receding-horizon QP in its condensed form: the states eliminated.

The problem is :class:`~offboard.planning.dmpc.qp.VehicleQP`'s (read its docstring for
the cost and the rows), posed in the same frame (about the start's position), with the
states written as the prediction of equation 8, ``S = E s(0) + F U + G = c + F U``. The
decision vector is then ``z = [U; t; slacks]``: the 4N inputs, a miss ``t`` per priced
terminal row that is on (none with hard terminal rows), and one slack per separation
row switched on. Each row on the states becomes a dense row on ``U``: ``a' S`` in
``[l, u]`` is ``a' F U`` in ``[l - a' c, u - a' c]``. The cost on the states (the
regularisation and the tracking) becomes ``1/2 U' F' W F U + (F' (W c + w))' U``, ``W``
diagonal.

Why: a vehicle against six neighbours over seed 000's 40 steps is, in the sparse form,
880 variables and about 2,000 rows, for OSQP's ADMM to iterate on; condensed it is 160
inputs plus the slacks, a problem a dense active-set solver (DAQP) solves exactly in
a few tens of active-set steps, with no iteration cap to tune and no tolerance to trade
against iterations.

What the elimination changes, and why it is the same problem:

* **A priced terminal row's miss** ``t`` is a variable, as in the sparse form: priced
  ``terminal_weight t^2``, on the equality row ``F U + t = target - c``.
* **Hard terminal rows** (equation 11 as the seed states them) are equality rows on
  ``U``. From the terminal step on, a position row is the last step's position and
  velocity rows, ``x(k+1) = x(k) + dt v(k)``, so only the first step's position rows
  are kept; of the rest, an independent subset (chosen once per terminal step: the rows
  do not depend on the state) goes to the solver, and every row is checked on the
  solution. An active-set solver cannot start from dependent equality rows.
* **Rows that the start alone decides** (the first step's horizontal velocity, the
  positions of the first steps: a zero row of ``F``) are checked against the start,
  not given to the solver: broken by more than ``eps`` they make the problem infeasible
  (the sparse QP's verdict), met they bind nothing. Rows with no finite bound (an unset
  floor, unused slots) are left out, and so are the slacks of separation rows not on
  (the sparse form's are zero: priced and bounded below by zero, on no row).

``solver = "daqp"`` (dense, active set; its start is the last solve's binding rows,
moved on in time by ``set_state``'s ``shift_steps``) or ``"osqp"`` (the same dense rows
given to OSQP as a sparse matrix with every slot's rows, for comparison).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import NDArray

from offboard.planning.dmpc.model import ATT, NU, NX, POS, VEL, LinearModel, prediction_matrices
from offboard.planning.dmpc.qp import INF, QpLimits, QpResult, SepRow, separation_normals

__all__ = ["CondensedVehicleQP", "SOLVERS"]

Array = NDArray[np.float64]
Index = NDArray[Any]  # integer indices
SOLVERS = ("daqp", "osqp")
DAQP_INF = 1e30  # DAQP's infinity
# DAQP's exit flags (https://darnstrom.github.io/daqp/parameters)
DAQP_STATUS = {1: "solved", 2: "solved (soft)", -1: "primal infeasible", -2: "cycling",
               -3: "unbounded", -4: "maximum iterations reached", -5: "nonconvex",
               -6: "initial working set overdetermined"}


# the hard terminal rows' independent subset, by (model, N, K): the same for every
# vehicle of a fleet, and one QR factorisation each
_TERMINAL_ROWS: dict[tuple[Any, int], Index] = {}


def _independent(rows: Array, idx: Index) -> Index:
    """The entries of ``idx`` whose ``rows`` are linearly independent: all of them when
    their Gram matrix factorises (seed 000's model: every non-zero terminal row past
    the implied positions is), else a subset by QR with column pivoting."""
    if idx.size == 0:
        return idx
    scale = np.linalg.norm(rows, axis=1)
    unit = rows / scale[:, None]
    try:
        L = np.linalg.cholesky(unit @ unit.T)
        if float(np.min(np.abs(np.diag(L)))) > 1e-6:
            return idx
    except np.linalg.LinAlgError:
        pass
    rdiag, piv = scipy.linalg.qr(unit.T, mode="r", pivoting=True)
    d = np.abs(np.diag(rdiag))
    rank = int(np.sum(d > 1e-9 * max(float(d[0]), 1.0)))
    return np.sort(idx[piv[:rank]])


def _code(keys: Array) -> Array:
    """One integer per (kind, index, step) row key."""
    return (keys[:, 0] * 100000 + keys[:, 1]) * 1000 + keys[:, 2]


def _daqp_solve() -> Any:
    try:
        import daqp
    except ImportError:
        raise ImportError("the condensed QP on DAQP needs the daqp package: pip install daqp"
                          ) from None
    return daqp.solve


class CondensedVehicleQP:
    """:class:`~offboard.planning.dmpc.qp.VehicleQP`'s problem over ``n`` steps of
    ``model``, its states eliminated; the same methods and arguments, and ``solver``."""

    def __init__(self, model: LinearModel, n: int, limits: QpLimits,
                 input_weights: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                 regularisation: float = 1e-6, max_neighbours: int = 8,
                 max_obstacles: int = 0, eps: float = 1e-6, max_iter: int = 10000,
                 polish: bool = True, slack_weight: float = 1e4,
                 terminal_weight: float = 1e4, accept_residual: float = 0.0,
                 tracking_weights: tuple[float, float] = (0.0, 0.0),
                 energy_about_hover: bool = False, separation_from_step: int = 1,
                 solver: str = "daqp") -> None:
        if solver not in SOLVERS:
            raise ValueError(f"CondensedVehicleQP solver must be one of {SOLVERS}, got "
                             f"{solver!r}")
        self.model, self.n, self.limits, self.solver_name = model, n, limits, solver
        self.eps, self.max_iter, self.accept_residual = eps, max_iter, accept_residual
        self.separation_from_step = max(1, int(separation_from_step))
        self.tracking = (float(tracking_weights[0]), float(tracking_weights[1]))
        self.weights = np.asarray(input_weights, dtype=float)
        self.max_neighbours, self.max_obstacles = max_neighbours, max_obstacles
        self.slots = max_neighbours + max_obstacles
        self.reg, self.slack_weight = regularisation, slack_weight
        self.hard_terminal = math.isinf(terminal_weight)
        self.terminal_weight = terminal_weight
        self.nu = NU * n
        E, F, G = prediction_matrices(model, n)
        self.E, self.F, self.G = E, F, G
        self.Fpos = F.reshape(n, NX, self.nu)[:, POS, :]  # (N, 3, 4N)
        # the state rows with bounds (equations 12-13, the floor, the vertical speed), as
        # rows on the stacked states S (12N)
        m = limits.polygon_sides
        ang = 2.0 * math.pi * np.arange(1, m + 1) / m
        sel: list[tuple[int, int, float]] = []
        lo: list[float] = []
        hi: list[float] = []
        r = 0
        self.r_poly = r
        for k in range(n):
            for a in ang:
                sel += [(r, NX * k + int(VEL[0]), math.cos(a)),
                        (r, NX * k + int(VEL[1]), math.sin(a))]
                lo.append(-INF)
                hi.append(limits.v_max_m_s)
                r += 1
        for k in range(n):
            for i, amax in zip(ATT.tolist(), limits.attitude_max_rad):
                sel.append((r, NX * k + i, 1.0))
                lo.append(-amax)
                hi.append(amax)
                r += 1
        self.r_alt = r
        for k in range(n):
            sel.append((r, NX * k + int(POS[2]), 1.0))
            lo.append(-INF)
            hi.append(INF)
            r += 1
        for k in range(n):
            sel.append((r, NX * k + int(VEL[2]), 1.0))
            lo.append(limits.vz_range_m_s[0])
            hi.append(limits.vz_range_m_s[1])
            r += 1
        # each state row's kind within its step and its step (the warm start's keys)
        self.row_step = np.concatenate([np.repeat(np.arange(n), m), np.repeat(np.arange(n), 3),
                                        np.arange(n), np.arange(n)])
        self.row_sub = np.concatenate([np.tile(np.arange(m), n), m + np.tile(np.arange(3), n),
                                       np.full(n, m + 3), np.full(n, m + 4)])
        rr, cc, vv = zip(*sel)
        self.S_rows = sp.csr_matrix((vv, (rr, cc)), shape=(r, NX * n))
        self.A_rows = np.asarray(self.S_rows @ F)  # (rows, 4N), fixed
        self.rows_free = ~np.any(self.A_rows != 0.0, axis=1)  # decided by the start alone
        self.l_rows, self.u_rows = np.array(lo), np.array(hi)
        self.floor = -INF
        lim = limits
        self.u_lo = np.tile([lim.uz_range_m_s2[0], *(-np.asarray(lim.rate_accel_max_rad_s2))], n)
        self.u_hi = np.tile([lim.uz_range_m_s2[1], *lim.rate_accel_max_rad_s2], n)
        # the cost on the states: its diagonal W (before the terminal rows), its linear w
        self.w_state = np.full(NX * n, 2.0 * regularisation)
        wp, wv = self.tracking
        for k in range(n):
            self.w_state[NX * k + POS] += 2.0 * wp
            self.w_state[NX * k + VEL] += 2.0 * wv
        self.q_state = np.zeros(NX * n)
        self.u_ref = np.array([model.g if energy_about_hover else 0.0, 0.0, 0.0, 0.0])
        self.h_inputs = 2.0 * regularisation + 2.0 * np.tile(self.weights, n)
        self.q_inputs = np.tile(-2.0 * self.weights * self.u_ref, n)
        self.H0 = F.T @ (self.w_state[:, None] * F) + np.diag(self.h_inputs)
        # the terminal rows: position and velocity of each step, a target or free
        self.term_idx = (NX * np.arange(n)[:, None] + np.concatenate([POS, VEL])[None]).reshape(-1)
        self.term_val = np.full(6 * n, np.nan)  # in the frame; NaN: free
        self.k_term = n + 1
        self._term_cache: dict[int, Index] = {}
        self._model_key = (model.A.tobytes(), model.B.tobytes(), n, self.hard_terminal)
        # the separation rows: per slot, normals (N, 3) and lower bounds (N,) in the frame
        self.sep_nrm = np.zeros((self.slots, n, 3))
        self.sep_lo = np.full((self.slots, n), -INF)
        self.origin = np.zeros(3)
        self.s0 = np.zeros(NX)
        self._U: Array | None = None  # the last solution's inputs
        # DAQP: the last solve's rows held at a bound (their keys, sorted) and flags
        self._active: tuple[Array, NDArray[np.int32]] = (np.zeros(0, dtype=np.int64),
                                                          np.zeros(0, dtype=np.int32))
        self._shift = self._guess_shift = 0
        if solver == "osqp":
            self._setup_osqp(eps, max_iter, polish)

    # ------------------------------------------------------------------ set-up per solve
    def set_state(self, s0: Array, shift_steps: int = 0) -> None:
        """As :meth:`VehicleQP.set_state`: the problem about ``s0``'s position, and the
        next solve's start the last one's ``shift_steps`` on in time."""
        s0 = np.asarray(s0, dtype=float).copy()
        self.origin = s0[POS].copy()
        s0[POS] = 0.0
        self.s0 = s0
        self._shift = int(shift_steps) if 0 < int(shift_steps) < self.n else 0
        self._guess_shift = self._shift

    def set_terminal(self, k_term: int, target_pos: Array, target_vel: Array) -> None:
        """As :meth:`VehicleQP.set_terminal`."""
        n, dt = self.n, self.model.dt_s
        k0 = min(max(int(k_term), 1), n)
        val = self.term_val.reshape(n, 6)
        val[:] = np.nan
        p = np.asarray(target_pos, dtype=float) - self.origin
        v = np.asarray(target_vel, dtype=float)
        for k in range(k0, n + 1):
            val[k - 1] = np.concatenate([p + v * (k - k0) * dt, v])
        self.k_term = k0

    def set_separation(self, own_plan: Array, others: list[SepRow]) -> int:
        """As :meth:`VehicleQP.set_separation`."""
        n = self.n
        self.sep_lo[:] = -INF
        on = 0
        for slot, row in enumerate(others[:self.slots]):
            q, dist = row[0], row[1]
            nrm = separation_normals(own_plan, row)
            self.sep_nrm[slot] = nrm
            self.sep_lo[slot] = dist + np.einsum("ij,ij->i", nrm, q - self.origin)
            self.sep_lo[slot, :self.separation_from_step - 1] = -INF
            on += n
        return on

    def set_reference(self, pos: Array, vel: Array) -> None:
        """As :meth:`VehicleQP.set_reference`."""
        wp, wv = self.tracking
        if wp == 0.0 and wv == 0.0:
            return
        qs = self.q_state.reshape(self.n, NX)
        qs[:, POS] = -2.0 * wp * (np.asarray(pos, dtype=float) - self.origin)
        qs[:, VEL] = -2.0 * wv * np.asarray(vel, dtype=float)

    def set_floor(self, floor_z: float) -> None:
        """As :meth:`VehicleQP.set_floor` (set after :meth:`set_state`)."""
        self.floor = float(floor_z)

    # ------------------------------------------------------------------ the problem
    def _terminal(self, k0: int) -> Index:
        """The terminal rows the problem keeps from step ``k0`` on, as indices into the
        6N terminal rows: every row on, priced; hard, an independent subset."""
        got = self._term_cache.get(k0)
        if got is not None:
            return got
        key = (self._model_key, k0)
        got = _TERMINAL_ROWS.get(key)
        if got is not None:
            self._term_cache[k0] = got
            return got
        on = np.zeros((self.n, 6), dtype=bool)
        on[k0 - 1:] = True
        if self.hard_terminal:
            on[k0:, :3] = False  # implied by the step before's position and velocity
        idx = np.flatnonzero(on.reshape(-1))
        if self.hard_terminal:
            Ft = self.F[self.term_idx[idx]]
            idx = idx[np.any(Ft != 0.0, axis=1)]  # a zero row is checked, not solved
            idx = _independent(self.F[self.term_idx[idx]], idx)
        self._term_cache[k0] = _TERMINAL_ROWS[key] = idx
        return idx

    def _assemble(self) -> dict[str, Any]:
        """The dense problem of this solve on ``[U; misses; slacks]``: the inputs' cost
        ``H``, ``f``; the state rows with a finite bound; the terminal rows (equalities:
        ``F U = target - c``, and ``+ t`` with a miss ``t`` each when priced); the
        separation rows switched on (``+ slack``)."""
        n = self.n
        c = self.E @ self.s0 + self.G  # the states with no input, in the frame
        lo, hi = self.l_rows.copy(), self.u_rows.copy()
        if self.floor > -INF:
            lo[self.r_alt:self.r_alt + n] = min(self.floor, float(self.origin[2])) \
                - self.origin[2]
        cr = self.S_rows @ c
        lo, hi = lo - cr, hi - cr
        finite = np.isfinite(lo) | np.isfinite(hi)
        free = self.rows_free & finite
        broken = float(np.max(np.concatenate([[0.0], lo[free], -hi[free]])))
        rows = np.flatnonzero(finite & ~self.rows_free)
        if self.k_term <= n:
            eq = self._terminal(self.k_term)
        else:
            eq = np.zeros(0, dtype=np.int64)
        beq = self.term_val[eq] - c[self.term_idx[eq]]
        f = self.q_inputs + self.F.T @ (self.w_state * c + self.q_state)
        on = np.isfinite(self.sep_lo)
        slot, step = np.nonzero(on)
        nrm = self.sep_nrm[slot, step]
        A_sep = np.einsum("rc,rcu->ru", nrm, self.Fpos[step])
        l_sep = self.sep_lo[slot, step] - np.einsum(
            "rc,rc->r", nrm, c.reshape(n, NX)[step][:, POS])
        return {"c": c, "f": f, "rows": rows, "lo": lo[rows], "hi": hi[rows],
                "broken": broken, "eq": eq, "beq": beq,
                "sep": (slot, step), "A_sep": A_sep, "l_sep": l_sep}

    # ------------------------------------------------------------------ the solve
    def solve(self, k_term: int) -> QpResult:
        w0 = time.perf_counter()
        p = self._assemble()
        if p["broken"] > self.eps:
            return self._result("primal infeasible", None, p, k_term, 0, 0.0, w0)
        if self.solver_name == "daqp":
            U, slack, status, ok, iters, own = self._solve_daqp(p)
        else:
            U, slack, status, ok, iters, own = self._solve_osqp(p)
        if ok and self.hard_terminal and self.k_term <= self.n:
            # every terminal row, the dependent and the zero ones too
            on = np.flatnonzero(~np.isnan(self.term_val))
            s = p["c"] + self.F @ U
            miss = float(np.abs(s[self.term_idx[on]] - self.term_val[on]).max())
            if miss > 10.0 * max(self.eps, 1e-6):
                status, ok = "primal infeasible", False
        return self._result(status, (U, slack) if ok else None, p, k_term, iters, own, w0)

    def _result(self, status: str, sol: tuple[Array, Array] | None,
                p: dict[str, Any], k_term: int, iters: int, own_s: float,
                w0: float) -> QpResult:
        n = self.n
        if sol is None:
            return QpResult(status, False, np.full((n, NX), np.nan), np.full((n, NU), np.nan),
                            math.nan, iters, own_s, time.perf_counter() - w0)
        U, slack = sol
        self._U = U.copy()
        states = (p["c"] + self.F @ U).reshape(n, NX)
        inputs = U.reshape(n, NU).copy()
        k = min(max(int(k_term), 1), n)
        du = inputs[:k] - self.u_ref
        cost = float(np.einsum("kj,j,kj->", du, self.weights, du))
        miss = 0.0
        if not self.hard_terminal:
            on = np.flatnonzero(~np.isnan(self.term_val))
            if on.size:
                miss = float(np.abs(self.term_val[on]
                                    - states.reshape(-1)[self.term_idx[on]]).max())
        states[:, POS] += self.origin
        return QpResult(status, True, states, inputs, cost, iters, own_s,
                        time.perf_counter() - w0, float(slack.max()) if slack.size else 0.0,
                        miss)

    def _solve_daqp(self, p: dict[str, Any]) -> tuple[Array, Array, str, bool, int, float]:
        """Two exact reductions before the whole problem goes to DAQP:

        * the state rows are generated: solved with the rows binding at the last
          solution (moved on) and those the last inputs, moved on, break; then every
          row is checked, and the broken ones are added, until none is. A relaxation's
          optimum that keeps every row is the whole problem's.
        * the separation rows are first hard, with no slacks: if that is feasible and
          no row's multiplier exceeds ``slack_weight``, it meets the slack problem's
          optimality conditions with every slack zero, so it is its optimum (the
          penalty is exact). Otherwise the problem is solved again with its slacks."""
        # the last solve's binding rows and inputs are moved on in time by set_state's
        # shift_steps for this solve's first DAQP call; its later calls start from the
        # call before (already in this solve's time), and so does the next solve until
        # set_state moves time on again
        shift, self._shift = self._shift, 0
        gshift, self._guess_shift = self._guess_shift, 0
        rows_all = p["rows"]
        A_all = self.A_rows[rows_all]
        keys_all = self._row_keys(p, rows_all, 0, True)
        start = self._warm_sense(keys_all, shift)
        nu = self.nu
        pick = start[nu + p["sep"][0].size:nu + p["sep"][0].size + rows_all.size] != 0
        guess = self._guess(gshift)
        if guess is not None:
            v = A_all @ guess
            pick |= (v < p["lo"] - 1e-6) | (v > p["hi"] + 1e-6)
        iters, own = 0, 0.0
        status = "unsolved"
        for slacks in (False, True):
            for _round in range(20):
                sub = np.flatnonzero(pick)
                got = self._daqp_once(p, sub, slacks, shift)
                shift = 0  # the next call starts from this one's binding rows
                iters += got[4]
                own += got[5]
                U, slack, status, ok, lam_sep = got[0], got[1], got[2], got[3], got[6]
                if not ok:
                    break
                v = A_all @ U
                broken = ~pick & ((v < p["lo"] - 1e-6) | (v > p["hi"] + 1e-6))
                if not broken.any():
                    break
                pick |= broken
            else:
                status, ok = "maximum iterations reached", False
            if ok and not slacks and lam_sep.size and float(lam_sep.max()) > self.slack_weight:
                continue  # a row worth more than its slack's price: solve with the slacks
            if ok or slacks or status != "primal infeasible":
                break
        if not ok:
            return np.zeros(nu), np.zeros(0), status, False, iters, own
        return U, slack, status, True, iters, own

    def _guess(self, k: int) -> Array | None:
        """The last solution's inputs moved on by ``k`` steps (the last repeated)."""
        if self._U is None:
            return None
        u = self._U.reshape(self.n, NU)
        return np.vstack([u[k:], np.repeat(u[-1:], k, axis=0)]).reshape(-1)

    def _daqp_once(self, p: dict[str, Any], sub: Index, slacks: bool, shift: int = 0
                   ) -> tuple[Array, Array, str, bool, int, float, Array]:
        """DAQP on the state rows ``sub`` (indices into ``p["rows"]``), with or without
        the separation rows' slacks, started from the last call's binding rows moved on
        by ``shift`` steps; also the separation rows' multipliers (>= 0)."""
        solve = _daqp_solve()
        nu = self.nu
        slot, step = p["sep"]
        nsep = slot.size
        ns = nsep if slacks else 0
        ne = p["eq"].size
        nt = 0 if self.hard_terminal else ne  # a miss per priced terminal row
        nz = nu + nt + ns
        H = np.zeros((nz, nz))
        H[:nu, :nu] = self.H0
        dg = np.arange(nu, nz)
        H[dg, dg] = np.concatenate([np.full(nt, 2.0 * self.terminal_weight),
                                    np.full(ns, 2.0 * self.reg)])
        f = np.concatenate([p["f"], np.zeros(nt), np.full(ns, self.slack_weight)])
        rows = p["rows"][sub]
        nr = rows.size
        A = np.zeros((nr + ne + nsep, nz))
        A[:nr, :nu] = self.A_rows[rows]
        A[nr:nr + ne, :nu] = self.F[self.term_idx[p["eq"]]]
        A[nr + np.arange(nt), nu + np.arange(nt)] = 1.0
        A[nr + ne:, :nu] = p["A_sep"]
        A[nr + ne + np.arange(ns), nu + nt + np.arange(ns)] = 1.0
        lower = np.concatenate([self.u_lo, np.full(nt, -DAQP_INF), np.zeros(ns), p["lo"][sub],
                                p["beq"], p["l_sep"]])
        upper = np.concatenate([self.u_hi, np.full(nt, DAQP_INF), np.full(ns, DAQP_INF),
                                p["hi"][sub], p["beq"], np.full(nsep, DAQP_INF)])
        lower = np.maximum(lower, -DAQP_INF)
        upper = np.minimum(upper, DAQP_INF)
        eq0 = nz + nr
        keys = self._row_keys(p, rows, nt, slacks)
        sense = self._warm_sense(keys, shift)
        sense[eq0:eq0 + ne] = 5  # equality
        x, _fval, flag, info = solve(H, f, A, upper, lower, sense, iter_limit=self.max_iter)
        if flag < 0 and (np.any(sense[:eq0] != 0) or np.any(sense[eq0 + ne:] != 0)):
            sense[:eq0] = 0  # a bad start: once more from none
            sense[eq0 + ne:] = 0
            x, _fval, flag, info = solve(H, f, A, upper, lower, sense,
                                         iter_limit=self.max_iter)
        status = DAQP_STATUS.get(int(flag), f"daqp exit {flag}")
        ok = int(flag) in (1, 2)
        own = float(info["solve_time"]) + float(info["setup_time"])
        it = int(info["iterations"])
        if not ok:
            return np.zeros(nu), np.zeros(0), status, False, it, own, np.zeros(0)
        lam = np.asarray(info["lam"], dtype=float)
        self._remember(keys, lam)
        x = np.asarray(x, dtype=float)
        slack = np.maximum(x[nu + nt:], 0.0) if slacks else np.zeros(nsep)
        return x[:nu], slack, status, True, it, own, -lam[eq0 + ne:]

    def _row_keys(self, p: dict[str, Any], rows: Index, nt: int, slacks: bool) -> Index:
        """Each of DAQP's bounds and rows, in its order, as (kind, index, step): kind 0
        an input, 1 a miss, 2 a slack (index: its slot), 3 a state row (of ``rows``), 4
        a terminal row, 5 a separation row (its slot); index within its step, step
        0-based. The warm start moves them on in time by their step."""
        slot, step = p["sep"]
        iu = np.arange(self.nu)
        eq = p["eq"]
        it = eq[:nt]
        ss = slot if slacks else slot[:0]

        def key(kind: int, index: Index, at: Index) -> Index:
            return np.column_stack([np.full(index.size, kind), index, at])

        return np.vstack([key(0, iu % NU, iu // NU), key(1, it % 6, it // 6),
                          key(2, ss, step[:ss.size]),
                          key(3, self.row_sub[rows], self.row_step[rows]),
                          key(4, eq % 6, eq // 6), key(5, slot, step)]).astype(np.int64)

    def _warm_sense(self, keys: Array, shift: int) -> NDArray[np.int32]:
        """DAQP's start: each row the last call held at a bound, moved on by ``shift``
        steps (1: active; 2 more: at its lower bound)."""
        out = np.zeros(keys.shape[0], dtype=np.int32)
        codes, flags = self._active
        if codes.size == 0 or keys.size == 0:
            return out
        k = keys.copy()
        k[:, 2] = np.minimum(k[:, 2] + shift, self.n - 1)  # step k was the last's k + shift
        code = _code(k)
        at = np.minimum(np.searchsorted(codes, code), codes.size - 1)
        hit = codes[at] == code
        out[hit] = flags[at[hit]]
        return out

    def _remember(self, keys: Array, lam: Array) -> None:
        bind = lam != 0.0
        code = _code(keys[bind])
        order = np.argsort(code)
        # DAQP's multiplier is negative at a lower bound
        flags = np.where(lam[bind] < 0.0, 3, 1).astype(np.int32)
        self._active = (code[order], flags[order])

    # ------------------------------------------------------------------ OSQP
    def _setup_osqp(self, eps: float, max_iter: int, polish: bool) -> None:
        """The dense problem as OSQP's, its structure fixed: ``[U; misses (6N, when
        priced); slacks (every slot's)]``; the inputs' bounds, the state rows that are
        not the start's alone, the 6N terminal rows, every slot's separation rows and
        the slacks' bounds (each row off by its bounds when unused)."""
        import osqp

        n, nu = self.n, self.nu
        nt = 0 if self.hard_terminal else 6 * n
        ns = self.slots * n
        nz = nu + nt + ns
        self._o_rows = np.flatnonzero(~self.rows_free)
        nr = self._o_rows.size
        A = np.zeros((nu + nr + 6 * n + 2 * ns, nz))
        A[:nu, :nu] = np.eye(nu)
        A[nu:nu + nr, :nu] = self.A_rows[self._o_rows]
        r = nu + nr
        A[r:r + 6 * n, :nu] = self.F[self.term_idx]
        A[r + np.arange(nt), nu + np.arange(nt)] = 1.0
        r += 6 * n
        pattern = np.any(self.Fpos != 0.0, axis=1).astype(float)  # (N, 4N)
        A[r:r + ns, :nu] = np.tile(pattern, (self.slots, 1))
        A[r + np.arange(ns), nu + nt + np.arange(ns)] = 1.0
        A[r + ns + np.arange(ns), nu + nt + np.arange(ns)] = 1.0
        self._o_dense, self._o_sep = A, r
        Acsc = sp.csc_matrix(A)
        self._o_A = Acsc
        self._o_Acols = np.repeat(np.arange(nz), np.diff(Acsc.indptr))
        H = np.zeros((nz, nz))
        H[:nu, :nu] = self.H0
        dg = np.arange(nu, nz)
        H[dg, dg] = np.concatenate([np.full(nt, 2.0 * self.terminal_weight),
                                    np.full(ns, 2.0 * self.reg)])
        P = sp.triu(sp.csc_matrix(H), format="csc")
        self._o_nz, self._o_nt = nz, nt
        self.osqp = osqp.OSQP()
        self.osqp.setup(P=P, q=np.zeros(nz), A=Acsc, l=np.full(A.shape[0], -INF),
                        u=np.full(A.shape[0], INF), verbose=False, eps_abs=eps, eps_rel=eps,
                        max_iter=max_iter, polishing=polish, warm_starting=True)

    def _solve_osqp(self, p: dict[str, Any]) -> tuple[Array, Array, str, bool, int, float]:
        n, nu, nt = self.n, self.nu, self._o_nt
        ns = self.slots * n
        A = self._o_dense
        m = A.shape[0]
        q = np.concatenate([p["f"], np.zeros(nt), np.full(ns, self.slack_weight)])
        lo, hi = np.full(m, -INF), np.full(m, INF)
        lo[:nu], hi[:nu] = self.u_lo, self.u_hi
        at = nu + np.searchsorted(self._o_rows, p["rows"])
        lo[at], hi[at] = p["lo"], p["hi"]
        r = nu + self._o_rows.size
        lo[r + p["eq"]] = hi[r + p["eq"]] = p["beq"]
        r = self._o_sep
        slot, step = p["sep"]
        A[r:r + ns, :nu] = 0.0
        A[r + slot * n + step, :nu] = p["A_sep"]
        lo[r + slot * n + step] = p["l_sep"]
        lo[r + ns:] = 0.0
        self.osqp.update(q=q, l=lo, u=hi, Ax=A[self._o_A.indices, self._o_Acols])
        res = self.osqp.solve(raise_error=False)
        info = res.info
        status = str(info.status)
        ok = info.status_val in (1, 2) or (status == "maximum iterations reached"
                                           and float(info.prim_res) <= self.accept_residual)
        x = np.asarray(res.x, dtype=float)
        U = x[:nu] if ok else np.zeros(nu)
        slack = x[nu + nt + slot * n + step] if ok else np.zeros(0)
        return U, slack, status, ok, int(info.iter), float(info.solve_time)
