"""The compiled kernels of the dual active-set least-distance solver
(:class:`~offboard.planning.nsb.solver.DualActiveSet`): the Gram matrix of pair rows, the
row order that keeps its factor narrow, the factor's solves, appends and removals, and
the iteration itself (:func:`_binding_kernel`). numba, cached, without the GIL."""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

_REASSOC = {"reassoc", "contract"}  # sums in any order (SIMD), no other fast-math liberty


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _gram_entry(ends: Any, rows: Any, p: int, q: int) -> float:
    """``Q_pq``: over the vehicles rows p and q share, ``g_p . P_i g_q``. ``ends`` (P, 2)
    are each row's vehicles, ``rows`` (P, 12) its ``g_first, g_second, P g_first,
    P g_second``, side by side so that one row is one read."""
    fp, sp, fq, sq = ends[p, 0], ends[p, 1], ends[q, 0], ends[q, 1]
    val = 0.0
    if fp == fq:
        val += rows[p, 0] * rows[q, 6] + rows[p, 1] * rows[q, 7] + rows[p, 2] * rows[q, 8]
    if fp == sq:
        val += rows[p, 0] * rows[q, 9] + rows[p, 1] * rows[q, 10] + rows[p, 2] * rows[q, 11]
    if sp == fq:
        val += rows[p, 3] * rows[q, 6] + rows[p, 4] * rows[q, 7] + rows[p, 5] * rows[q, 8]
    if sp == sq:
        val += rows[p, 3] * rows[q, 9] + rows[p, 4] * rows[q, 10] + rows[p, 5] * rows[q, 11]
    return val


@numba.njit(cache=True, nogil=True)
def _row_order(ends: Any, n: int, graph: Any) -> Any:
    """(P,) each row's place in an order in which ``Q_WW`` is nearly banded for W near
    ``graph`` (rows): the vehicles in reverse Cuthill-McKee order over the graph those
    rows make (each component from a vehicle of least degree, neighbours by increasing
    degree), every row by its ends' places (the nearer end, then the farther). A row of
    ``Q`` couples only rows that share a vehicle, so in this order each row's first
    coupling is a few rows back, and the factor of ``Q_WW`` (kept from its first nonzero
    column, see :func:`_binding_kernel`) stays that narrow."""
    p_rows = ends.shape[0]
    deg = np.zeros(n + 1, np.int64)
    for p in graph:
        deg[ends[p, 0] + 1] += 1
        deg[ends[p, 1] + 1] += 1
    ptr = np.cumsum(deg)
    fill = ptr[:-1].copy()
    adj = np.empty(ptr[n], np.int64)
    for p in graph:
        a, b = ends[p, 0], ends[p, 1]
        adj[fill[a]] = b
        fill[a] += 1
        adj[fill[b]] = a
        fill[b] += 1
    degree = ptr[1:] - ptr[:-1]
    order = np.empty(n, np.int64)
    seen = np.zeros(n, np.bool_)
    head, tail = 0, 0
    while tail < n:
        root, best = -1, -1
        for v in range(n):
            if not seen[v] and (root < 0 or degree[v] < best):
                root, best = v, degree[v]
        seen[root] = True
        order[tail] = root
        tail += 1
        while head < tail:
            v = order[head]
            head += 1
            first = tail
            for e in range(ptr[v], ptr[v + 1]):
                u = adj[e]
                if not seen[u]:
                    seen[u] = True
                    order[tail] = u
                    tail += 1
            for i in range(first + 1, tail):  # the new ones by degree (insertion sort)
                u = order[i]
                j = i - 1
                while j >= first and degree[order[j]] > degree[u]:
                    order[j + 1] = order[j]
                    j -= 1
                order[j + 1] = u
    place = np.empty(n, np.int64)
    for i in range(n):
        place[order[n - 1 - i]] = i
    key = np.empty(p_rows, np.int64)
    for p in range(p_rows):
        a, b = place[ends[p, 0]], place[ends[p, 1]]
        key[p] = min(a, b) * n + max(a, b)
    by_key = np.argsort(key, kind="mergesort")
    rank = np.empty(p_rows, np.int64)
    for i in range(p_rows):
        rank[by_key[i]] = i
    return rank


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _factor_solve(low: Any, fst: Any, k: int, rhs: Any, out: Any) -> None:
    """``out[:k] = Q^-1 rhs[:k]``, ``Q = L L^T``, L lower (k, k) whose row i is zero left of
    column ``fst[i]`` (and not read there)."""
    for i in range(k):  # L y = rhs
        acc = rhs[i]
        for j in range(fst[i], i):
            acc -= low[i, j] * out[j]
        out[i] = acc / low[i, i]
    _back_solve(low, fst, k, out)


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _back_solve(low: Any, fst: Any, k: int, out: Any) -> None:
    """``out[:k] = L^-T out[:k]``, column by column."""
    for j in range(k - 1, -1, -1):
        out[j] /= low[j, j]
        xj = out[j]
        for i in range(fst[j], j):
            out[i] -= low[j, i] * xj


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _factor_drop(low: Any, fst: Any, k: int, j: int, x: Any) -> None:
    """Remove row and column j of ``Q = L L^T`` from L (k, k), in place: delete row j and
    column j of L, then the rows below hold one column too many, ``x = L[j+1:, j]``, which
    a rank-one update of the trailing factor takes in (``T T^T + x x^T``, rotations).
    A row below j keeps its first column if that was left of j (its x is nonzero, and the
    rotations fill it only from there); otherwise its columns move one left."""
    m = k - 1 - j
    for i in range(m):
        row = j + 1 + i
        x[i] = low[row, j] if fst[row] <= j else 0.0
    for i in range(j, k - 1):
        f = fst[i + 1]
        f_new = f if f < j else max(j, f - 1)
        for c in range(f_new, i + 1):
            low[i, c] = low[i + 1, c if c < j else c + 1]
        fst[i] = f_new
    # column cc's rotation changes the rows below it that reach it (fst <= cc): visit
    # only those, taking rows in as cc reaches their first column (a row right of it has
    # x = 0 there and nothing to change)
    by_first = np.argsort(fst[j:k - 1], kind="mergesort")
    live = np.empty(m, np.int64)
    n_live, nxt = 0, 0
    for c in range(m):
        cc = j + c
        while nxt < m and fst[j + by_first[nxt]] <= cc:
            if by_first[nxt] > c:
                live[n_live] = by_first[nxt]
                n_live += 1
            nxt += 1
        if x[c] == 0.0:
            continue  # no rotation
        d = low[cc, cc]
        r = math.hypot(d, x[c])
        cs, sn = r / d, x[c] / d
        inv = d / r  # 1 / cs
        low[cc, cc] = r
        q = 0
        while q < n_live:
            i = live[q]
            if i <= c:  # its own diagonal was reached: no longer below
                n_live -= 1
                live[q] = live[n_live]
                continue
            ii = j + i
            lnew = (low[ii, cc] + sn * x[i]) * inv
            x[i] = cs * x[i] - sn * lnew
            low[ii, cc] = lnew
            q += 1


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _kernel_add(ends: Any, rows: Any, work: Any, lam: Any, low: Any, fst: Any, col: Any,
                in_work: Any, worked: Any, k: int, t: int, singular: float,
                vfirst: Any) -> int:
    """Append row t to the working set of k rows and its factor: ``L l = Q_Wt`` (l zero
    before the first row of W that shares a vehicle with t: the new row's first column),
    ``L_tt = sqrt(Q_tt - l . l)``. Returns 1 when added (``lam_t = 0``), 0 when that is not
    above ``singular`` (t depends on W; nothing changed, ``col[:k] = l``), -1 when W is
    full. ``vfirst`` (N,), when W was only appended to: each vehicle's first row in W
    (``k`` for none; kept up to date), else empty (W is searched)."""
    if k >= work.shape[0] - 1:
        return -1
    a, b = ends[t, 0], ends[t, 1]
    i0 = k
    if vfirst.shape[0]:
        i0 = min(vfirst[a], vfirst[b], k)
    else:
        for i in range(k):  # the first row of W that shares a vehicle with t
            p = work[i]
            if ends[p, 0] == a or ends[p, 0] == b or ends[p, 1] == a or ends[p, 1] == b:
                i0 = i
                break
    for i in range(i0, k):
        col[i] = _gram_entry(ends, rows, work[i], t)
    for i in range(i0, k):
        acc = col[i]
        for j in range(max(fst[i], i0), i):
            acc -= low[i, j] * col[j]
        col[i] = acc / low[i, i]
    d = _gram_entry(ends, rows, t, t)
    for i in range(i0, k):
        d -= col[i] * col[i]
    if not d > singular:
        return 0
    for i in range(i0, k):
        low[k, i] = col[i]
    low[k, k] = math.sqrt(d)
    fst[k] = i0
    work[k] = t
    lam[k] = 0.0
    in_work[t] = True
    worked[t] = True
    if vfirst.shape[0]:
        vfirst[a] = min(vfirst[a], k)
        vfirst[b] = min(vfirst[b], k)
    return 1


@numba.njit(cache=True, nogil=True)
def _kernel_drop(low: Any, fst: Any, work: Any, lam: Any, in_work: Any, k: int, j: int,
                 x: Any) -> None:
    """Remove entry j of the working set of k rows and from its factor."""
    _factor_drop(low, fst, k, j, x)
    in_work[work[j]] = False
    for i in range(j, k - 1):
        work[i] = work[i + 1]
        lam[i] = lam[i + 1]


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _kernel_start(ends: Any, rows: Any, lack0: Any, start: Any, rank: Any, work: Any,
                  lam: Any, s: Any, low: Any, fst: Any, col: Any, in_work: Any, worked: Any,
                  singular: float, vehicles: int) -> int:
    """The first working set: the rows of ``start`` in ``rank`` order, each taken in
    unless it depends on those before it, then, while a multiplier
    (``Q_WW^-1 lack0_W``) is not positive, less the row with the least. Returns |W|."""
    cand = start[np.argsort(rank[start], kind="mergesort")]
    vfirst = np.empty(vehicles, np.int64)
    vfirst[:] = work.shape[0]
    k = 0
    for i in range(cand.shape[0]):
        t = cand[i]
        if not in_work[t]:
            if _kernel_add(ends, rows, work, lam, low, fst, col, in_work, worked, k,
                           t, singular, vfirst) == 1:
                k += 1
    rhs = np.empty(k)
    while k > 0:
        for i in range(k):
            rhs[i] = lack0[work[i]]
        _factor_solve(low, fst, k, rhs, s)
        j = 0
        for i in range(1, k):
            if s[i] < s[j]:
                j = i
        if s[j] > 0.0:
            break
        _kernel_drop(low, fst, work, lam, in_work, k, j, col)
        k -= 1
    for i in range(k):
        lam[i] = s[i]
    return k


@numba.njit(cache=True, nogil=True)
def _width(fst: Any, k: int) -> int:
    """The factor's size: the entries of its k rows from their first columns."""
    total = 0
    for i in range(k):
        total += i - fst[i] + 1
    return total


@numba.njit(cache=True, nogil=True, fastmath=_REASSOC)
def _binding_kernel(ends: Any, rows: Any, lack0: Any, n: int, start: Any, tol: float,
                    singular: float, max_pivots: int) -> Any:
    """Lawson and Hanson's active-set iteration on the dual of the nearest-velocity
    problem (see :func:`_binding_rows`). Returns (status, W, lam_W, L, worked),
    ``Q_WW = L L^T``: status 0 solved, 1 no velocity meets the rows, 2 out of pivots (or
    no progress, to rounding).

    ``Q_WW``'s factor L is kept row by row from each row's first nonzero column
    (``fst``): the start is taken in the order of :func:`_row_order`, so its factor is
    about as narrow as ``Q``'s band, and every solve, append and removal works only right
    of ``fst``. A row to add that depends on W (Goldfarb and Idnani's partial step): with
    ``r = Q_WW^-1 Q_Wt``, moving the multipliers by ``tau (e_t - r)`` leaves v as it is
    and raises the dual objective by ``tau`` times the row's lack, so tau grows until the
    first multiplier with ``r_i > 0`` reaches zero; that row leaves and t comes in with
    ``lam_t = tau``. With no ``r_i > 0`` the dual is unbounded: the rows cannot all be met.
    """
    p_rows = lack0.shape[0]
    cap = min(p_rows, 3 * n) + 1
    work = np.empty(cap, np.int64)
    lam = np.zeros(cap)
    s = np.zeros(cap)
    rhs = np.zeros(cap)
    col = np.zeros(cap)
    fst = np.zeros(cap, np.int64)
    low = np.empty((cap, cap))
    in_work = np.zeros(p_rows, np.bool_)
    worked = np.zeros(p_rows, np.bool_)
    dv = np.zeros((n, 3))
    no_vfirst = np.empty(0, np.int64)
    # the order of the rows that bound at the last tick and of those v_0 breaks
    near = np.zeros(p_rows, np.bool_)
    near[start] = True
    near |= lack0 > tol
    rank = _row_order(ends, n, np.nonzero(near)[0])
    k = 0
    if start.shape[0]:
        k = _kernel_start(ends, rows, lack0, start, rank, work, lam, s, low, fst, col,
                          in_work, worked, singular, n)
    # spare factor for rebuilding W in rank order when appended rows (each from its
    # first coupling, which may be far back) have made it wide
    low2 = np.empty((cap, cap))
    fst2 = np.zeros(cap, np.int64)
    work2 = np.empty(cap, np.int64)
    lam2 = np.zeros(cap)
    in2 = np.zeros(p_rows, np.bool_)
    vfirst = np.empty(n, np.int64)
    built = _width(fst, k)

    status = 2
    for _ in range(max_pivots):
        # v = v0 + dv, dv = sum_W lam_p (P g)_p; the most broken row outside W
        dv[:] = 0.0
        for i in range(k):
            p = work[i]
            a, b = ends[p, 0], ends[p, 1]
            for c in range(3):
                dv[a, c] += lam[i] * rows[p, 6 + c]
                dv[b, c] += lam[i] * rows[p, 9 + c]
        t, worst = -1, tol
        for p in range(p_rows):
            if in_work[p]:
                continue
            a, b = ends[p, 0], ends[p, 1]
            lack = lack0[p] - (rows[p, 0] * dv[a, 0] + rows[p, 1] * dv[a, 1]
                               + rows[p, 2] * dv[a, 2] + rows[p, 3] * dv[b, 0]
                               + rows[p, 4] * dv[b, 1] + rows[p, 5] * dv[b, 2])
            if lack > worst:
                t, worst = p, lack
        if t < 0:
            status = 0
            break
        added = _kernel_add(ends, rows, work, lam, low, fst, col, in_work, worked, k, t,
                            singular, no_vfirst)
        tau = 0.0
        while added == 0:  # t depends on W: the partial step
            _back_solve(low, fst, k, col)  # r = Q_WW^-1 Q_Wt
            j, step = -1, np.inf
            for i in range(k):
                if col[i] > 0.0 and lam[i] / col[i] < step:
                    j, step = i, lam[i] / col[i]
            if j < 0:
                break
            for i in range(k):
                lam[i] -= step * col[i]
            lam[j] = 0.0
            tau += step
            _kernel_drop(low, fst, work, lam, in_work, k, j, rhs)
            k -= 1
            added = _kernel_add(ends, rows, work, lam, low, fst, col, in_work, worked, k,
                                t, singular, no_vfirst)
        if added != 1:
            status = 1
            break
        lam[k] = tau
        k += 1
        if _width(fst, k) > 2 * built + 8 * k:
            # W again, in rank order, into the spare factor (kept only if every row
            # still comes in: to rounding, an order can judge a row dependent)
            order = work[:k][np.argsort(rank[work[:k]], kind="mergesort")]
            vfirst[:] = cap
            m = 0
            for i in range(k):
                if _kernel_add(ends, rows, work2, lam2, low2, fst2, col, in2, worked, m,
                               order[i], singular, vfirst) != 1:
                    break
                m += 1
            for i in range(m):
                in2[work2[i]] = False
            if m == k:
                by_row = np.argsort(work[:k])  # the multipliers follow their rows
                by_row2 = np.argsort(work2[:k])
                for i in range(k):
                    lam2[by_row2[i]] = lam[by_row[i]]
                low, low2 = low2, low
                fst, fst2 = fst2, fst
                work, work2 = work2, work
                lam, lam2 = lam2, lam
            built = _width(fst, k)  # kept or not: not tried again until it widens as much
        progress = True
        while True:  # towards the optimum on W, keeping lam >= 0
            for i in range(k):
                rhs[i] = lack0[work[i]]
            _factor_solve(low, fst, k, rhs, s)
            alpha, j = 2.0, -1
            for i in range(k):
                if s[i] <= 0.0:
                    ratio = lam[i] / (lam[i] - s[i])
                    if ratio < alpha:
                        alpha, j = ratio, i
            if j < 0:
                for i in range(k):
                    lam[i] = s[i]
                break
            if work[j] == t and lam[j] == 0.0 and j == k - 1 and alpha == 0.0:
                progress = False  # the row just added would leave at once: rounding
                break
            for i in range(k):
                lam[i] += alpha * (s[i] - lam[i])
            lam[j] = 0.0
            for i in range(k - 1, -1, -1):
                if lam[i] <= 0.0 and s[i] <= 0.0:
                    _kernel_drop(low, fst, work, lam, in_work, k, i, col)
                    k -= 1
            if k == 0:
                break
        if not progress:
            break
    out = np.zeros((k, k))
    for i in range(k):
        for j in range(fst[i], i + 1):
            out[i, j] = low[i, j]
    return status, work[:k].copy(), lam[:k].copy(), out, worked


@numba.njit(cache=True, nogil=True)
def _binding_steps(ends: Any, rows: Any, work: Any, coef: Any, n: int) -> Any:
    """``(sum_W c_p0 (P g)_p, sum_W c_p1 (P g)_p)`` on the vehicles, side by side (N, 6)."""
    out = np.zeros((n, 6))
    for i in range(work.shape[0]):
        p = work[i]
        a, b = ends[p, 0], ends[p, 1]
        for r in range(2):
            for c in range(3):
                out[a, 3 * r + c] += coef[i, r] * rows[p, 6 + c]
                out[b, 3 * r + c] += coef[i, r] * rows[p, 9 + c]
    return out
