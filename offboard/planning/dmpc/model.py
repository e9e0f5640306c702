"""Seed 000's linearised quadrotor and its prediction matrices.

The state is seed 000's ``s = [x, vx, y, vy, z, vz, phi, p, theta, q, psi, r]`` (its
frame: x, y level, z up) and the input ``u = [u_z, u_phi, u_theta, u_psi]`` (collective
thrust per unit mass, and the angular accelerations). With the small-angle assumption,
high-order terms dropped and ``u_z = g`` in the horizontal motion, equation (1) becomes
(equations 2-3)::

    x' = vx    vx' =  g theta      phi'   = p    p' = u_phi
    y' = vy    vy' = -g phi        theta' = q    q' = u_theta
    z' = vz    vz' =  u_z - g      psi'   = r    r' = u_psi

``s' = Abar s + Bbar u + Cbar``, discretised as ``A = I + Abar dt``, ``B = Bbar dt``,
``C = Cbar dt`` (equations 4-5). Over N steps (equations 6-9) the stacked states
``S = [s(k+1); ...; s(k+N)]`` are ``S = E s(k) + F U + G`` with ``U = [u(k); ...;
u(k+N-1)]``, ``E = [A; A^2; ...; A^N]``, ``F`` block lower-triangular with ``A^(i-j) B``
and ``G = [I; A + I; ...; A^(N-1) + ... + I] C``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["NX", "NU", "IX", "IU", "LinearModel", "linear_model", "prediction_matrices",
           "simulate"]

Array = NDArray[np.float64]

NX, NU = 12, 4
# state and input indices
IX = {"x": 0, "vx": 1, "y": 2, "vy": 3, "z": 4, "vz": 5, "phi": 6, "p": 7, "theta": 8,
      "q": 9, "psi": 10, "r": 11}
IU = {"uz": 0, "uphi": 1, "utheta": 2, "upsi": 3}
POS = np.array([0, 2, 4])
VEL = np.array([1, 3, 5])
ATT = np.array([6, 8, 10])


@dataclass(frozen=True)
class LinearModel:
    """The discrete model ``s(k+1) = A s(k) + B u(k) + C`` at step ``dt_s``."""

    A: Array  # (12, 12)
    B: Array  # (12, 4)
    C: Array  # (12,)
    dt_s: float
    g: float


def continuous(g: float = 9.81) -> tuple[Array, Array, Array]:
    """Seed 000's ``Abar``, ``Bbar``, ``Cbar`` (equation 3)."""
    Ab = np.zeros((NX, NX))
    Bb = np.zeros((NX, NU))
    Cb = np.zeros(NX)
    for pos, vel in ((0, 1), (2, 3), (4, 5), (6, 7), (8, 9), (10, 11)):
        Ab[pos, vel] = 1.0
    Ab[1, 8] = g  # vx' = g theta
    Ab[3, 6] = -g  # vy' = -g phi
    Bb[5, 0] = 1.0  # vz' = u_z - g
    Bb[7, 1] = 1.0
    Bb[9, 2] = 1.0
    Bb[11, 3] = 1.0
    Cb[5] = -g
    return Ab, Bb, Cb


def linear_model(dt_s: float, g: float = 9.81) -> LinearModel:
    """Equation 5: the forward-Euler discretisation of :func:`continuous`."""
    Ab, Bb, Cb = continuous(g)
    return LinearModel(np.eye(NX) + Ab * dt_s, Bb * dt_s, Cb * dt_s, dt_s, g)


def prediction_matrices(m: LinearModel, n: int) -> tuple[Array, Array, Array]:
    """``E`` (12N, 12), ``F`` (12N, 4N), ``G`` (12N,) of equation 9."""
    E = np.zeros((NX * n, NX))
    F = np.zeros((NX * n, NU * n))
    G = np.zeros(NX * n)
    powers = [np.eye(NX)]
    for _ in range(n):
        powers.append(powers[-1] @ m.A)
    acc = np.zeros(NX)
    for i in range(n):
        E[NX * i:NX * (i + 1)] = powers[i + 1]
        acc = m.A @ acc + m.C  # (A^i + ... + I) C
        G[NX * i:NX * (i + 1)] = acc
        for j in range(i + 1):
            F[NX * i:NX * (i + 1), NU * j:NU * (j + 1)] = powers[i - j] @ m.B
    return E, F, G


def simulate(m: LinearModel, s0: Array, u: Array) -> Array:
    """(N, 12) states ``s(1..N)`` from ``s0`` under inputs ``u`` (N, 4), step by step."""
    s = np.asarray(s0, dtype=float).copy()
    out = np.zeros((len(u), NX))
    for k, uk in enumerate(np.asarray(u, dtype=float)):
        s = m.A @ s + m.B @ uk + m.C
        out[k] = s
    return out
