"""Quadrotor rigid-body and motor dynamics: pure functions, vectorised over vehicles.

State ``x`` has shape (N, 12), one row per vehicle, in the world NED frame::

    x[:, 0:3]   pos_ned_m        position
    x[:, 3:6]   vel_ned_m_s      velocity
    x[:, 6:9]   euler_rad        Z-Y-X Euler angles (roll phi, pitch theta, yaw psi)
    x[:, 9:12]  rates_frd_rad_s  body rates (p, q, r) in body FRD

Rotor speeds ``w`` have shape (N, 4) in rad/s. The equations are the Newton-Euler
model of seeds 002 and 003, written for NED/FRD (thrust acts along body -z), with
seed 001's linear drag::

    m a       = R(Theta) [0, 0, -U1]^T + m g e_z - K_lin (v - v_wind)     (seed 001/002)
    Theta_dot = W(Theta) omega                                             (full kinematics)
    I w_dot   = tau - omega x I omega - Jr omega x [0, 0, Omega_r]^T - l K_rot omega
    Omega_r   = w1 - w2 + w3 - w4                                          (seed 002)
    [U1..U4]  = M [w1^2 .. w4^2]                                           (seed 003 mixer)
    w_dot     = (w_cmd - w) / tau_m, w_cmd clipped to [w_min, w_max]       (motor lag)

The -omega x I omega term gives seed 002's body-rate coupling, e.g.
``Ix p_dot = q r (Iy - Iz) - Jr q Omega_r + U2``. Seed 001 writes the rotational drag
as ``phi_ddot = l/Ix (U2 - K4 phi_dot)``; as a torque that is ``l K4 p`` (yaw: ``K6 r``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from offboard.common.airframe import GRAVITY_M_S2, Airframe

__all__ = [
    "warm_up",
    "DynamicsParams",
    "derivative",
    "step",
    "rk4_into",
    "rotation_body_to_ned",
    "wrap_pi",
    "STATE_DIM",
]

STATE_DIM = 12
Array = NDArray[np.float64]
_RESIDUAL = np.array([1.0, -1.0, 1.0, -1.0])


@dataclass(frozen=True)
class DynamicsParams:
    """Airframe constants in the arrays the vectorised maths needs (built once)."""

    mass_kg: float
    inertia_kg_m2: Array  # (3,)
    rotor_inertia_kg_m2: float
    mixer: Array  # (4, 4)
    drag_lin_N_s_m: Array  # (3,)
    drag_rot_N_m_s: Array  # (3,), torque per rad/s
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    motor_time_constant_s: float
    drag_over_mass: Array  # (3,) K_lin / m
    inertia_diff: Array  # (3,) (Iy - Iz, Iz - Ix, Ix - Iy)
    inv_inertia: Array  # (3,) 1 / I
    mixer_inverse: Array  # (4, 4) [U1, U2, U3, U4] -> squared rotor speeds

    @property
    def packed(self) -> Array:
        """All constants in one flat vector, the compiled kernels' argument (cached)."""
        cached: Array | None = self.__dict__.get("_packed")
        if cached is None:
            cached = _packed(self)
            object.__setattr__(self, "_packed", cached)  # a cache of derived data only
        return cached

    @staticmethod
    def from_airframe(af: Airframe) -> "DynamicsParams":
        arm = af.arm_length_m
        k4, k5, k6 = af.drag_rot
        ix, iy, iz = af.inertia_kg_m2
        return DynamicsParams(
            mass_kg=af.mass_kg,
            inertia_kg_m2=np.array(af.inertia_kg_m2, dtype=float),
            rotor_inertia_kg_m2=af.rotor_inertia_kg_m2,
            mixer=af.mixer,
            drag_lin_N_s_m=np.array(af.drag_lin_N_s_m, dtype=float),
            drag_rot_N_m_s=np.array([arm * k4, arm * k5, k6], dtype=float),
            rotor_speed_min_rad_s=af.rotor_speed_min_rad_s,
            rotor_speed_max_rad_s=af.rotor_speed_max_rad_s,
            motor_time_constant_s=af.motor_time_constant_s,
            drag_over_mass=np.array(af.drag_lin_N_s_m, dtype=float) / af.mass_kg,
            inertia_diff=np.array([iy - iz, iz - ix, ix - iy]),
            inv_inertia=1.0 / np.array(af.inertia_kg_m2, dtype=float),
            mixer_inverse=np.asarray(np.linalg.inv(af.mixer), dtype=np.float64),
        )


def wrap_pi(angle_rad: Array) -> Array:
    """Wrap angles to [-pi, pi)."""
    return (angle_rad + np.pi) % (2.0 * np.pi) - np.pi


def rotation_body_to_ned(euler_rad: Array) -> Array:
    """(N, 3, 3) rotation matrices R(Theta) from body FRD to NED, Z-Y-X Euler order."""
    phi, theta, psi = euler_rad[:, 0], euler_rad[:, 1], euler_rad[:, 2]
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    r = np.empty((euler_rad.shape[0], 3, 3))
    r[:, 0, 0] = ct * cp
    r[:, 0, 1] = sf * st * cp - cf * sp
    r[:, 0, 2] = cf * st * cp + sf * sp
    r[:, 1, 0] = ct * sp
    r[:, 1, 1] = sf * st * sp + cf * cp
    r[:, 1, 2] = cf * st * sp - sf * cp
    r[:, 2, 0] = -st
    r[:, 2, 1] = sf * ct
    r[:, 2, 2] = cf * ct
    return r


def derivative(
    x: Array, w: Array, w_cmd: Array, p: DynamicsParams, wind_ned_m_s: Array
) -> tuple[Array, Array]:
    """Time derivatives (dx/dt (N, 12), dw/dt (N, 4)) of state and rotor speeds.

    ``w_cmd`` (N, 4) is the commanded rotor speed, already clipped to its limits;
    ``wind_ned_m_s`` is (N, 3).
    """
    dx = np.empty_like(x)
    dw = np.empty_like(w)
    _derivative_kernel(
        np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(w, dtype=np.float64),
        np.ascontiguousarray(w_cmd, dtype=np.float64), p.packed,
        np.ascontiguousarray(wind_ned_m_s, dtype=np.float64), dx, dw,
    )
    return dx, dw


def step(
    x: Array,
    w: Array,
    w_cmd: Array,
    p: DynamicsParams,
    dt_s: float,
    wind_ned_m_s: Array,
) -> tuple[Array, Array]:
    """One RK4 step of length ``dt_s``. Returns new (x, w); inputs are not modified.

    ``w_cmd`` is clipped to [0, w_max]; the idle floor ``w_min`` is the controller's
    business (a disarmed vehicle commands 0). Yaw is wrapped to [-pi, pi).
    """
    x_new = np.empty_like(x, dtype=np.float64)
    w_new = np.empty_like(w, dtype=np.float64)
    _rk4_kernel(
        np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(w, dtype=np.float64),
        np.ascontiguousarray(w_cmd, dtype=np.float64), p.packed, float(dt_s),
        np.ascontiguousarray(wind_ned_m_s, dtype=np.float64), x_new, w_new,
    )
    return x_new, w_new


def rk4_into(x: Array, w: Array, w_cmd: Array, p: DynamicsParams, dt_s: float,
             wind_ned_m_s: Array, x_out: Array, w_out: Array) -> None:
    """:func:`step` into caller-owned buffers: every array C-contiguous float64, ``wind``
    (N, 3), outputs distinct from inputs. For the simulator's inner loop, where the
    copies and allocations of :func:`step` would cost more than the maths."""
    _rk4_kernel(x, w, w_cmd, p.packed, dt_s, wind_ned_m_s, x_out, w_out)


# --------------------------------------------------------------------------- kernels
# The maths runs in one compiled kernel that loops over vehicles (numba): at 500 Hz
# with RK4 the per-call overhead of ~40 small numpy operations would otherwise
# dominate for fleets of 1-100 vehicles. Each vehicle's row is computed by the
# same code whatever N is, so a batch equals a per-vehicle loop.

_P_MASS, _P_JR, _P_TAU, _P_WMAX = 0, 1, 2, 3
_P_MIX = 4  # 16 entries, row-major
_P_DRAG = 20  # 3: K_lin / m
_P_IDIFF = 23  # 3: Iy - Iz, Iz - Ix, Ix - Iy
_P_INVI = 26  # 3: 1 / I
_P_KROT = 29  # 3: rotational drag torque per rad/s
_P_LEN = 32


def _packed(p: DynamicsParams) -> Array:
    v = np.empty(_P_LEN)
    v[_P_MASS] = p.mass_kg
    v[_P_JR] = p.rotor_inertia_kg_m2
    v[_P_TAU] = p.motor_time_constant_s
    v[_P_WMAX] = p.rotor_speed_max_rad_s
    v[_P_MIX:_P_MIX + 16] = p.mixer.ravel()
    v[_P_DRAG:_P_DRAG + 3] = p.drag_over_mass
    v[_P_IDIFF:_P_IDIFF + 3] = p.inertia_diff
    v[_P_INVI:_P_INVI + 3] = p.inv_inertia
    v[_P_KROT:_P_KROT + 3] = p.drag_rot_N_m_s
    return v


@numba.njit(cache=True, fastmath=False)
def _derivative_row(x: Array, w: Array, wc: Array, pv: Array, wind: Array,
                    dx: Array, dw: Array) -> None:  # pragma: no cover - compiled
    cf, sf = math.cos(x[6]), math.sin(x[6])
    ct, st = math.cos(x[7]), math.sin(x[7])
    cp, sp = math.cos(x[8]), math.sin(x[8])
    pr, qr, rr = x[9], x[10], x[11]
    w0, w1, w2, w3 = w[0] * w[0], w[1] * w[1], w[2] * w[2], w[3] * w[3]
    m = pv[_P_MIX:_P_MIX + 16]
    u1 = m[0] * w0 + m[1] * w1 + m[2] * w2 + m[3] * w3      # seed 003 mixer
    u2 = m[4] * w0 + m[5] * w1 + m[6] * w2 + m[7] * w3
    u3 = m[8] * w0 + m[9] * w1 + m[10] * w2 + m[11] * w3
    u4 = m[12] * w0 + m[13] * w1 + m[14] * w2 + m[15] * w3
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    k = -u1 / pv[_P_MASS]
    # m a = R(Theta) [0, 0, -U1] + m g e_z - K (v - v_wind)
    dx[3] = k * (cf * st * cp + sf * sp) - pv[_P_DRAG] * (x[3] - wind[0])
    dx[4] = k * (cf * st * sp - sf * cp) - pv[_P_DRAG + 1] * (x[4] - wind[1])
    dx[5] = k * (cf * ct) + GRAVITY_M_S2 - pv[_P_DRAG + 2] * (x[5] - wind[2])
    # Theta_dot = W(Theta) omega
    qs_rc = qr * sf + rr * cf
    dx[6] = pr + qs_rc * st / ct
    dx[7] = qr * cf - rr * sf
    dx[8] = qs_rc / ct
    # I omega_dot = tau - omega x I omega - Jr omega x [0, 0, Omega_r] - K_rot omega
    jr_or = pv[_P_JR] * (w[0] - w[1] + w[2] - w[3])
    dx[9] = (qr * rr * pv[_P_IDIFF] - jr_or * qr + u2 - pv[_P_KROT] * pr) * pv[_P_INVI]
    dx[10] = (pr * rr * pv[_P_IDIFF + 1] + jr_or * pr + u3 - pv[_P_KROT + 1] * qr) * pv[_P_INVI + 1]
    dx[11] = (pr * qr * pv[_P_IDIFF + 2] + u4 - pv[_P_KROT + 2] * rr) * pv[_P_INVI + 2]
    tau = pv[_P_TAU]
    for j in range(4):
        dw[j] = (wc[j] - w[j]) / tau


@numba.njit(cache=True)
def _derivative_kernel(x: Array, w: Array, wc: Array, pv: Array, wind: Array,
                       dx: Array, dw: Array) -> None:  # pragma: no cover - compiled
    for i in range(x.shape[0]):
        _derivative_row(x[i], w[i], wc[i], pv, wind[i], dx[i], dw[i])


@numba.njit(cache=True)
def rk4_row(xi: Array, wi: Array, w_cmd_i: Array, pv: Array, dt: float, wind_i: Array,
            x_out: Array, w_out: Array, scr: Array) -> None:  # pragma: no cover - compiled
    """One vehicle's RK4 step; ``scr`` is (11, 12) scratch. ``x_out``/``w_out`` may be
    ``xi``/``wi`` themselves: every stage is evaluated before the state is written."""
    wmax = pv[_P_WMAX]
    k1x, k2x, k3x, k4x, xs = scr[0], scr[1], scr[2], scr[3], scr[4]
    k1w, k2w, k3w, k4w = scr[5, :4], scr[6, :4], scr[7, :4], scr[8, :4]
    ws, wc = scr[9, :4], scr[10, :4]
    h = 0.5 * dt
    for j in range(4):
        wc[j] = min(max(w_cmd_i[j], 0.0), wmax)
    _derivative_row(xi, wi, wc, pv, wind_i, k1x, k1w)
    for j in range(12):
        xs[j] = xi[j] + h * k1x[j]
    for j in range(4):
        ws[j] = wi[j] + h * k1w[j]
    _derivative_row(xs, ws, wc, pv, wind_i, k2x, k2w)
    for j in range(12):
        xs[j] = xi[j] + h * k2x[j]
    for j in range(4):
        ws[j] = wi[j] + h * k2w[j]
    _derivative_row(xs, ws, wc, pv, wind_i, k3x, k3w)
    for j in range(12):
        xs[j] = xi[j] + dt * k3x[j]
    for j in range(4):
        ws[j] = wi[j] + dt * k3w[j]
    _derivative_row(xs, ws, wc, pv, wind_i, k4x, k4w)
    s = dt / 6.0
    for j in range(12):
        x_out[j] = xi[j] + s * (k1x[j] + 2.0 * (k2x[j] + k3x[j]) + k4x[j])
    for j in range(4):
        v = wi[j] + s * (k1w[j] + 2.0 * (k2w[j] + k3w[j]) + k4w[j])
        w_out[j] = min(max(v, 0.0), wmax)
    x_out[8] = (x_out[8] + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True)
def _rk4_kernel(x: Array, w: Array, w_cmd: Array, pv: Array, dt: float, wind: Array,
                x_out: Array, w_out: Array) -> None:  # pragma: no cover - compiled
    scr = np.empty((11, 12))
    for i in range(x.shape[0]):
        rk4_row(x[i], w[i], w_cmd[i], pv, dt, wind[i], x_out[i], w_out[i], scr)


def warm_up(p: DynamicsParams) -> None:
    """Compile (or load from cache) the kernels now, not in the middle of a flight."""
    x = np.zeros((1, 12))
    w = np.zeros((1, 4))
    step(x, w, w, p, 1e-3, np.zeros((1, 3)))
    derivative(x, w, w, p, np.zeros((1, 3)))
