"""The grid kernels of the A* planners: cells, clearance and cost fields, the search.

A :class:`Grid` is an axis-aligned box of cubic cells, indexed flat (x fastest). Each
obstacle's clearance is computed over the cells of its own box (:func:`clearance_field`),
and :func:`cost_field` turns it into each cell's length factor and the removed cells.
:func:`astar_search` is a binary-heap A* over the 26 (8 planar) neighbours with the
Euclidean heuristic, compiled with numba on first use (:func:`load_kernel`; cached on
disk), and :func:`find_path` adds the way out of removed cells and the shortcuts. Used
by seed 004's ``astar`` planner (:mod:`offboard.planning.reactive.astar`) and by the
level paths of :mod:`offboard.planning.gridpath`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.domain import ObstacleEstimate
from offboard.planning.reactive.common import ObstacleArrays, obstacle_arrays

__all__ = ["Grid", "load_kernel", "clearance_field", "cost_field", "astar_search", "find_path",
           "shortcut", "flats"]

Array = NDArray[np.float64]

_kernel: Any = None


def load_kernel() -> Any:
    """Compile the search once per process (numba, cached on disk), and run it once."""
    global _kernel
    if _kernel is not None:
        return _kernel
    import numba

    @numba.njit(cache=True)
    def search(cost: Any, start: int, goal: int, shape: Any, res: float,
               offsets: Any, steps: Any) -> Any:  # pragma: no cover - compiled
        nx, ny, nz = shape[0], shape[1], shape[2]
        n = nx * ny * nz
        g = np.full(n, np.inf)
        came = np.full(n, -1, dtype=np.int64)
        closed = np.zeros(n, dtype=np.bool_)
        heap_f = np.empty(n + 16)
        heap_i = np.empty(n + 16, dtype=np.int64)
        size = 0
        gz, rem = goal // (nx * ny), goal % (nx * ny)
        gy, gx = rem // nx, rem % nx
        g[start] = 0.0
        heap_f[0] = 0.0
        heap_i[0] = start
        size = 1
        while size > 0:
            # pop the smallest
            cur = heap_i[0]
            size -= 1
            if size > 0:
                lf, li = heap_f[size], heap_i[size]
                k = 0
                while True:
                    c = 2 * k + 1
                    if c >= size:
                        break
                    if c + 1 < size and heap_f[c + 1] < heap_f[c]:
                        c += 1
                    if heap_f[c] >= lf:
                        break
                    heap_f[k], heap_i[k] = heap_f[c], heap_i[c]
                    k = c
                heap_f[k], heap_i[k] = lf, li
            if closed[cur]:
                continue
            closed[cur] = True
            if cur == goal:
                break
            cz, r2 = cur // (nx * ny), cur % (nx * ny)
            cy, cx = r2 // nx, r2 % nx
            for m in range(offsets.shape[0]):
                x, y, z = cx + offsets[m, 0], cy + offsets[m, 1], cz + offsets[m, 2]
                if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
                    continue
                nb = (z * ny + y) * nx + x
                w = cost[nb]
                if closed[nb] or not np.isfinite(w):
                    continue
                ng = g[cur] + steps[m] * res * w
                if ng < g[nb]:
                    g[nb] = ng
                    came[nb] = cur
                    h = res * math.sqrt((x - gx) ** 2 + (y - gy) ** 2 + (z - gz) ** 2)
                    if size >= heap_f.shape[0]:  # a cell is pushed again when improved
                        grown_f = np.empty(2 * heap_f.shape[0])
                        grown_i = np.empty(2 * heap_f.shape[0], dtype=np.int64)
                        grown_f[:size] = heap_f[:size]
                        grown_i[:size] = heap_i[:size]
                        heap_f, heap_i = grown_f, grown_i
                    k = size
                    size += 1
                    f = ng + h
                    while k > 0:
                        p = (k - 1) // 2
                        if heap_f[p] <= f:
                            break
                        heap_f[k], heap_i[k] = heap_f[p], heap_i[p]
                        k = p
                    heap_f[k], heap_i[k] = f, nb
        if not closed[goal]:
            return np.empty(0, dtype=np.int64)
        path = []
        c = goal
        while c != -1:
            path.append(c)
            c = came[c]
        out = np.empty(len(path), dtype=np.int64)
        for k in range(len(path)):
            out[k] = path[len(path) - 1 - k]
        return out

    # compiled (or loaded from numba's cache) here, at the planner's construction, not
    # within reset's or a tick's budget
    offs, steps = _neighbours(True)
    search(np.ones(2), 0, 1, np.array([2, 1, 1], dtype=np.int64), 1.0, offs, steps)
    _kernel = search
    return search


def _neighbours(planar: bool, climb: float = 1.0) -> tuple[NDArray[np.int64], Array]:
    """The 26 (8 planar) neighbour offsets and their lengths in cells, a step's height
    counted ``climb`` times."""
    offs = [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1)
            for dz in ((0,) if planar else (-1, 0, 1)) if (dx, dy, dz) != (0, 0, 0)]
    o = np.array(offs, dtype=np.int64)
    return o, np.linalg.norm(o.astype(float) * np.array([1.0, 1.0, climb]), axis=1)


@dataclass
class Grid:
    """An axis-aligned grid: ``origin`` (3,) is the centre of cell (0, 0, 0)."""

    origin: Array
    res: float
    shape: tuple[int, int, int]

    def index(self, p: Array) -> tuple[int, int, int]:
        k = np.rint((np.asarray(p) - self.origin) / self.res).astype(int)
        k = np.clip(k, 0, np.array(self.shape) - 1)
        return int(k[0]), int(k[1]), int(k[2])

    def flat(self, k: tuple[int, int, int]) -> int:
        return (k[2] * self.shape[1] + k[1]) * self.shape[0] + k[0]

    def centre(self, flat: NDArray[np.int64]) -> Array:
        nx, ny = self.shape[0], self.shape[1]
        z, r = np.divmod(flat, nx * ny)
        y, x = np.divmod(r, nx)
        return self.origin + np.column_stack([x, y, z]).astype(float) * self.res

    def centres(self) -> Array:
        """(nx*ny*nz, 3) every cell's centre, in flat order (x fastest)."""
        nx, ny, nz = self.shape
        zz, yy, xx = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
        idx = np.column_stack([xx.ravel(), yy.ravel(), zz.ravel()]).astype(float)
        return self.origin + idx * self.res

    def box(self, lo: Array, hi: Array) -> tuple[NDArray[np.int64], Array] | None:
        """The cells whose centres lie in the box ``lo``..``hi``: (K,) flat indices and
        (K, 3) centres, or None when it misses the grid."""
        a = np.maximum(np.ceil((lo - self.origin) / self.res - 1e-9), 0).astype(int)
        b = np.minimum(np.floor((hi - self.origin) / self.res + 1e-9),
                       np.array(self.shape) - 1).astype(int)
        if np.any(b < a):
            return None
        zz, yy, xx = np.meshgrid(np.arange(a[2], b[2] + 1), np.arange(a[1], b[1] + 1),
                                 np.arange(a[0], b[0] + 1), indexing="ij")
        x, y, z = xx.ravel(), yy.ravel(), zz.ravel()
        flat = (z * self.shape[1] + y) * self.shape[0] + x
        return flat.astype(np.int64), self.origin + np.column_stack([x, y, z]) * self.res


def clearance_field(grid: Grid, arr: ObstacleArrays, reach_m: float, sweep_s: float,
                    moving_m_s: float) -> tuple[Array, NDArray[np.bool_]]:
    """(cells,) each cell centre's distance to the nearest static obstacle's surface
    (inf beyond ``reach_m``), and (cells,) the cells within ``reach_m`` of a moving one
    (faster than ``moving_m_s``) anywhere along ``sweep_s`` of its motion (a capsule,
    or for a cylinder a slot, from where it is to where it will be). Each obstacle is
    computed in its own box, not over the whole grid."""
    n = grid.shape[0] * grid.shape[1] * grid.shape[2]
    clear = np.full(n, np.inf)
    swept = np.zeros(n, dtype=bool)
    for j in range(len(arr)):
        moving = float(np.linalg.norm(arr.velocity[j])) >= moving_m_s
        a = arr.centre[j]
        b = a + arr.velocity[j] * sweep_s if moving else a
        ext = arr.radius[j] + reach_m
        lo, hi = np.minimum(a, b) - ext, np.maximum(a, b) + ext
        if arr.cylinder[j]:  # from the ground (NED down 0 and below) up to its top
            lo[2], hi[2] = arr.top[j] - reach_m, np.inf
        cells = grid.box(lo, hi)
        if cells is None:
            continue
        flat, c = cells
        ab = b - a
        if arr.cylinder[j]:
            ab = ab * np.array([1.0, 1.0, 0.0])
        ll = float(ab @ ab)
        u = np.zeros(len(c)) if ll < 1e-12 else np.clip(((c - a) @ ab) / ll, 0.0, 1.0)
        d = c - (a + u[:, None] * ab)  # to the nearest point of the obstacle's way
        if arr.cylinder[j]:
            horiz = np.hypot(d[:, 0], d[:, 1])
            above = arr.top[j] - c[:, 2]  # > 0: above the top (NED)
            gap = np.where(above > 0, np.hypot(np.maximum(horiz - arr.radius[j], 0.0),
                                               above), horiz - arr.radius[j])
        else:
            gap = np.linalg.norm(d, axis=1) - arr.radius[j]
        near = gap <= reach_m
        if moving:
            swept[flat[near]] = True
        else:
            clear[flat[near]] = np.minimum(clear[flat[near]], gap[near])
    return clear, swept


def cost_field(grid: Grid, obstacles: tuple[ObstacleEstimate, ...], d_safe_m: float,
               hard_m: float, soft_cost: float, sweep_s: float, inflate_sigma: float,
               moving_m_s: float, ground_d_m: float | None) -> tuple[Array, NDArray[np.bool_]]:
    """(cells,) each cell's length factor: 1 beyond ``d_safe_m`` of every surface, up to
    ``1 + soft_cost`` nearer (linearly, to ``hard_m``); and (cells,) the removed cells:
    nearer than ``hard_m`` to a static obstacle, within ``d_safe_m`` of a moving one's
    way for ``sweep_s``, or below ``ground_d_m`` (NED down)."""
    hard_m = min(hard_m, d_safe_m)
    arr = obstacle_arrays(obstacles, inflate_sigma)
    clear, swept = clearance_field(grid, arr, d_safe_m, sweep_s, moving_m_s)
    cost = np.ones(len(clear))
    soft = clear < d_safe_m
    span = max(d_safe_m - hard_m, 1e-6)
    cost[soft] = 1.0 + soft_cost * np.minimum((d_safe_m - clear[soft]) / span, 1.0)
    removed = swept | (clear < hard_m)
    if ground_d_m is not None:  # the layers (z fastest-last) below the ground's margin
        k = int(math.floor((ground_d_m - grid.origin[2]) / grid.res + 1e-9)) + 1
        if k < grid.shape[2]:
            removed[max(k, 0) * grid.shape[0] * grid.shape[1]:] = True
    return cost, removed


def astar_search(grid: Grid, cost: Array, start: Array, goal: Array,
                 planar: bool) -> Array | None:
    """The grid path (K, 3) of cell centres from ``start``'s cell to ``goal``'s, or None.
    ``cost`` (cells,) multiplies each cell's edge lengths; inf: removed."""
    path = _search_cells(grid, cost, start, goal, planar)
    return None if path is None else grid.centre(path)


def _search_cells(grid: Grid, cost: Array, start: Array, goal: Array,
                  planar: bool, climb: float = 1.0) -> NDArray[np.int64] | None:
    search = load_kernel()
    offs, steps = _neighbours(planar, climb)
    s, g = grid.flat(grid.index(start)), grid.flat(grid.index(goal))
    if not math.isfinite(cost[g]):
        return None
    c = cost.copy()
    c[s] = 1.0
    path = search(c, s, g, np.array(grid.shape, dtype=np.int64), grid.res, offs, steps)
    if len(path) == 0:
        return None
    return np.asarray(path, dtype=np.int64)


def find_path(grid: Grid, cost: Array, removed: NDArray[np.bool_], start: Array,
              goal: Array, planar: bool, escape_cost: float, climb: float = 1.0
              ) -> Array | None:
    """A shortcut path (K, 3) from ``start`` to ``goal`` (the points as given, cell
    centres between), or None. Removed cells are passable at ``escape_cost`` only on the
    way out of where ``start`` is; the goal's own cell is not removed (the caller has
    checked the goal point itself)."""
    c = np.where(removed, escape_cost, cost)
    g = grid.flat(grid.index(goal))
    c[g] = cost[g]
    cells = _search_cells(grid, c, start, goal, planar, climb)
    if cells is None:
        return None
    lead = 0  # the leading stretch of removed cells: the way out of where the start is
    while lead < len(cells) and removed[cells[lead]]:
        lead += 1
    if removed[cells[lead:-1]].any():
        return None
    allowed = removed.copy()
    allowed[cells[:lead]] = False
    allowed[cells[-1]] = False
    pts = np.vstack([start, grid.centre(cells[1:-1]), goal])
    at = np.concatenate([cells[:1], cells[1:-1], cells[-1:]])
    return shortcut(pts, at, grid, cost, allowed)


def flats(grid: Grid, pts: Array) -> NDArray[np.int64]:
    """(K,) the flat index of the cell of each of ``pts`` (K, 3), clipped to the grid."""
    k = np.rint((np.asarray(pts, dtype=float) - grid.origin) / grid.res).astype(np.int64)
    k = np.clip(k, 0, np.array(grid.shape) - 1)
    return (k[:, 2] * grid.shape[1] + k[:, 1]) * grid.shape[0] + k[:, 0]


def _sight(a: Array, b: Array, grid: Grid, cost: Array, removed: NDArray[np.bool_],
           limit: float) -> bool:
    """Whether the straight line a-b crosses no removed cell and none costlier than
    ``limit``."""
    n = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / (0.25 * grid.res))) + 1)
    f = flats(grid, a + (b - a) * np.linspace(0.0, 1.0, n)[:, None])
    return not bool(removed[f].any() or (cost[f] > limit).any())


def shortcut(pts: Array, cells: NDArray[np.int64], grid: Grid, cost: Array,
             removed: NDArray[np.bool_]) -> Array:
    """From each kept point of ``pts`` (K, 3; in ``cells``), go on to the last of the
    later ones that are all in straight sight of it through cells that are not
    ``removed`` and no costlier than the path's own between them."""
    c = cost[cells]
    out = [pts[0]]
    k = 0
    while k < len(pts) - 1:
        j = k + 1
        while j + 1 < len(pts) and _sight(pts[k], pts[j + 1], grid, cost, removed,
                                          float(c[k:j + 2].max()) + 1e-9):
            j += 1
        out.append(pts[j])
        k = j
    return np.array(out)
