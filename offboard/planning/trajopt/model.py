"""The quadrotor model the trajectory optimiser plans on: the simulator's 12 states,
with the four inputs U1..U4 taken directly (no motor lag).

State (12,) in the simulator's order, world NED and body FRD::

    x[0:3]   pos_ned_m        x[3:6]   vel_ned_m_s
    x[6:9]   euler_rad        Z-Y-X (roll phi, pitch theta, yaw psi)
    x[9:12]  rates_frd_rad_s  body rates (p, q, r)

Input (4,): U1 collective thrust (N, along body -z), U2..U4 body torques (N m). The
equations are those of ``sitl_sim/dynamics.py`` (seeds 001-003 in NED), with the rotor
speeds replaced by the inputs they produce::

    p_dot     = v
    m v_dot   = R(Theta) [0, 0, -U1]^T + m g e_z - K_lin v               (seed 001 drag)
    Theta_dot = W(Theta) omega                                            (full kinematics)
    I w_dot   = [U2, U3, U4]^T - omega x I omega - K_rot omega

Seed 003 writes ``p_dot = l U2 / Ixx + q r (Iyy - Izz) / Ixx``; its own mixer already
carries the arm length in U2 (``U2 = kF l (w4^2 - w2^2)``), so the torque is U2 itself, as
the simulator has it. The rotor's gyroscopic term (``Jr omega x Omega_r``) is left out: it
needs each rotor's speed, which the seeds' input bounds do not keep real; the simulator
keeps it, and its controller absorbs it. Seed 003 neglects drag (``drag=False``).

The same expression serves the NLP (CasADi SX, exact derivatives) and the verification
(evaluated by numpy on many points at once).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from offboard.common.airframe import GRAVITY_M_S2, Airframe

__all__ = ["NX", "NU", "QuadModel", "POS", "VEL", "ATT", "RATES"]

Array = NDArray[np.float64]
NX, NU = 12, 4
POS, VEL, ATT, RATES = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


def _rows(*rows: Array) -> tuple[Array, ...]:
    return rows


@dataclass(frozen=True)
class QuadModel:
    """Constants of the planning model (SI units)."""

    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    drag_lin_N_s_m: tuple[float, float, float]  # K1..K3
    drag_rot_N_m_s: tuple[float, float, float]  # torque per rad/s: l K4, l K5, K6

    @staticmethod
    def from_airframe(af: Airframe, drag: bool = True) -> "QuadModel":
        """The airframe's constants, as ``DynamicsParams.from_airframe`` reads them."""
        arm = af.arm_length_m
        k4, k5, k6 = af.drag_rot
        zero = (0.0, 0.0, 0.0)
        return QuadModel(af.mass_kg, af.inertia_kg_m2,
                         af.drag_lin_N_s_m if drag else zero,
                         (arm * k4, arm * k5, k6) if drag else zero)

    @property
    def hover_thrust_N(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """dx/dt (12,) of state ``x`` (12,) and input ``u`` (4,), symbolic."""
        return self._xdot(x, u, ca.cos, ca.sin, ca.vertcat)

    def _xdot(self, x: Any, u: Any, cos: Any, sin: Any, stack: Any) -> Any:
        """The equations, on CasADi's or numpy's functions: ``x[i]`` is state i (a
        scalar, or a row of many points)."""
        m = self.mass_kg
        ix, iy, iz = self.inertia_kg_m2
        kx, ky, kz = self.drag_lin_N_s_m
        kp, kq, kr = self.drag_rot_N_m_s
        vx, vy, vz = x[3], x[4], x[5]
        phi, theta, psi = x[6], x[7], x[8]
        p, q, r = x[9], x[10], x[11]
        cf, sf = cos(phi), sin(phi)
        ct, st = cos(theta), sin(theta)
        cp, sp = cos(psi), sin(psi)
        a = -u[0] / m  # thrust along body -z
        qs_rc = q * sf + r * cf
        return stack(
            vx, vy, vz,
            a * (cf * st * cp + sf * sp) - kx / m * vx,  # R(Theta)[:, 2] (-U1 / m) ...
            a * (cf * st * sp - sf * cp) - ky / m * vy,
            a * (cf * ct) + GRAVITY_M_S2 - kz / m * vz,  # ... + g e_z - K v / m
            p + qs_rc * st / ct,  # W(Theta) omega
            q * cf - r * sf,
            qs_rc / ct,
            (q * r * (iy - iz) + u[1] - kp * p) / ix,  # I w_dot = tau - w x I w - K w
            (p * r * (iz - ix) + u[2] - kq * q) / iy,
            (p * q * (ix - iy) + u[3] - kr * r) / iz,
        )

    @cached_property
    def function(self) -> ca.Function:
        """``f(x (12,), u (4,)) -> xdot (12,)`` as a CasADi function of SX expressions."""
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        return ca.Function("quad_xdot", [x, u], [self.xdot(x, u)], ["x", "u"], ["xdot"])

    def xdot_np(self, x: Array, u: Array) -> Array:
        """Numeric dx/dt of many points: ``x`` (K, 12), ``u`` (K, 4) -> (K, 12)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        u = np.atleast_2d(np.asarray(u, dtype=float))
        if x.shape[0] == 0:
            return np.zeros((0, NX))
        return np.stack(self._xdot(x.T, u.T, np.cos, np.sin, _rows), axis=1)
