"""The collocation maths (offboard.planning.trajopt.collocation) against references that
share none of its code: numpy's Legendre series for the nodes, the integrals and the
derivatives, and the exactness degrees the Gauss and Radau rules are known to have."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import legendre as npleg

from offboard.planning.trajopt.collocation import (
    differentiation_matrix,
    integration_matrix,
    interpolation_matrix,
    legendre,
    lg_points,
    lgr_points,
    scheme,
)

DEGREES = list(range(1, 25))


def _series(degree: int, seed: int) -> np.ndarray:
    """Legendre coefficients of a random polynomial of exactly ``degree`` (seeded)."""
    c = np.random.default_rng(seed).normal(size=degree + 1)
    c[-1] = 1.0 + abs(c[-1])
    return c


def _integral(c: np.ndarray) -> float:
    """The exact integral over [-1, 1] of the Legendre series ``c``."""
    antider = npleg.legint(c, lbnd=-1.0)
    return float(npleg.legval(1.0, antider))


@pytest.mark.parametrize("n", DEGREES)
def test_legendre_values_and_derivatives_match_numpy_including_the_ends(n: int) -> None:
    x = np.concatenate([[-1.0], np.linspace(-0.999, 0.999, 41), [1.0]])
    p, dp = legendre(n, x)
    e = np.zeros(n + 1)
    e[-1] = 1.0
    np.testing.assert_allclose(p, npleg.legval(x, e), rtol=0, atol=1e-12)
    scale = n * (n + 1) / 2.0  # the largest |P_n'| on [-1, 1], at the ends
    np.testing.assert_allclose(dp / scale, npleg.legval(x, npleg.legder(e)) / scale,
                               rtol=0, atol=1e-10)


@pytest.mark.parametrize("n", DEGREES)
def test_lg_nodes_are_the_roots_of_p_n(n: int) -> None:
    e = np.zeros(n + 1)
    e[-1] = 1.0
    ref = np.sort(npleg.legroots(e).real)
    x, _ = lg_points(n)
    assert x.shape == (n,)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12)
    assert np.all(np.diff(x) > 0)


@pytest.mark.parametrize("n", DEGREES)
def test_lgr_nodes_are_the_roots_of_p_n_minus_1_plus_p_n_starting_at_minus_1(n: int) -> None:
    c = np.zeros(n + 1)
    c[n - 1] = c[n] = 1.0  # P_{n-1} + P_n
    ref = np.sort(npleg.legroots(c).real)
    x, _ = lgr_points(n)
    assert x.shape == (n,)
    assert x[0] == -1.0
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12)
    assert np.all(np.diff(x) > 0) and x[-1] < 1.0


@pytest.mark.parametrize("n", DEGREES)
def test_lg_weights_integrate_degree_2n_minus_1_exactly_and_not_2n(n: int) -> None:
    x, w = lg_points(n)
    for d in range(2 * n):
        c = _series(d, seed=100 * n + d)
        assert w @ npleg.legval(x, c) == pytest.approx(_integral(c), abs=1e-12 * (1 + d))
    # P_n^2 vanishes at every node, but its integral is 2 / (2n + 1)
    e = np.zeros(n + 1)
    e[-1] = 1.0
    c2 = npleg.legmul(e, e)
    assert abs(w @ npleg.legval(x, c2) - 2.0 / (2 * n + 1)) > 1e-3


@pytest.mark.parametrize("n", DEGREES)
def test_lgr_weights_integrate_degree_2n_minus_2_exactly_and_not_2n_minus_1(n: int) -> None:
    x, w = lgr_points(n)
    for d in range(2 * n - 1):
        c = _series(d, seed=100 * n + d)
        assert w @ npleg.legval(x, c) == pytest.approx(_integral(c), abs=1e-12 * (1 + d))
    # q^2 / (1 + x), q = P_{n-1} + P_n: of degree 2n - 1, zero at every node (q is), and
    # positive on (-1, 1], so with a positive integral
    q = np.zeros(n + 1)
    q[n - 1] = q[n] = 1.0
    r, rem = npleg.legdiv(q, [1.0, 1.0])
    np.testing.assert_allclose(rem, 0.0, atol=1e-12)
    c = npleg.legmul(q, r)
    assert len(c) - 1 == 2 * n - 1
    assert _integral(c) > 1e-2 and abs(w @ npleg.legval(x, c)) < 1e-11


@pytest.mark.parametrize("n", DEGREES)
def test_weights_sum_to_the_interval_length(n: int) -> None:
    assert lg_points(n)[1].sum() == pytest.approx(2.0, abs=1e-13)
    assert lgr_points(n)[1].sum() == pytest.approx(2.0, abs=1e-13)
    assert np.all(lg_points(n)[1] > 0) and np.all(lgr_points(n)[1] > 0)


@pytest.mark.parametrize("method", ["radau", "gauss"])
@pytest.mark.parametrize("n", list(range(1, 16)))
def test_scheme_d_differentiates_polynomials_of_degree_n_exactly(method: str, n: int) -> None:
    sc = scheme(method, n)  # type: ignore[arg-type]
    assert sc.support.shape == (n + 1,) and sc.D.shape == (n, n + 1)
    assert sc.colloc_index.dtype.kind == "i"
    nodes = lgr_points(n)[0] if method == "radau" else lg_points(n)[0]
    np.testing.assert_array_equal(sc.colloc, nodes)
    np.testing.assert_array_equal(sc.weights, lgr_points(n)[1] if method == "radau"
                                  else lg_points(n)[1])
    for d in range(n + 1):
        c = _series(d, seed=7 * n + d)
        got = sc.D @ npleg.legval(sc.support, c)
        want = npleg.legval(sc.colloc, npleg.legder(c))
        scale = 1.0 + np.max(np.abs(want))
        np.testing.assert_allclose(got / scale, want / scale, rtol=0, atol=1e-11)
    # one degree more is beyond the n + 1 support points: the derivative is wrong
    c = _series(n + 1, seed=999)
    got = sc.D @ npleg.legval(sc.support, c)
    want = npleg.legval(sc.colloc, npleg.legder(c))
    assert np.max(np.abs(got - want)) > 1e-6


@pytest.mark.parametrize("n", list(range(1, 16)))
def test_radau_support_ends_at_plus_1_and_gauss_starts_at_minus_1(n: int) -> None:
    r = scheme("radau", n)
    g = scheme("gauss", n)
    assert r.support[0] == -1.0 and r.support[-1] == 1.0
    np.testing.assert_array_equal(r.colloc_index, np.arange(n))
    assert g.support[0] == -1.0 and np.all(g.support[1:] < 1.0)
    np.testing.assert_array_equal(g.colloc_index, np.arange(1, n + 1))


@pytest.mark.parametrize("n", list(range(1, 16)))
def test_gauss_quadrature_gives_the_terminal_state(n: int) -> None:
    """Seed 001's X(1) = X(-1) + sum_k w_k D_k X: exact for the state polynomial (degree n),
    and X(1) = X(-1) + sum_k w_k f(tau_k) for any f = X' of degree up to 2n - 1."""
    sc = scheme("gauss", n)
    for d in range(n + 1):
        c = _series(d, seed=31 * n + d)
        X = npleg.legval(sc.support, c)
        x_end = X[0] + sc.weights @ (sc.D @ X)
        assert x_end == pytest.approx(float(npleg.legval(1.0, c)), abs=1e-11 * (1 + d))
    for d in range(2 * n + 1):  # X of degree 2n: X' of degree 2n - 1
        c = _series(d, seed=57 * n + d)
        f = npleg.legval(sc.colloc, npleg.legder(c))
        x_end = float(npleg.legval(-1.0, c)) + sc.weights @ f
        assert x_end == pytest.approx(float(npleg.legval(1.0, c)), abs=1e-11 * (1 + d))


@pytest.mark.parametrize("n", list(range(1, 16)))
def test_radau_quadrature_of_d_x_reaches_the_segment_end(n: int) -> None:
    sc = scheme("radau", n)
    for d in range(n + 1):
        c = _series(d, seed=13 * n + d)
        X = npleg.legval(sc.support, c)
        assert X[0] + sc.weights @ (sc.D @ X) == pytest.approx(X[-1], abs=1e-11 * (1 + d))


def test_differentiation_matrix_on_arbitrary_nodes_matches_the_analytic_derivative() -> None:
    nodes = np.array([0.0, 0.3, 1.1, 1.7, 2.5, 4.0])  # not on [-1, 1], not symmetric
    D = differentiation_matrix(nodes)
    poly = np.polynomial.Polynomial([0.5, -1.0, 2.0, 0.25, -0.5, 0.1])  # degree 5
    np.testing.assert_allclose(D @ poly(nodes), poly.deriv()(nodes), rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(D.sum(axis=1), 0.0, atol=1e-12)  # constants have D = 0


def test_interpolation_reproduces_polynomials_and_is_the_identity_at_the_nodes() -> None:
    nodes = np.concatenate([lgr_points(7)[0], [1.0]])
    at = np.linspace(-1.0, 1.0, 33)
    M = interpolation_matrix(nodes, at)
    c = _series(7, seed=3)
    np.testing.assert_allclose(M @ npleg.legval(nodes, c), npleg.legval(at, c),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(interpolation_matrix(nodes, nodes), np.eye(len(nodes)),
                               atol=0)


@pytest.mark.parametrize("n", [1, 2, 5, 9])
def test_integration_matrix_integrates_the_interpolant_from_minus_1(n: int) -> None:
    nodes = lgr_points(n + 1)[0]  # n + 1 points: the interpolant has degree n
    upper = np.concatenate([nodes[1:], [1.0]])
    A = integration_matrix(nodes, upper)
    c = _series(n, seed=11 * n)
    antider = npleg.legint(c, lbnd=-1.0)
    np.testing.assert_allclose(A @ npleg.legval(nodes, c), npleg.legval(upper, antider),
                               rtol=0, atol=1e-12)


def test_rules_reject_zero_points_and_schemes_unknown_methods() -> None:
    with pytest.raises(ValueError):
        lg_points(0)
    with pytest.raises(ValueError):
        lgr_points(0)
    with pytest.raises(ValueError):
        scheme("chebyshev", 4)  # type: ignore[arg-type]
