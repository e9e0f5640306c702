"""hp-adaptive mesh refinement (seed 003): solve, estimate each segment's error, refine.

**The error** of segment k (degree N) is the dynamics residual between the collocation
points, integrated from the segment's start. At the N + 1 LGR points ``r_j`` of the
segment and its end, the state polynomial ``X`` is compared with the state the dynamics
give from the segment's first point under the input polynomial ``U``::

    X_hat(q_i) = X(-1) + alpha h_k/2 sum_j A_ij f(X(r_j), U(r_j))     (A: the exact
                                                                        integration matrix)
    e_k = max_i,s |X_hat_s(q_i) - X_s(q_i)| / (1 + max_t |X_s(t)|)

a relative error, normalised as GPOPS-II and MAPTOR normalise theirs, so that one
tolerance means the same to all three. The quadrature is exact for the degree-N
interpolant of ``f``; it sees both a state polynomial too low in degree for its segment
and the residual of a discontinuous input inside one.

**The refinement** of a segment with ``e_k > tol``, choosing by the solution's curvature
``kappa = |x''| / (1 + x'^2)^(3/2)`` (of the states, scaled as the error is, in the
horizon's normalised time): where the largest curvature in the segment is more than
``curvature_ratio`` times its mean (a corner, a switch, an arc entering a bound) the
segment is split (h) into ``B = clip(ceil(log_Nmin(e_k / tol)) + 1, 2, max_split)``
equal parts of the lowest degree; where the solution is smooth its degree is raised (p)
to ``N + ceil(log_N(e_k / tol))`` (at least N + 1), and split instead when that would pass
``max_degree``. Segments within the tolerance keep their shape. Each new mesh starts from
the last solution's polynomials. The loop ends when every segment is within the
tolerance, or after ``max_iterations``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.planning.trajopt.collocation import (
    Method,
    integration_matrix,
    interpolation_matrix,
    lgr_points,
    scheme,
)
from offboard.planning.trajopt.mesh import Mesh
from offboard.planning.trajopt.problem import Problem
from offboard.planning.trajopt.transcription import (
    IpoptIteration,
    IpoptSettings,
    Solution,
    solve_on_mesh,
)

__all__ = ["RefineSettings", "SegmentError", "MeshIteration", "AdaptiveResult",
           "segment_errors", "refine", "solve_adaptive"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RefineSettings:
    tolerance: float = 1e-6
    max_iterations: int = 10
    min_degree: int = 3
    max_degree: int = 10
    max_split: int = 6
    curvature_ratio: float = 2.0
    max_points: int = 2000  # a mesh may not grow past this many collocation points
    saturate_inputs: bool = True  # the error under the inputs held within their bounds
    # a segment whose state polynomial passes a bound by more than this share of it, between
    # the collocation points, is split too (None: not looked at)
    bound_tolerance: float | None = 0.005
    # a refined segment aims at target * tolerance, so that the small shifts of the next
    # solution (a switch that moves) leave it within the tolerance
    target: float = 0.2


@dataclass(frozen=True)
class SegmentError:
    error: float  # relative, as in the module docstring
    worst_state: int
    curvature_ratio: float
    bound_share: float = -math.inf  # the state polynomials past a bound, as a share of it


@dataclass(frozen=True)
class MeshIteration:
    """What one mesh iteration did (for the progress display and the plan's meta)."""

    index: int
    mesh: Mesh
    max_error: float
    tf_s: float
    objective: float
    ipopt_iterations: int
    ipopt_status: str
    solve_s: float
    split: int = 0  # segments split (h) for the next mesh
    raised: int = 0  # segments given a higher degree (p)
    bound_share: float = -math.inf  # the worst state polynomial past a bound


@dataclass(frozen=True)
class AdaptiveResult:
    solution: Solution
    iterations: tuple[MeshIteration, ...]
    converged: bool
    wall_s: float


def _scale(sol: Solution) -> Array:
    """(nx,) 1 / (1 + max_t |x_s|) over the nodes."""
    return 1.0 / (1.0 + np.max(np.abs(sol.X), axis=1))


def _curvature_ratio(sol: Solution, k: int, gamma: Array, states: NDArray[np.int64]
                     ) -> float:
    """Largest over ``states`` of max / mean curvature in segment k, each state's graph
    drawn over the segment's own s in [-1, 1] and its own range there (a state that does
    not move, by 1e-9 of its scale, or moves on a straight line, is left out)."""
    a, b = sol.mesh.breaks[k], sol.mesh.breaks[k + 1]
    n = sol.mesh.degrees[k]
    s = np.linspace(-1.0, 1.0, 8 * n + 17)
    x = sol.state_at_tau(a + 0.5 * (b - a) * (s + 1.0))[states]
    span = x.max(axis=1) - x.min(axis=1)
    moving = span * gamma[states] > 1e-9
    if not moving.any():
        return 1.0
    y = (x[moving] - x[moving].min(axis=1, keepdims=True)) / span[moving, None]
    ds = s[1] - s[0]
    d1 = np.gradient(y, ds, axis=1)
    d2 = np.gradient(d1, ds, axis=1)
    kappa = np.abs(d2) / (1.0 + d1 * d1) ** 1.5
    curved = kappa.max(axis=1) > 1e-3  # a straight line has no shape to judge
    if not curved.any():
        return 1.0
    ratio = kappa[curved].max(axis=1) / kappa[curved].mean(axis=1)
    return float(ratio.max())


def segment_errors(sol: Solution, curvature_of: float | None = None,
                   saturate: bool = True) -> list[SegmentError]:
    """Each segment's relative error and bound overshoot (module docstring); the curvature
    ratio is computed for segments whose error passes ``curvature_of`` (all when None).
    With ``saturate`` the input polynomials are held within their bounds, as the plan
    flies them. Segments of one degree are evaluated together: their points sit at the
    same local coordinates."""
    pr, lay, mesh = sol.problem, sol.layout, sol.mesh
    gamma = _scale(sol)
    alpha = sol.tf_s / 2.0
    degrees = np.asarray(mesh.degrees)
    per_state = np.zeros((mesh.n_segments, pr.nx))
    bound_share = np.full(mesh.n_segments, -np.inf)
    bounded = np.isfinite(pr.x_lb) & np.isfinite(pr.x_ub)
    size = np.where(bounded, np.maximum(np.abs(pr.x_lb), np.abs(pr.x_ub)), 1.0)
    for n in np.unique(degrees):
        ks = np.nonzero(degrees == n)[0]
        sc = scheme(sol.method, int(n))
        local_sup = (sc.support if sol.method == "radau"
                     else np.concatenate([sc.support, [1.0]]))
        r, _ = lgr_points(int(n) + 1)
        q = np.concatenate([r[1:], [1.0]])
        A = integration_matrix(r, q)  # (n + 1, n + 1)
        Mr = interpolation_matrix(local_sup, r)  # (n + 1, n_sup)
        Mq = interpolation_matrix(local_sup, q)
        Cr = interpolation_matrix(sc.colloc, r)  # (n + 1, n)
        sup = np.stack([lay.support[k] for k in ks])  # (m, n_sup)
        cols = np.stack([np.nonzero(lay.col_segment == k)[0] for k in ks])  # (m, n)
        Xs = sol.X[:, sup]  # (nx, m, n_sup)
        Xr = np.einsum("xmj,rj->xmr", Xs, Mr)
        Xq = np.einsum("xmj,qj->xmq", Xs, Mq)
        Xq[:, :, -1] = sol.X[:, lay.seg_end[ks]]
        Ur = np.einsum("umj,rj->umr", sol.U[:, cols], Cr)
        if saturate:
            Ur = np.clip(Ur, pr.u_lb[:, None, None], pr.u_ub[:, None, None])
        m = len(ks)
        F = np.asarray(pr.dynamics.map(m * len(r))(Xr.reshape(pr.nx, -1),
                                                    Ur.reshape(pr.nu, -1)), dtype=float)
        F = F.reshape(pr.nx, m, len(r))
        half = 0.5 * np.diff(np.asarray(mesh.breaks))[ks]  # (m,)
        x_start = sol.X[:, lay.seg_start[ks]]  # (nx, m)
        x_hat = x_start[:, :, None] + alpha * half[None, :, None] * np.einsum(
            "xmr,qr->xmq", F, A)
        err = np.abs(x_hat - Xq) * gamma[:, None, None]
        per_state[ks] = err.max(axis=2).T
        # the state polynomials against their bounds between the points
        fine = np.linspace(-1.0, 1.0, 4 * int(n) + 5)
        Xf = np.einsum("xmj,fj->xmf", Xs, interpolation_matrix(local_sup, fine))
        over = np.maximum(Xf - pr.x_ub[:, None, None], pr.x_lb[:, None, None] - Xf)
        over = np.where(bounded[:, None, None], over / size[:, None, None], -np.inf)
        bound_share[ks] = over.max(axis=(0, 2))
    per_state = np.where(np.isfinite(per_state), per_state, np.inf)
    out = []
    for k in range(mesh.n_segments):
        e = float(per_state[k].max())
        ratio = 1.0
        if curvature_of is None or e > curvature_of:
            ratio = _curvature_ratio(sol, k, gamma, np.arange(pr.nx))
        out.append(SegmentError(e, int(np.argmax(per_state[k])), ratio,
                                float(bound_share[k])))
    return out


def refine(mesh: Mesh, errors: list[SegmentError], s: RefineSettings
           ) -> tuple[Mesh, int, int]:
    """The next mesh, and how many segments were split (h) and raised (p)."""
    breaks = [mesh.breaks[0]]
    degrees: list[int] = []
    split = raised = 0
    for k, (n, se) in enumerate(zip(mesh.degrees, errors)):
        a, b = mesh.breaks[k], mesh.breaks[k + 1]
        e = se.error
        past = s.bound_tolerance is not None and se.bound_share > s.bound_tolerance
        if e <= s.tolerance and not past:
            breaks.append(b)
            degrees.append(n)
            continue
        ratio = e / (s.tolerance * s.target) if math.isfinite(e) else 1e12
        if past:  # a kink against a bound: only a shorter segment brings it in
            assert s.bound_tolerance is not None
            ratio = max(ratio, se.bound_share / (s.bound_tolerance * s.target))
        p_new = n + max(1, math.ceil(math.log(ratio) / math.log(max(n, 2))))
        if not past and se.curvature_ratio <= s.curvature_ratio and p_new <= s.max_degree:
            breaks.append(b)
            degrees.append(p_new)
            raised += 1
            continue
        parts = math.ceil(math.log(ratio) / math.log(max(s.min_degree, 2))) + 1
        parts = min(max(parts, 2), s.max_split)
        for j in range(1, parts + 1):
            breaks.append(a + (b - a) * j / parts)
            degrees.append(s.min_degree)
        split += 1
    breaks[-1] = 1.0
    return Mesh(tuple(breaks), tuple(degrees)), split, raised


def solve_adaptive(problem_for: Problem | Callable[[Solution | None], Problem], mesh: Mesh,
                   method: Method, settings: RefineSettings | None = None,
                   ipopt: IpoptSettings | None = None,
                   on_iteration: Callable[[IpoptIteration], None] | None = None,
                   on_mesh: Callable[[MeshIteration], None] | None = None,
                   on_start: Callable[[int, Mesh], None] | None = None) -> AdaptiveResult:
    """Solve and refine until every segment is within tolerance.

    ``problem_for`` is the problem, or ``problem_for(previous)`` gives the problem to solve
    next: the *same object* while nothing changes, or a new one with more constraints (the
    lazily added separation pairs), which is solved again on the same mesh. The loop
    converges only when it gets the same object back, so a callable that builds an equal
    problem afresh on each call re-solves until ``max_iterations``; pass the problem itself
    when it never changes. ``on_start`` (iteration, mesh), ``on_iteration`` (each IPOPT
    iteration) and ``on_mesh`` (each finished mesh) report progress.
    """
    next_problem: Callable[[Solution | None], Problem]
    if isinstance(problem_for, Problem):
        fixed = problem_for
        next_problem = lambda _previous: fixed  # noqa: E731
    else:
        next_problem = problem_for
    s = settings or RefineSettings()
    t0 = time.perf_counter()
    previous: Solution | None = None
    history: list[MeshIteration] = []
    converged = False
    k = 0
    while True:
        problem = next_problem(previous)
        if on_start is not None:
            on_start(k, mesh)
        sol = solve_on_mesh(problem, mesh, method, previous, ipopt, on_iteration)
        errors = segment_errors(sol, s.tolerance, s.saturate_inputs)
        e_max = max(se.error for se in errors)
        b_max = max(se.bound_share for se in errors)
        last = k + 1 >= s.max_iterations
        within = e_max <= s.tolerance and (s.bound_tolerance is None
                                           or b_max <= s.bound_tolerance)
        nxt, split, raised = (mesh, 0, 0) if within or last else refine(mesh, errors, s)
        if nxt.n_points > s.max_points and not within:
            last = True
            split = raised = 0
        it = MeshIteration(k, mesh, e_max, sol.tf_s, sol.objective, sol.iterations,
                           sol.status, sol.solve_s, split, raised, b_max)
        history.append(it)
        if on_mesh is not None:
            on_mesh(it)
        previous = sol
        if within and sol.success:
            again = next_problem(sol)
            if again is problem:
                converged = True
                break
            # more constraints are needed (a pair came near): the same mesh again
            k += 1
            if k >= s.max_iterations:
                break
            continue
        if last:
            break
        mesh = nxt
        k += 1
    return AdaptiveResult(previous, tuple(history), converged, time.perf_counter() - t0)
