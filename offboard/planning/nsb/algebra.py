"""The NSB task algebra of seed 002: pseudo-inverses, null-space projectors, the fusion of
priority-ordered tasks, and the saturation of the fused velocity. Pure functions of
arrays, vehicles on the leading axis (``(..., k, n)`` for stacked task Jacobians)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "RCOND",
    "pinv_task",
    "null_space_projector",
    "fuse_terms",
    "fuse",
    "saturate",
    "saturate_priority",
]

Array = NDArray[np.float64]
Task = tuple[Array, Array]  # (J (..., k, n), sigma_dot (..., k))

RCOND = 1e-6
"""Relative singular-value cut-off of the task pseudo-inverses (as ``np.linalg.pinv``)."""

_UP_NED = np.array([0.0, 0.0, -1.0])
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


def _pinv(J: Array, rcond: float) -> Array:
    """J^+ for a stack (..., k, n) -> (..., n, k); all-zero matrices get J^+ = 0 cheaply."""
    J = np.asarray(J, dtype=float)
    if J.shape[-2] == 0:
        return np.zeros(J.shape[:-2] + (J.shape[-1], 0))
    if J.ndim == 2:
        if J.shape == (3, 3) and np.array_equal(J, _EYE3):
            return _EYE3  # I^+ = I (the formation and goal tasks), no SVD
        return _pinv(J[None], rcond)[0]
    out = np.zeros(J.shape[:-2] + (J.shape[-1], J.shape[-2]))
    nz = np.any(J != 0.0, axis=(-2, -1))
    if nz.any():
        # J = U S V^T  ->  J^+ = V S^+ U^T, dropping s <= rcond * s_max (as np.linalg.pinv)
        u, s, vt = np.linalg.svd(J[nz], full_matrices=False)
        keep = s > rcond * s[:, :1]
        s_inv = np.divide(1.0, s, out=np.zeros_like(s), where=keep)
        out[nz] = np.swapaxes(vt, -1, -2) @ (s_inv[:, :, None] * np.swapaxes(u, -1, -2))
    return out


def pinv_task(J: Array, sigma_dot: Array, rcond: float = RCOND) -> Array:
    """Minimum-norm velocity of one task: ``v = J^+ sigma_dot`` (seed 002).

    ``J`` (..., k, n), ``sigma_dot`` (..., k) -> ``v`` (..., n). ``J^+`` is the SVD
    pseudo-inverse with singular values below ``rcond * s_max`` dropped, which equals
    ``J^T (J J^T)^-1`` when J has full row rank and is the least-squares solution otherwise.
    """
    return np.einsum("...nk,...k->...n", _pinv(J, rcond), np.asarray(sigma_dot, dtype=float))


def null_space_projector(J: Array, rcond: float = RCOND) -> Array:
    """``N(J) = I - J^+ J`` (..., n, n): orthogonal projector onto the null space of J."""
    J = np.asarray(J, dtype=float)
    return np.eye(J.shape[-1]) - _pinv(J, rcond) @ J


def _stack(a: Array, b: Array) -> Array:
    """Stack two task Jacobians row-wise, broadcasting their batch axes."""
    batch = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, batch + a.shape[-2:])
    b = np.broadcast_to(b, batch + b.shape[-2:])
    return np.concatenate([a, b], axis=-2)


def fuse_terms(
    tasks: Sequence[Task], rcond: float = RCOND, stacked: bool = False
) -> list[Array]:
    """The per-task contributions ``c_k`` of the NSB velocity, ``v_NSB = sum_k c_k``.

    ``tasks`` is priority-ordered (highest first), each ``(J_k (..., k_k, n),
    sigma_dot_k (..., k_k))``; batch axes broadcast. With ``v_k = J_k^+ sigma_dot_k``:

    * ``stacked=False`` (seed 002, nested):
      ``v = v_1 + N_1 [v_2 + N_2 [v_3 + ...]]``, i.e. ``c_k = N_1 N_2 ... N_{k-1} v_k``;
    * ``stacked=True`` (augmented projector):
      ``c_k = N([J_1; ...; J_{k-1}]) v_k``.

    Both give ``J_1 v = J_1 v_1`` (= ``sigma_dot_1`` for full row rank) because every
    ``c_k``, k > 1, lies in the null space of ``J_1``. They coincide when the projectors
    commute, e.g. when a task has ``J = I`` (the planner's formation task).
    """
    if not tasks:
        raise ValueError("fuse needs at least one task")
    terms: list[Array] = []
    proj: Array | None = None  # product N_1 ... N_{k-1} (nested) or N(stack) (stacked)
    j_stack: Array | None = None
    for J, sd in tasks:
        J = np.asarray(J, dtype=float)
        Jp = _pinv(J, rcond)
        v = np.einsum("...nk,...k->...n", Jp, np.asarray(sd, dtype=float))  # v_k = J_k^+ s_k
        terms.append(v if proj is None else np.einsum("...ij,...j->...i", proj, v))
        if stacked:
            j_stack = J if j_stack is None else _stack(j_stack, J)
            proj = null_space_projector(j_stack, rcond)  # N([J_1; ...; J_k])
        else:
            n_k = np.eye(J.shape[-1]) - Jp @ J  # N_k = I - J_k^+ J_k
            proj = n_k if proj is None else proj @ n_k
    return terms


def fuse(tasks: Sequence[Task], rcond: float = RCOND, stacked: bool = False) -> Array:
    """NSB velocity ``v = v_1 + N_1 [v_2 + N_2 v_3]`` (seed 002), generalised to any
    number of priority-ordered tasks; see :func:`fuse_terms`. Returns (..., n)."""
    terms = fuse_terms(tasks, rcond, stacked)
    out = terms[0]
    for c in terms[1:]:
        out = out + c
    return out


# --------------------------------------------------------------------------- saturation


def saturate(vel_ned_m_s: Array, v_max_m_s: float) -> Array:
    """Scale each velocity (..., 3) down to at most ``v_max``, keeping its direction."""
    v = np.asarray(vel_ned_m_s, dtype=float)
    speed = np.sqrt(np.einsum("...i,...i->...", v, v))
    scale = np.minimum(1.0, v_max_m_s / np.maximum(speed, 1e-300))
    return v * scale[..., None]


def saturate_priority(v1: Array, v_rest: Array, v_max_m_s: float) -> Array:
    """Priority-preserving saturation ``v = s_1 v_1 + a v_rest`` (not in the seed).

    ``v_1`` is kept whole if ``|v_1| <= v_max`` (else scaled to ``v_max``) and only the
    null-space part ``v_rest`` (orthogonal to ``v_1``) is shrunk to fit:
    ``a = min(1, sqrt(v_max^2 - |s_1 v_1|^2) / |v_rest|)``; so ``J_1 v = sigma_dot_1``
    survives saturation whenever ``|v_1| <= v_max``.
    """
    v1s = saturate(v1, v_max_m_s)
    room = np.sqrt(np.maximum(v_max_m_s**2 - np.einsum("...i,...i->...", v1s, v1s), 0.0))
    rest = np.sqrt(np.einsum("...i,...i->...", v_rest, v_rest))
    a = np.minimum(1.0, room / np.maximum(rest, 1e-300))
    return v1s + v_rest * a[..., None]

