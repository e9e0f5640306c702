"""The mesh and its hp-adaptive refinement (offboard.planning.trajopt.mesh, .adaptive) on
the double-integrator minimum-time problem, whose solution is known in closed form:

    minimise t_f   subject to   x' = v, v' = u, |u| <= 1,
                                (x, v)(0) = (0, 0), (x, v)(t_f) = (1, 0)

    t_f* = 2, u = +1 on [0, 1) and -1 on (1, 2], x = t^2 / 2 then 1 - (2 - t)^2 / 2.

The switch at t = 1 is a kink in v that no single polynomial captures, so the first mesh
is deliberately built without a break there: only the refinement can bring the error in.
The dynamics residual is also checked independently of the draft's own estimate, by RK4
on the (saturated) input polynomial, segment by segment from the state polynomial.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from offboard.planning.trajopt.adaptive import (
    RefineSettings,
    SegmentError,
    refine,
    segment_errors,
    solve_adaptive,
)
from offboard.planning.trajopt.collocation import Method
from offboard.planning.trajopt.mesh import Mesh
from offboard.planning.trajopt.problem import Problem
from offboard.planning.trajopt.transcription import Solution

TOLERANCE = 1e-6
# What this tolerance bought in every case below (measured): |t_f - 2| <= 2.2e-7. The
# residual measures feasibility, not optimality: at a tolerance of 1e-4 the same loop
# stops with t_f = 2.0008, so the bound asserted here is tied to 1e-6, not to 1e-4.
TF_BOUND_S = 1e-5


def _double_integrator() -> Problem:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    f = ca.Function("double_integrator", [x, u], [ca.vertcat(x[1], u[0])])

    def guess(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(np.asarray(t) / 3.0, 0.0, 1.0)  # a straight line, at rest, t_f = 3
        return np.vstack([s, np.zeros_like(s)]), np.zeros((1, len(s)))

    return Problem("double_integrator_min_time", f, x_lb=[-10.0, -10.0], x_ub=[10.0, 10.0],
                   u_lb=[-1.0], u_ub=[1.0], x0_lb=[0.0, 0.0], x0_ub=[0.0, 0.0],
                   xf_lb=[1.0, 0.0], xf_ub=[1.0, 0.0], guess=guess, tf_guess_s=3.0,
                   tf_lb_s=0.1, tf_ub_s=10.0, mayer_tf=1.0)


def _rk4_residual(sol: Solution, steps: int = 50) -> float:
    """The largest relative gap (scaled as the draft scales its error) between the state
    polynomial and RK4 on x' = v, v' = u(t) with the plan's saturated input, restarted at
    every segment's start from the state polynomial there."""
    gamma = 1.0 / (1.0 + np.max(np.abs(sol.X), axis=1))
    t_breaks = (np.asarray(sol.mesh.breaks) + 1.0) / 2.0 * sol.tf_s
    worst = 0.0
    for t_a, t_b in zip(t_breaks[:-1], t_breaks[1:]):
        h = (t_b - t_a) / steps
        t = t_a + h * np.arange(steps + 1)
        u_grid = sol.control(t[:-1] + 0.0)[0]
        u_mid = sol.control(t[:-1] + h / 2.0)[0]
        u_end = sol.control(np.minimum(t[1:], t_b - 1e-12))[0]  # the segment's own input
        xs = sol.state(t)
        x, v = xs[0, 0], xs[1, 0]
        for i in range(steps):
            # RK4 on (x, v)' = (v, u(t)); u depends on t only
            k1x, k1v = v, u_grid[i]
            k2x, k2v = v + h / 2.0 * k1v, u_mid[i]
            k3x, k3v = v + h / 2.0 * k2v, u_mid[i]
            k4x, k4v = v + h * k3v, u_end[i]
            x += h / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
            v += h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
            gap = np.abs(np.array([x, v]) - xs[:, i + 1]) * gamma
            worst = max(worst, float(gap.max()))
    return worst


# initial meshes with no break at the switch (tau = 0), of one, two and three segments
FIRST_MESHES = {
    "one_segment_degree_5": Mesh((-1.0, 1.0), (5,)),
    "two_segments_break_at_0.1": Mesh((-1.0, 0.1, 1.0), (4, 4)),
    "three_uneven_segments": Mesh((-1.0, -0.45, 0.37, 1.0), (4, 4, 4)),
}


@pytest.mark.parametrize("first", list(FIRST_MESHES), ids=list(FIRST_MESHES))
def test_lgr_hp_refinement_finds_the_bang_bang_minimum_time_of_2_s(first: str) -> None:
    problem = _double_integrator()
    mesh0 = FIRST_MESHES[first]
    settings = RefineSettings(tolerance=TOLERANCE, max_iterations=10)
    res = solve_adaptive(lambda _previous: problem, mesh0, "radau", settings)
    sol = res.solution
    its = res.iterations

    assert res.converged and sol.success
    # the refinement had something to do, and did it
    assert len(its) > 1
    assert its[0].max_error > TOLERANCE
    assert its[-1].max_error <= TOLERANCE
    assert sol.mesh != mesh0 and sol.mesh.n_points > mesh0.n_points
    assert sum(it.split + it.raised for it in its) >= 1
    # ... and the estimate is right: the residual RK4 sees is within the tolerance too
    assert max(se.error for se in segment_errors(sol)) <= TOLERANCE
    assert _rk4_residual(sol) <= TOLERANCE

    # the known optimum
    assert abs(sol.tf_s - 2.0) <= TF_BOUND_S
    assert abs(its[0].tf_s - 2.0) > 10 * TF_BOUND_S  # the first mesh could not do it
    # h refinement went to the switch: a break lies next to it (tau = 0)
    assert np.min(np.abs(np.asarray(sol.mesh.breaks))) < 0.01

    t = np.linspace(0.0, sol.tf_s, 401)
    x_ref = np.where(t < 1.0, t**2 / 2.0, 1.0 - (2.0 - t) ** 2 / 2.0)
    v_ref = np.where(t < 1.0, t, 2.0 - t)
    X = sol.state(t)
    np.testing.assert_allclose(X[0], x_ref, rtol=0, atol=1e-5)
    # v has the kink: within 1e-3 everywhere, 1e-5 away from the switch
    np.testing.assert_allclose(X[1], v_ref, rtol=0, atol=1e-3)
    away = np.abs(t - 1.0) > 0.02
    np.testing.assert_allclose(X[1][away], v_ref[away], rtol=0, atol=1e-5)
    u = sol.control(t)[0]
    np.testing.assert_allclose(u[away], np.where(t[away] < 1.0, 1.0, -1.0), rtol=0, atol=1e-5)
    assert np.all(np.abs(u) <= 1.0)


def test_the_estimate_without_saturation_misses_the_overshoot_the_plan_cannot_fly() -> None:
    """Why the inputs are held within their bounds in the estimate (RefineSettings's
    default): without, the loop stops where the flown (saturated) input leaves a residual
    above the tolerance."""
    problem = _double_integrator()
    mesh0 = FIRST_MESHES["three_uneven_segments"]
    res = solve_adaptive(lambda _previous: problem, mesh0, "radau",
                         RefineSettings(tolerance=TOLERANCE, saturate_inputs=False))
    assert res.converged
    assert max(se.error for se in segment_errors(res.solution, saturate=False)) <= TOLERANCE
    assert _rk4_residual(res.solution) > TOLERANCE


def _layout_polynomial(tau: np.ndarray) -> np.ndarray:
    return 0.3 - 0.7 * tau + 0.2 * tau**2 + 0.9 * tau**3  # degree 3


@pytest.mark.parametrize("method", ["radau", "gauss"])
def test_the_layout_differentiates_a_global_polynomial_in_each_segments_own_time(
        method: Method) -> None:
    mesh = Mesh((-1.0, -0.6, 0.1, 1.0), (3, 5, 4))
    lay = mesh.layout(method)
    extra = 0 if method == "radau" else mesh.n_segments  # gauss: each segment's start
    assert lay.n_nodes == mesh.n_points + extra + 1
    assert lay.n_col == mesh.n_points
    assert lay.node_tau[0] == -1.0 and lay.node_tau[-1] == 1.0
    assert np.all(np.diff(lay.node_tau) > 0)
    # segment k ends where segment k + 1 starts
    np.testing.assert_array_equal(lay.seg_end[:-1], lay.seg_start[1:])
    assert lay.seg_end[-1] == lay.n_nodes - 1
    X = _layout_polynomial(lay.node_tau)
    dX = 0.9 * 3 * lay.node_tau**2 + 0.4 * lay.node_tau - 0.7
    # D is in the segment's own s: dX/ds = (h / 2) dX/dtau
    np.testing.assert_allclose(lay.D @ X, lay.col_half * dX[lay.col], rtol=0, atol=1e-12)
    # the weights integrate over the whole horizon
    assert lay.col_weight.sum() == pytest.approx(2.0, abs=1e-13)


def _error(e: float, curvature: float = 1.0, bound: float = -1.0) -> SegmentError:
    return SegmentError(e, 0, curvature, bound)


def test_refine_keeps_a_segment_within_tolerance_raises_a_smooth_one_splits_a_kink() -> None:
    s = RefineSettings(tolerance=1e-6, min_degree=3, max_degree=10, curvature_ratio=2.0)
    mesh = Mesh((-1.0, -0.5, 0.5, 1.0), (4, 4, 4))
    new, split, raised = refine(mesh, [_error(1e-7), _error(1e-4, 1.2), _error(1e-4, 5.0)], s)
    assert (split, raised) == (1, 1)
    assert new.breaks[:3] == (-1.0, -0.5, 0.5) and new.degrees[0] == 4
    # p: 4 + ceil(log_4(1e-4 / (0.2 * 1e-6))) = 4 + ceil(4.48) = 9
    assert new.degrees[1] == 9
    # h: ceil(log_3(500)) + 1 = 7, at most max_split = 6 parts of the lowest degree
    assert new.degrees[2:] == (3,) * 6
    np.testing.assert_allclose(np.diff(new.breaks[2:]), 0.5 / 6, rtol=0, atol=1e-15)
    assert new.breaks[-1] == 1.0


def test_refine_splits_a_smooth_segment_whose_degree_would_pass_the_maximum() -> None:
    s = RefineSettings(tolerance=1e-6, max_degree=10)
    new, split, raised = refine(Mesh((-1.0, 1.0), (9,)), [_error(1e-2, 1.0)], s)
    assert (split, raised) == (1, 0) and new.n_segments > 1


def test_refine_splits_a_segment_past_a_state_bound_even_within_the_error_tolerance() -> None:
    s = RefineSettings(tolerance=1e-6, bound_tolerance=0.005)
    new, split, raised = refine(Mesh((-1.0, 1.0), (5,)), [_error(1e-9, 1.0, 0.02)], s)
    assert (split, raised) == (1, 0) and new.n_segments >= 2
