"""The mesh: segments of [-1, 1] (the horizon's normalised time) and a degree for each.

Global time ``tau`` in [-1, 1] maps to ``t = (tau + 1) / 2 * t_f``. Segment k covers
``[breaks[k], breaks[k + 1]]`` and carries a polynomial of ``degrees[k]`` collocation
points. :meth:`Mesh.layout` numbers the points of every segment for one collocation
method (see :mod:`offboard.planning.trajopt.collocation`):

* ``radau``: each segment's LGR points, then the final point +1; a segment ends on the
  next one's first point, so the state is continuous by construction.
* ``gauss``: each segment's start point and LG points, then the final point; segment k
  ends on segment k + 1's start point, which the Gauss quadrature of segment k fixes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from offboard.planning.trajopt.collocation import Method, scheme

__all__ = ["Mesh", "Layout"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Layout:
    """Where every point of a mesh sits in the NLP, for one method.

    ``node_tau`` (n_nodes,) global tau of each state point; ``col`` (n_col,) the node index
    of each collocation point; ``col_segment`` (n_col,) its segment; ``col_half`` (n_col,)
    half its segment's width (d tau / d s); ``col_weight`` (n_col,) its quadrature weight in
    global tau; ``D`` (n_col, n_nodes) the differentiation matrix (in the segment's own
    s); ``seg_start`` / ``seg_end`` (K,) each segment's first and last node; ``support``
    the node indices of each segment's polynomial (its end node included).
    """

    method: Method
    node_tau: Array
    col: IntArray
    col_segment: IntArray
    col_half: Array
    col_weight: Array
    D: sp.csr_matrix
    seg_start: IntArray
    seg_end: IntArray
    support: tuple[IntArray, ...]

    @property
    def n_nodes(self) -> int:
        return len(self.node_tau)

    @property
    def n_col(self) -> int:
        return len(self.col)


@dataclass(frozen=True)
class Mesh:
    """Segment boundaries ``breaks`` (K + 1, increasing from -1 to 1) and ``degrees`` (K)."""

    breaks: tuple[float, ...]
    degrees: tuple[int, ...]

    def __post_init__(self) -> None:
        b = np.asarray(self.breaks, dtype=float)
        if len(b) != len(self.degrees) + 1 or len(self.degrees) < 1:
            raise ValueError("a mesh needs K >= 1 degrees and K + 1 breaks")
        if abs(b[0] + 1.0) > 1e-12 or abs(b[-1] - 1.0) > 1e-12 or np.any(np.diff(b) <= 0.0):
            raise ValueError(f"breaks must increase from -1 to 1, got {list(b)}")
        if min(self.degrees) < 1:
            raise ValueError("every segment needs a degree >= 1")

    @staticmethod
    def uniform(segments: int, degree: int) -> "Mesh":
        return Mesh(tuple(float(v) for v in np.linspace(-1.0, 1.0, segments + 1)),
                    (int(degree),) * segments)

    @property
    def n_segments(self) -> int:
        return len(self.degrees)

    @property
    def n_points(self) -> int:
        """Collocation points in all."""
        return int(sum(self.degrees))

    def width(self, k: int) -> float:
        return self.breaks[k + 1] - self.breaks[k]

    def describe(self) -> str:
        d = self.degrees
        return (f"{self.n_segments} segments, {self.n_points} points, degree "
                f"{min(d)}-{max(d)}" if min(d) != max(d) else
                f"{self.n_segments} segments, {self.n_points} points, degree {d[0]}")

    def layout(self, method: Method) -> Layout:
        return self._layouts[method]

    @cached_property
    def _layouts(self) -> dict[Method, Layout]:
        return {m: self._layout(m) for m in ("radau", "gauss")}

    def _layout(self, method: Method) -> Layout:
        node_tau: list[float] = []
        col: list[int] = []
        col_seg: list[int] = []
        col_half: list[float] = []
        col_w: list[float] = []
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        starts, ends, supports = [], [], []
        for k, n in enumerate(self.degrees):
            sc = scheme(method, n)
            a, b = self.breaks[k], self.breaks[k + 1]
            half = 0.5 * (b - a)
            first = len(node_tau)
            tau = a + half * (sc.support + 1.0)
            # the support's last point (+1) is the next segment's first (radau), or the
            # next segment's start point (gauss): not added here
            own = tau[:-1] if method == "radau" else tau
            node_tau.extend(own.tolist())
            end = first + (n if method == "radau" else n + 1)
            support = np.arange(first, first + n + 1)
            if method == "gauss":
                support = np.append(support, end)  # the end, for interpolation
            r0 = len(col)
            for j, ci in enumerate(sc.colloc_index):
                col.append(first + int(ci))
                col_seg.append(k)
                col_half.append(half)
                col_w.append(float(sc.weights[j]) * half)
                for i in range(n + 1):
                    rows.append(r0 + j)
                    cols.append(first + i)
                    vals.append(float(sc.D[j, i]))
            starts.append(first)
            ends.append(end)
            supports.append(support)
        node_tau.append(1.0)
        n_nodes = len(node_tau)
        D = sp.csr_matrix((vals, (rows, cols)), shape=(len(col), n_nodes))
        return Layout(method, np.array(node_tau), np.array(col, dtype=np.int64),
                      np.array(col_seg, dtype=np.int64), np.array(col_half),
                      np.array(col_w), D, np.array(starts, dtype=np.int64),
                      np.array(ends, dtype=np.int64), tuple(supports))
