"""Legendre-Gauss (LG) and Legendre-Gauss-Radau (LGR) points, weights and matrices.

Pure numpy, on the reference interval tau in [-1, 1]. The nodes are the eigenvalues of
the Jacobi matrix of the orthogonal polynomials (Golub-Welsch), polished by Newton steps
on the defining polynomial:

* LG, N points: the roots of P_N; weights w_k = 2 / ((1 - tau_k^2) P_N'(tau_k)^2).
* LGR, N points: -1 and the roots of (P_{N-1} + P_N) / (1 + tau), the Gauss points of
  the weight (1 + tau) (Jacobi alpha = 0, beta = 1); weights w_0 = 2 / N^2,
  w_k = (1 - tau_k) / (N^2 P_{N-1}(tau_k)^2).

Both quadratures integrate polynomials of degree 2N - 1 (LG) and 2N - 2 (LGR) exactly.

A :class:`Scheme` gives, for one segment, the support points of the state polynomial, the
collocation points, the differentiation matrix ``D`` (collocation rows, support columns:
``dX/dtau(tau_k) = sum_i D_ki X_i``) and the quadrature weights:

* LGR: support = the N LGR points and +1 (N + 1 points), collocated at the LGR points;
  a segment's last support point is the next segment's first.
* LG (seed 001): support = -1 and the N LG points, collocated at the LG points; the state
  at +1 is not collocated but follows from Gauss quadrature,
  ``X(1) = X(-1) + (h / 2) sum_k w_k f(X_k, U_k)``.

The Lagrange polynomials are evaluated in barycentric form (stable for the degrees used).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Method",
    "legendre",
    "lg_points",
    "lgr_points",
    "barycentric_weights",
    "interpolation_matrix",
    "differentiation_matrix",
    "integration_matrix",
    "Scheme",
    "scheme",
]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
Method = Literal["gauss", "radau"]


def legendre(n: int, x: Array) -> tuple[Array, Array]:
    """(P_n(x), P_n'(x)) by the three-term recurrence (k+1) P_{k+1} = (2k+1) x P_k - k P_{k-1}."""
    x = np.asarray(x, dtype=float)
    p_prev, p = np.ones_like(x), x.copy()
    if n == 0:
        return p_prev, np.zeros_like(x)
    for k in range(1, n):
        p_prev, p = p, ((2 * k + 1) * x * p - k * p_prev) / (k + 1)
    # P_n' = n (x P_n - P_{n-1}) / (x^2 - 1), away from +-1; at +-1, (+-1)^(n-1) n (n+1) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        dp = n * (x * p - p_prev) / (x * x - 1.0)
    ends = np.isclose(np.abs(x), 1.0, rtol=0.0, atol=1e-14)
    dp = np.where(ends, np.sign(x) ** (n - 1) * n * (n + 1) / 2.0, dp)
    return p, dp


def _golub_welsch(diag: Array, off: Array) -> Array:
    return np.sort(np.linalg.eigvalsh(np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)))


@lru_cache(maxsize=None)
def lg_points(n: int) -> tuple[Array, Array]:
    """(nodes, weights) of the n-point Legendre-Gauss rule on [-1, 1]."""
    if n < 1:
        raise ValueError("an LG rule needs at least 1 point")
    k = np.arange(1, n, dtype=float)
    x = _golub_welsch(np.zeros(n), k / np.sqrt(4.0 * k * k - 1.0))
    for _ in range(2):  # Newton on P_n
        p, dp = legendre(n, x)
        x = x - p / dp
    _, dp = legendre(n, x)
    w = 2.0 / ((1.0 - x * x) * dp * dp)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


@lru_cache(maxsize=None)
def lgr_points(n: int) -> tuple[Array, Array]:
    """(nodes, weights) of the n-point Legendre-Gauss-Radau rule on [-1, 1), node 0 = -1."""
    if n < 1:
        raise ValueError("an LGR rule needs at least 1 point")
    if n == 1:
        x = np.array([-1.0])
        w = np.array([2.0])
    else:
        m = n - 1  # interior points: Gauss points of Jacobi(0, 1)
        k = np.arange(m, dtype=float)
        diag = 1.0 / ((2.0 * k + 1.0) * (2.0 * k + 3.0))
        kk = np.arange(1, m, dtype=float)
        off = np.sqrt(kk * (kk + 1.0)) / (2.0 * kk + 1.0)
        inner = _golub_welsch(diag, off)
        for _ in range(2):  # Newton on q = P_{n-1} + P_n
            p0, d0 = legendre(n - 1, inner)
            p1, d1 = legendre(n, inner)
            inner = inner - (p0 + p1) / (d0 + d1)
        x = np.concatenate([[-1.0], inner])
        p0, _ = legendre(n - 1, x)
        w = (1.0 - x) / (n * n * p0 * p0)
        w[0] = 2.0 / (n * n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def barycentric_weights(nodes: Array) -> Array:
    """b_j = 1 / prod_{k != j} (s_j - s_k), scaled to a largest magnitude of 1."""
    s = np.asarray(nodes, dtype=float)
    diff = s[:, None] - s[None, :]
    np.fill_diagonal(diff, 1.0)
    b = 1.0 / np.prod(diff * 2.0 / max(1e-300, float(np.ptp(s)) or 1.0), axis=1)
    return b / np.max(np.abs(b))


def interpolation_matrix(nodes: Array, at: Array) -> Array:
    """(len(at), len(nodes)) values of each node's Lagrange polynomial at ``at``."""
    s = np.asarray(nodes, dtype=float)
    t = np.atleast_1d(np.asarray(at, dtype=float))
    b = barycentric_weights(s)
    diff = t[:, None] - s[None, :]
    exact = diff == 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = b[None, :] / diff
        out = terms / terms.sum(axis=1, keepdims=True)
    rows = exact.any(axis=1)
    out[rows] = exact[rows].astype(float)
    return out


def differentiation_matrix(nodes: Array) -> Array:
    """(n, n) D with D_ij = L_j'(s_i): derivative at every node of the interpolant."""
    s = np.asarray(nodes, dtype=float)
    b = barycentric_weights(s)
    diff = s[:, None] - s[None, :]
    np.fill_diagonal(diff, 1.0)
    d = (b[None, :] / b[:, None]) / diff
    np.fill_diagonal(d, 0.0)
    np.fill_diagonal(d, -d.sum(axis=1))
    return d


def integration_matrix(nodes: Array, upper: Array) -> Array:
    """(len(upper), len(nodes)) A with A_ij = integral from -1 to upper_i of L_j: exact for
    the interpolant of degree len(nodes) - 1 (by a Gauss rule of enough points)."""
    s = np.asarray(nodes, dtype=float)
    q = np.atleast_1d(np.asarray(upper, dtype=float))
    g, gw = lg_points(max(1, (len(s) + 2) // 2))
    out = np.empty((len(q), len(s)))
    for i, ui in enumerate(q):
        half = 0.5 * (ui + 1.0)
        pts = -1.0 + half * (g + 1.0)
        out[i] = (gw * half) @ interpolation_matrix(s, pts)
    return out


@dataclass(frozen=True)
class Scheme:
    """One segment's collocation of degree ``n`` on [-1, 1] (see the module docstring).

    ``support`` (n + 1,) the state polynomial's points; ``colloc`` (n,) the collocation
    points, which are ``support[colloc_index]``; ``D`` (n, n + 1); ``weights`` (n,) the
    quadrature weights at the collocation points.
    """

    method: Method
    n: int
    support: Array
    colloc_index: IntArray  # indices into support
    D: Array
    weights: Array

    @property
    def colloc(self) -> Array:
        return self.support[self.colloc_index]


@lru_cache(maxsize=None)
def scheme(method: Method, n: int) -> Scheme:
    """The LG (``"gauss"``) or LGR (``"radau"``) collocation of ``n`` points."""
    if method == "radau":
        x, w = lgr_points(n)
        support = np.concatenate([x, [1.0]])
        idx = np.arange(n, dtype=np.int64)
    elif method == "gauss":
        x, w = lg_points(n)
        support = np.concatenate([[-1.0], x])
        idx = np.arange(1, n + 1, dtype=np.int64)
    else:
        raise ValueError(f"unknown collocation method {method!r} (gauss, radau)")
    d = differentiation_matrix(support)[idx]
    for a in (support, idx, d, w):
        a.setflags(write=False)
    return Scheme(method, n, support, idx, d, np.asarray(w))
