"""The NLP transcriptions (offboard.planning.trajopt.transcription) against problems solved
in closed form, for both methods: Gauss (seed 001, the terminal state by quadrature) and
Radau (seed 003).

* the double-integrator minimum time, t_f* = 2, on meshes with a break at the switch,
  where piecewise polynomials of degree 2 or more hold the exact solution;
* the fixed-time minimum energy transfer of the double integrator, min int u^2 / 2 from
  rest at 0 to rest at 1 in 2 s: u = 1.5 - 1.5 t, x = 0.75 t^2 - 0.25 t^3, J = 0.75.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from offboard.planning.trajopt.adaptive import RefineSettings, segment_errors, solve_adaptive
from offboard.planning.trajopt.collocation import Method
from offboard.planning.trajopt.mesh import Mesh
from offboard.planning.trajopt.problem import Problem
from offboard.planning.trajopt.transcription import IpoptIteration, solve_on_mesh

METHODS: list[Method] = ["gauss", "radau"]


def _f() -> ca.Function:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return ca.Function("double_integrator", [x, u], [ca.vertcat(x[1], u[0])])


def _guess(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.clip(np.asarray(t) / 3.0, 0.0, 1.0)
    return np.vstack([s, np.zeros_like(s)]), np.zeros((1, len(s)))


def _rest_to_rest(**kw: object) -> Problem:
    return Problem("double_integrator", _f(), x_lb=[-10.0, -10.0], x_ub=[10.0, 10.0],
                   x0_lb=[0.0, 0.0], x0_ub=[0.0, 0.0], xf_lb=[1.0, 0.0], xf_ub=[1.0, 0.0],
                   guess=_guess, **kw)  # type: ignore[arg-type]


def _min_time() -> Problem:
    return _rest_to_rest(u_lb=[-1.0], u_ub=[1.0], tf_guess_s=3.0, tf_lb_s=0.1, tf_ub_s=10.0,
                         mayer_tf=1.0)


def _min_energy() -> Problem:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    L = ca.Function("energy", [x, u], [0.5 * u[0] ** 2])
    return _rest_to_rest(u_lb=[-5.0], u_ub=[5.0], tf_guess_s=2.0, tf_fixed_s=2.0,
                         lagrange=L)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("mesh", [Mesh.uniform(2, 4), Mesh.uniform(4, 3), Mesh.uniform(2, 2)],
                         ids=["2x4", "4x3", "2x2"])
def test_min_time_with_a_break_at_the_switch_is_exact(method: Method, mesh: Mesh) -> None:
    seen: list[IpoptIteration] = []
    sol = solve_on_mesh(_min_time(), mesh, method, on_iteration=seen.append)
    assert sol.success, sol.status
    assert sol.tf_s == pytest.approx(2.0, abs=1e-7)
    assert sol.objective == pytest.approx(sol.tf_s, abs=1e-12)
    np.testing.assert_allclose(sol.X[:, 0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(sol.X[:, -1], [1.0, 0.0], atol=1e-9)
    t = np.array([0.1, 0.5, 0.9, 1.1, 1.5, 1.9])
    np.testing.assert_allclose(sol.control(t)[0], [1, 1, 1, -1, -1, -1], atol=1e-6)
    np.testing.assert_allclose(sol.state(t)[0], np.where(t < 1, t**2 / 2, 1 - (2 - t)**2 / 2),
                               atol=1e-6)
    assert max(se.error for se in segment_errors(sol)) < 1e-7
    # the progress callback saw every IPOPT iterate, the last one feasible
    assert len(seen) == sol.iterations + 1
    assert seen[-1].infeasibility < 1e-7


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("segments", [1, 3])
def test_fixed_time_min_energy_matches_the_cubic_solution(method: Method, segments: int
                                                          ) -> None:
    sol = solve_on_mesh(_min_energy(), Mesh.uniform(segments, 3), method)
    assert sol.success, sol.status
    assert sol.tf_s == 2.0
    assert sol.objective == pytest.approx(0.75, abs=1e-9)
    t = np.linspace(0.0, 2.0, 41)
    np.testing.assert_allclose(sol.control(t)[0], 1.5 - 1.5 * t, atol=1e-7)
    X = sol.state(t)
    np.testing.assert_allclose(X[0], 0.75 * t**2 - 0.25 * t**3, atol=1e-8)
    np.testing.assert_allclose(X[1], 1.5 * t - 0.75 * t**2, atol=1e-8)


def test_gauss_hp_refinement_also_finds_t_f_2_from_a_mesh_without_the_switch() -> None:
    res = solve_adaptive(_min_time(), Mesh((-1.0, -0.45, 0.37, 1.0), (4, 4, 4)),
                         "gauss", RefineSettings(tolerance=1e-6))
    assert res.converged and len(res.iterations) > 1
    assert res.iterations[-1].max_error <= 1e-6
    assert res.solution.tf_s == pytest.approx(2.0, abs=1e-5)


@pytest.mark.xfail(strict=True, reason=(
    "a known blind spot of the dynamics-residual estimate: for x' = u the state "
    "polynomial's derivative equals the input polynomial identically, so the residual is "
    "zero however far the solution is from the optimum"))
def test_the_residual_estimate_sees_a_coarse_mesh_on_a_smooth_lqr_problem() -> None:
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    f = ca.Function("integrator", [x, u], [u])
    L = ca.Function("lqr", [x, u], [0.5 * (x[0] ** 2 + u[0] ** 2)])

    def guess(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.ones((1, len(t))), np.zeros((1, len(t)))

    pr = Problem("lqr", f, x_lb=[-10.0], x_ub=[10.0], u_lb=[-10.0], u_ub=[10.0],
                 x0_lb=[1.0], x0_ub=[1.0], xf_lb=[-np.inf], xf_ub=[np.inf], guess=guess,
                 tf_guess_s=3.0, tf_fixed_s=3.0, lagrange=L)
    # the optimum: x = cosh(3 - t) / cosh(3), J = tanh(3) / 2
    sol = solve_on_mesh(pr, Mesh.uniform(1, 3), "radau")
    t = np.linspace(0.0, 3.0, 61)
    x_err = float(np.max(np.abs(sol.state(t)[0] - np.cosh(3.0 - t) / np.cosh(3.0))))
    assert x_err > 1e-2 and abs(sol.objective - np.tanh(3.0) / 2) > 1e-3  # coarse indeed
    assert max(se.error for se in segment_errors(sol)) > 1e-4  # fails: it is ~1e-16
