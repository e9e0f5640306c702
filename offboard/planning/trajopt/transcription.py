"""A :class:`~offboard.planning.trajopt.problem.Problem` on a mesh, as one NLP for IPOPT.

The NLP's variables are the scaled states at every node, the scaled inputs at every
collocation point and, for a free final time, ``t_f``. Its constraints, with
``alpha = t_f / 2`` (d t / d tau) and ``h_k / 2`` the segment's half width::

    sum_i D_ki X_i - alpha h_k/2 f(X_k, U_k) = 0        at every collocation point
    X_end - X_start - alpha h_k/2 sum_k w_k f(X_k, U_k) = 0   per segment (gauss only)
    g_lb <= g(X_k, U_k) <= g_ub                           at every collocation point

and the cost is ``mayer_tf t_f + alpha sum_k w_k L(X_k, U_k)`` (the segments' quadratures).
State bounds hold at every node, the boundary conditions at the first and last node.
Everything is CasADi: ``f``, ``g`` and ``L`` are mapped over the points, so IPOPT gets
exact sparse first and second derivatives.

A :class:`Solution` holds the NLP's answer and evaluates the collocation polynomials
anywhere: the state through each segment's support points, the input through its
collocation points.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from offboard.planning.trajopt.collocation import Method, interpolation_matrix
from offboard.planning.trajopt.mesh import Layout, Mesh
from offboard.planning.trajopt.problem import Problem

__all__ = ["IpoptSettings", "IpoptIteration", "Solution", "Transcription", "solve_on_mesh"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class IpoptSettings:
    """The IPOPT options every solve uses (``extra`` adds or overrides any)."""

    tol: float = 1e-8
    constr_viol_tol: float = 1e-8
    max_iter: int = 3000
    mu_strategy: str = "adaptive"
    linear_solver: str = "mumps"
    extra: dict[str, Any] = field(default_factory=dict)

    def options(self) -> dict[str, Any]:
        o: dict[str, Any] = {"tol": self.tol, "constr_viol_tol": self.constr_viol_tol,
                             "max_iter": self.max_iter, "mu_strategy": self.mu_strategy,
                             "linear_solver": self.linear_solver, "print_level": 0,
                             "sb": "yes"}
        o.update(self.extra)
        return o


@dataclass(frozen=True)
class IpoptIteration:
    """One IPOPT iteration as the progress display sees it."""

    iteration: int
    objective: float
    infeasibility: float  # largest constraint violation, in the NLP's scaled units


class _IterationCallback(ca.Callback):
    """IPOPT's iteration callback: the objective and the largest violation of each iterate."""

    def __init__(self, nx: int, ng: int, g_lb: Array, g_ub: Array,
                 report: Callable[[IpoptIteration], None]) -> None:
        ca.Callback.__init__(self)
        self.nx_, self.ng_ = nx, ng
        self.g_lb, self.g_ub = g_lb, g_ub
        self.report = report
        self.count = 0
        self.construct("ipopt_iteration", {})

    def get_n_in(self) -> int:
        return int(ca.nlpsol_n_out())

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return str(ca.nlpsol_out(i))

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx_)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng_)
        return ca.Sparsity(0, 0)

    def eval(self, arg: Sequence[ca.DM]) -> list[Any]:
        g = np.asarray(arg[2], dtype=float).ravel()
        viol = np.maximum(self.g_lb - g, g - self.g_ub)
        inf = float(viol.max()) if viol.size else 0.0
        self.report(IpoptIteration(self.count, float(arg[1]), max(inf, 0.0)))
        self.count += 1
        return [0]


@dataclass
class Solution:
    """The NLP's answer on one mesh: ``X`` (nx, n_nodes) states at the nodes (unscaled),
    ``U`` (nu, n_col) inputs at the collocation points, the final time and the solver's
    figures."""

    problem: Problem
    mesh: Mesh
    method: Method
    tf_s: float
    X: Array
    U: Array
    objective: float
    success: bool
    status: str
    iterations: int
    solve_s: float

    @property
    def layout(self) -> Layout:
        return self.mesh.layout(self.method)

    def tau_of(self, t_s: Array) -> Array:
        return 2.0 * np.asarray(t_s, dtype=float) / self.tf_s - 1.0

    def _segments(self, tau: Array) -> NDArray[np.int64]:
        b = np.asarray(self.mesh.breaks)
        return np.clip(np.searchsorted(b, tau, side="right") - 1, 0, self.mesh.n_segments - 1)

    def state_at_tau(self, tau: Array) -> Array:
        """(nx, K) the state polynomials at global ``tau`` (K,)."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        lay = self.layout
        out = np.empty((self.X.shape[0], len(tau)))
        seg = self._segments(tau)
        for k in np.unique(seg):
            idx = np.nonzero(seg == k)[0]
            sup = lay.support[k]
            out[:, idx] = self.X[:, sup] @ interpolation_matrix(lay.node_tau[sup], tau[idx]).T
        return out

    def control_at_tau(self, tau: Array, saturate: bool = False) -> Array:
        """(nu, K) the input polynomials (through each segment's collocation points) at
        ``tau``; with ``saturate``, held within the input bounds."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        lay = self.layout
        out = np.empty((self.U.shape[0], len(tau)))
        seg = self._segments(tau)
        for k in np.unique(seg):
            idx = np.nonzero(seg == k)[0]
            cols = np.nonzero(lay.col_segment == k)[0]
            out[:, idx] = self.U[:, cols] @ interpolation_matrix(
                lay.node_tau[lay.col[cols]], tau[idx]).T
        if saturate:
            out = np.clip(out, self.problem.u_lb[:, None], self.problem.u_ub[:, None])
        return out

    def state(self, t_s: Array) -> Array:
        return self.state_at_tau(self.tau_of(t_s))

    def control(self, t_s: Array, saturate: bool = True) -> Array:
        return self.control_at_tau(self.tau_of(t_s), saturate)


class Transcription:
    """The NLP of ``problem`` on ``mesh`` with ``method``, built once (solve it with
    different first iterates by calling :meth:`solve` again)."""

    def __init__(self, problem: Problem, mesh: Mesh, method: Method,
                 ipopt: IpoptSettings | None = None) -> None:
        self.problem, self.mesh, self.method = problem, mesh, method
        self.lay = lay = mesh.layout(method)
        pr = problem
        nx, nu, nn, nc = pr.nx, pr.nu, lay.n_nodes, lay.n_col
        assert pr.x_scale is not None and pr.u_scale is not None
        self.xs, self.us = pr.x_scale, pr.u_scale
        self.n_xvar = nx * nn
        self.n_uvar = nu * nc
        nw = self.n_xvar + self.n_uvar + (1 if pr.free_tf else 0)
        w = ca.MX.sym("w", nw)
        self.tf_scale = max(pr.tf_guess_s, 1e-9)
        # one collocation point's nonlinear terms, in the NLP's scaled units, mapped over
        # all points: CasADi differentiates the small function and maps its derivatives
        point = self._point_function()
        Xs = ca.reshape(w[:self.n_xvar], nx, nn)  # node by node
        idx = (lay.col[:, None] * nx + np.arange(nx)[None, :]).ravel()
        Xc = ca.reshape(w[idx.tolist()], nx, nc)
        Uc = ca.reshape(w[self.n_xvar:self.n_xvar + self.n_uvar], nu, nc)
        if pr.free_tf:
            tf = w[-1] * self.tf_scale
        else:
            assert pr.tf_fixed_s is not None
            tf = ca.MX(pr.tf_fixed_s)
        Fd, G, Lc = point.map(nc)(Xc, Uc, tf, ca.DM(lay.col_half).T,
                                  ca.DM(lay.col_weight).T)
        Dt = ca.DM(lay.D.T.tocsc())  # (nn, nc) sparse
        # collocation: D X - (t_f / 2)(h / 2) f = 0, divided by the state scale
        cons = [ca.vec(ca.mtimes(Xs, Dt) - Fd)]
        lb = [np.zeros(nx * nc)]
        ub = [np.zeros(nx * nc)]
        if method == "gauss":  # X_end - X_start - (t_f / 2)(h / 2) sum_k w_k f_k = 0
            ends = np.zeros((nn, mesh.n_segments))
            ends[lay.seg_end, np.arange(mesh.n_segments)] = 1.0
            ends[lay.seg_start, np.arange(mesh.n_segments)] = -1.0
            wq = np.zeros((nc, mesh.n_segments))
            wq[np.arange(nc), lay.col_segment] = lay.col_weight / lay.col_half
            cons.append(ca.vec(ca.mtimes(Xs, ca.DM(sp.csc_matrix(ends)))
                               - ca.mtimes(Fd, ca.DM(sp.csc_matrix(wq)))))
            lb.append(np.zeros(nx * mesh.n_segments))
            ub.append(np.zeros(nx * mesh.n_segments))
        if pr.ng > 0:
            cons.append(ca.vec(G))
            lb.append(np.tile(pr.path_lb, nc))
            ub.append(np.tile(pr.path_ub, nc))
        J = pr.mayer_tf * tf
        if pr.lagrange is not None:
            J = J + ca.sum2(Lc)
        self.g_lb = np.concatenate(lb)
        self.g_ub = np.concatenate(ub)
        self.nw, self.ng = nw, len(self.g_lb)
        self.nlp = {"x": w, "f": J / pr.cost_scale, "g": ca.vertcat(*cons)}
        self.ipopt = ipopt or IpoptSettings()
        self.w_lb, self.w_ub = self._bounds()
        self._solvers: dict[bool, ca.Function] = {}

    def _point_function(self) -> ca.Function:
        """``(x, u, t_f, h/2, w h/2) -> ((t_f/2)(h/2) f / x_scale, g, (t_f/2) w (h/2) L)``
        at one collocation point, ``x`` and ``u`` in the NLP's scaled units."""
        pr = self.problem
        assert pr.x_scale is not None and pr.u_scale is not None
        x = ca.SX.sym("x", pr.nx)
        u = ca.SX.sym("u", pr.nu)
        tf, half, wh = ca.SX.sym("tf"), ca.SX.sym("half"), ca.SX.sym("wh")
        X = x * ca.DM(pr.x_scale)
        U = u * ca.DM(pr.u_scale)
        f = tf / 2.0 * half * pr.dynamics(X, U) / ca.DM(pr.x_scale)
        g = pr.path(X, U) if pr.path is not None and pr.ng > 0 else ca.SX(0, 1)
        L = tf / 2.0 * wh * pr.lagrange(X, U) if pr.lagrange is not None else ca.SX(0)
        return ca.Function("collocation_point", [x, u, tf, half, wh], [f, g, L])

    def _bounds(self) -> tuple[Array, Array]:
        pr, lay = self.problem, self.lay
        nn = lay.n_nodes
        xl = np.tile(pr.x_lb, (nn, 1))
        xu = np.tile(pr.x_ub, (nn, 1))
        xl[0] = np.maximum(xl[0], pr.x0_lb)
        xu[0] = np.minimum(xu[0], pr.x0_ub)
        xl[-1] = np.maximum(xl[-1], pr.xf_lb)
        xu[-1] = np.minimum(xu[-1], pr.xf_ub)
        ul = np.tile(pr.u_lb, (lay.n_col, 1))
        uu = np.tile(pr.u_ub, (lay.n_col, 1))
        lo = [(xl / self.xs).ravel(), (ul / self.us).ravel()]
        hi = [(xu / self.xs).ravel(), (uu / self.us).ravel()]
        if pr.free_tf:
            lo.append(np.array([pr.tf_lb_s / self.tf_scale]))
            hi.append(np.array([pr.tf_ub_s / self.tf_scale]))
        return np.concatenate(lo), np.concatenate(hi)

    def _solver(self, callback: ca.Callback | None) -> ca.Function:
        key = callback is not None
        if key or key not in self._solvers:
            opts: dict[str, Any] = {"ipopt": self.ipopt.options(), "print_time": False}
            if callback is not None:
                opts["iteration_callback"] = callback
            s = ca.nlpsol("trajopt", "ipopt", self.nlp, opts)
            if not key:
                self._solvers[key] = s
            return s
        return self._solvers[key]

    def initial_point(self, X: Array, U: Array, tf_s: float) -> Array:
        """The NLP's vector from states (nx, n_nodes), inputs (nu, n_col) and t_f."""
        parts = [(X / self.xs[:, None]).T.ravel(), (U / self.us[:, None]).T.ravel()]
        if self.problem.free_tf:
            parts.append(np.array([tf_s / self.tf_scale]))
        w0 = np.concatenate(parts)
        return np.clip(w0, self.w_lb, self.w_ub)

    def solve(self, X0: Array, U0: Array, tf0_s: float,
              on_iteration: Callable[[IpoptIteration], None] | None = None) -> Solution:
        callback = (None if on_iteration is None else
                    _IterationCallback(self.nw, self.ng, self.g_lb, self.g_ub, on_iteration))
        solver = self._solver(callback)
        w0 = self.initial_point(X0, U0, tf0_s)
        t0 = time.perf_counter()
        res = solver(x0=w0, lbx=self.w_lb, ubx=self.w_ub, lbg=self.g_lb, ubg=self.g_ub)
        solve_s = time.perf_counter() - t0
        stats = solver.stats()
        w = np.asarray(res["x"], dtype=float).ravel()
        pr, lay = self.problem, self.lay
        X = w[:self.n_xvar].reshape(lay.n_nodes, pr.nx).T * self.xs[:, None]
        U = w[self.n_xvar:self.n_xvar + self.n_uvar].reshape(lay.n_col, pr.nu).T * self.us[:, None]
        tf = float(w[-1] * self.tf_scale) if pr.free_tf else float(pr.tf_fixed_s or 0.0)
        return Solution(pr, self.mesh, self.method, tf, X, U,
                        float(res["f"]) * pr.cost_scale, bool(stats.get("success", False)),
                        str(stats.get("return_status", "")), int(stats.get("iter_count", 0)),
                        solve_s)


def solve_on_mesh(problem: Problem, mesh: Mesh, method: Method,
                  previous: Solution | None = None, ipopt: IpoptSettings | None = None,
                  on_iteration: Callable[[IpoptIteration], None] | None = None) -> Solution:
    """Solve ``problem`` on ``mesh``, starting from ``previous`` (interpolated onto the new
    points) or from the problem's guess (also when ``previous`` solved a problem of other
    dimensions: the guess then carries it over)."""
    tr = Transcription(problem, mesh, method, ipopt)
    lay = tr.lay
    if previous is not None and previous.problem.nx == problem.nx and \
            previous.problem.nu == problem.nu:
        tf0 = previous.tf_s if problem.tf_fixed_s is None else problem.tf_fixed_s
        X0 = previous.state_at_tau(lay.node_tau)
        U0 = previous.control_at_tau(lay.node_tau[lay.col])
    else:
        tf0 = problem.tf_fixed_s if problem.tf_fixed_s is not None else problem.tf_guess_s
        t_nodes = (lay.node_tau + 1.0) / 2.0 * tf0
        X0, _ = problem.guess(t_nodes)
        _, U0 = problem.guess(t_nodes[lay.col])
    if not math.isfinite(tf0) or tf0 <= 0.0:
        raise ValueError(f"no usable final time to start from ({tf0})")
    return tr.solve(np.asarray(X0, dtype=float), np.asarray(U0, dtype=float), float(tf0),
                    on_iteration)
