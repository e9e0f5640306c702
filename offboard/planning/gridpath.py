"""A level path round static obstacles: A* on a grid at one height, then shortcuts.

What the NSB planner's virtual leader and the safety layer's detours both need: from
``start`` to ``goal``, at ``start``'s height, keeping ``clearance_m`` from every surface
of ``obstacles`` (spheres, columns, no-fly zones as columns), on cells of
``resolution_m`` over the box round the two points grown by ``pad_m``. Cells the start
lies in that are within the clearance (the vehicle is already close) are passable at a
high cost, so a path leaves them by the shortest way. A goal cell within the clearance
is replaced by the nearest free cell if that is within ``goal_slack_m``. The path is
smoothed by shortcuts (from each point, the farthest later one in straight sight
through free cells). The search is
:func:`offboard.planning.reactive.grid_search.astar_search`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from offboard.domain import ObstacleEstimate
from offboard.planning.reactive.common import obstacle_arrays
from offboard.planning.reactive.grid_search import Grid, astar_search, clearance_field, load_kernel

__all__ = ["level_path", "carrot", "load_search", "MAX_CELLS"]

Array = NDArray[np.float64]

MAX_CELLS = 250_000
_ESCAPE_COST = 100.0


def load_search() -> None:
    """Load the compiled search (compiling it the first time on a machine): a planner
    calls this when it is built, so that no tick pays for it."""
    load_kernel()


def level_path(start: Array, goal: Array, obstacles: Sequence[ObstacleEstimate],
               clearance_m: float, resolution_m: float = 1.0, pad_m: float = 10.0,
               goal_slack_m: float = 1.0, inflate_sigma: float = 2.0) -> Array | None:
    """The path (K, 3) from ``start`` to ``goal`` (both at ``start``'s height), or None
    when there is none (or the grid would be too large)."""
    p = np.asarray(start, dtype=float)
    g = np.array([goal[0], goal[1], p[2]], dtype=float)
    lo = np.minimum(p, g) - pad_m
    hi = np.maximum(p, g) + pad_m
    lo[2] = p[2]
    shape = (int(math.ceil((hi[0] - lo[0]) / resolution_m)) + 1,
             int(math.ceil((hi[1] - lo[1]) / resolution_m)) + 1, 1)
    if shape[0] * shape[1] > MAX_CELLS:
        return None
    grid = Grid(lo, resolution_m, shape)
    # every obstacle where it is now (none counts as moving): the cells within clearance_m
    clear, _ = clearance_field(grid, obstacle_arrays(tuple(obstacles), inflate_sigma),
                               clearance_m, 0.0, math.inf)
    blocked = clear <= clearance_m
    cost = np.where(blocked, math.inf, 1.0)
    near = np.linalg.norm(grid.centres() - p, axis=1) <= clearance_m + resolution_m
    cost[near & blocked] = _ESCAPE_COST
    if blocked[grid.flat(grid.index(g))]:
        free = np.flatnonzero(~blocked)
        if not len(free):
            return None
        cen = grid.centre(free)
        k = int(np.argmin(np.linalg.norm(cen - g, axis=1)))
        if float(np.linalg.norm(cen[k] - g)) > goal_slack_m + resolution_m:
            return None
        g = cen[k]
    path = astar_search(grid, cost, p, g, planar=True)
    if path is None:
        return None
    path[:, 2] = p[2]
    path[0] = p
    path[-1] = g
    return _shortcut(path, grid, blocked)


def _shortcut(pts: Array, grid: Grid, blocked: NDArray[np.bool_]) -> Array:
    """Keep from each point the farthest later one up to which every point is in
    straight sight (free cells): one pass forward."""
    out = [pts[0]]
    k = 0
    while k < len(pts) - 1:
        j = k + 1
        while j + 1 < len(pts) and _clear(pts[k], pts[j + 1], grid, blocked):
            j += 1
        out.append(pts[j])
        k = j
    return np.array(out)


def _clear(a: Array, b: Array, grid: Grid, blocked: NDArray[np.bool_]) -> bool:
    """Whether every cell on the segment a-b is free (sampled at a quarter cell)."""
    n = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / (0.25 * grid.res))) + 1)
    pts = a + (b - a) * np.linspace(0.0, 1.0, n)[:, None]
    k = np.clip(np.rint((pts - grid.origin) / grid.res).astype(np.int64), 0,
                np.array(grid.shape) - 1)
    flat = (k[:, 2] * grid.shape[1] + k[:, 1]) * grid.shape[0] + k[:, 0]
    return not bool(blocked[flat].any())


def carrot(path: Array, p: Array, lookahead_m: float) -> tuple[Array, float]:
    """The point ``lookahead_m`` along ``path`` beyond the point of it nearest ``p``, and
    the path's length left from that nearest point."""
    seg = path[1:] - path[:-1]
    lens = np.linalg.norm(seg, axis=1)
    if not len(lens):
        return path[-1].copy(), 0.0
    rel = p - path[:-1]
    s = np.clip(np.einsum("ij,ij->i", rel, seg) / np.maximum(lens * lens, 1e-12), 0.0, 1.0)
    closest = path[:-1] + seg * s[:, None]
    k = int(np.argmin(np.linalg.norm(closest - p, axis=1)))
    here = float(np.sum(lens[:k]) + s[k] * lens[k])
    cum = np.concatenate([[0.0], np.cumsum(lens)])
    total = float(cum[-1])
    along = here + lookahead_m
    if along >= total:
        return path[-1].copy(), total - here
    j = int(np.searchsorted(cum, along, side="right") - 1)
    return path[j] + seg[j] * ((along - cum[j]) / max(lens[j], 1e-12)), total - here
