"""Cascaded multicopter controller: pure functions of state, setpoint and controller state.

The cascade is seed 002's, with PX4's structure around it::

    position P  ->  velocity PID  ->  accelerations (U_x, U_y, U_z)
      -> thrust U1 and desired roll/pitch (seed 002 eqs. 7-8, written for NED)
      -> attitude P (PX4's law: tilt first, yaw about the thrust axis)  ->  body rates
      ->  rate PID  ->  torques  ->  mixer

Everything is vectorised over vehicles: arrays have the vehicle on axis 0.
Setpoints use NaN for "not controlled", as MAVLink's SET_POSITION_TARGET does
after type_mask is applied: an axis whose position is NaN is velocity controlled;
a NaN yaw means the yaw rate setpoint is flown instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numba
import numpy as np
from numpy.typing import NDArray

from offboard.common.airframe import GRAVITY_M_S2
from sitl_sim.dynamics import DynamicsParams

__all__ = ["Gains", "Setpoint", "ControllerState", "ControlOutput", "control", "hover_setpoint",
           "control_row", "pack_gains", "pack_control_params", "SP_WIDTH", "SP_YAW",
           "SP_YAW_RATE", "CS_WIDTH", "CS_INIT"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Gains:
    """Controller gains and limits, PX4 MPC_*/MC_* in spirit. SI units, radians."""

    pos_p_xy: float = 0.95
    pos_p_z: float = 1.0
    vel_p_xy: float = 1.8
    vel_i_xy: float = 0.4
    vel_d_xy: float = 0.2
    vel_p_z: float = 4.0
    vel_i_z: float = 2.0
    vel_d_z: float = 0.0
    vel_int_limit_m_s2: float = 3.0
    vel_max_xy_m_s: float = 12.0
    vel_max_up_m_s: float = 3.0
    vel_max_down_m_s: float = 1.5
    tilt_max_rad: float = np.deg2rad(35.0)
    att_p_rp: float = 6.5
    att_p_yaw: float = 2.8
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT: roll/pitch first, yaw after (see _attitude_rates)
    rate_max_rp_rad_s: float = np.deg2rad(220.0)
    rate_max_yaw_rad_s: float = np.deg2rad(200.0)
    rate_p: tuple[float, float, float] = (18.0, 18.0, 12.0)
    rate_i: tuple[float, float, float] = (6.0, 6.0, 10.0)
    rate_d: tuple[float, float, float] = (0.25, 0.25, 0.0)
    rate_int_limit_rad_s2: float = 10.0
    min_vertical_accel_g: float = 0.15  # lowest collective, as a fraction of g


@dataclass(frozen=True)
class Setpoint:
    """Per-vehicle setpoints, (N, 3) or (N,), NED frame; NaN = not controlled."""

    pos_ned_m: Array
    vel_ned_m_s: Array
    acc_ned_m_s2: Array
    yaw_rad: Array
    yaw_rate_rad_s: Array


def hover_setpoint(pos_ned_m: Array, yaw_rad: Array) -> Setpoint:
    n = pos_ned_m.shape[0]
    return Setpoint(
        pos_ned_m=pos_ned_m.copy(),
        vel_ned_m_s=np.full((n, 3), np.nan),
        acc_ned_m_s2=np.full((n, 3), np.nan),
        yaw_rad=yaw_rad.copy(),
        yaw_rate_rad_s=np.full(n, np.nan),
    )


@dataclass(frozen=True)
class ControllerState:
    """Integrators and the previous measurements used by the derivative terms."""

    vel_int: Array  # (N, 3) m/s^2
    rate_int: Array  # (N, 3) rad/s^2
    prev_vel_ned_m_s: Array  # (N, 3)
    prev_rates_rad_s: Array  # (N, 3)
    initialised: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @staticmethod
    def zeros(n: int) -> "ControllerState":
        return ControllerState(
            vel_int=np.zeros((n, 3)),
            rate_int=np.zeros((n, 3)),
            prev_vel_ned_m_s=np.zeros((n, 3)),
            prev_rates_rad_s=np.zeros((n, 3)),
            initialised=np.zeros(n, dtype=bool),
        )

    def reset(self, mask: NDArray[np.bool_]) -> "ControllerState":
        """Zero the integrators of the vehicles in ``mask`` (e.g. on arming)."""
        keep = ~mask[:, None]
        return replace(
            self,
            vel_int=self.vel_int * keep,
            rate_int=self.rate_int * keep,
            initialised=self.initialised & ~mask,
        )


@dataclass(frozen=True)
class ControlOutput:
    rotor_cmd_rad_s: Array  # (N, 4)
    thrust_N: Array  # (N,) commanded collective
    vel_sp_ned_m_s: Array  # (N, 3) after the position loop and limits
    acc_sp_ned_m_s2: Array  # (N, 3) after the tilt/thrust limits
    att_sp_rad: Array  # (N, 3) roll, pitch, yaw setpoint
    motor_saturated: NDArray[np.bool_]  # (N,)


# --------------------------------------------------------------------------- gains, packed
_G_POS_P_XY, _G_POS_P_Z = 0, 1
_G_VEL_P_XY, _G_VEL_I_XY, _G_VEL_D_XY = 2, 3, 4
_G_VEL_P_Z, _G_VEL_I_Z, _G_VEL_D_Z = 5, 6, 7
_G_VEL_INT_LIM, _G_VMAX_XY, _G_VMAX_UP, _G_VMAX_DN = 8, 9, 10, 11
_G_TAN_TILT, _G_ATT_P_RP, _G_ATT_P_YAW = 12, 13, 14
_G_RATE_MAX_RP, _G_RATE_MAX_YAW = 15, 16
_G_RATE_P, _G_RATE_I, _G_RATE_D = 17, 20, 23  # 3 each
_G_RATE_INT_LIM, _G_MIN_VERT, _G_YAW_W = 26, 27, 28
_G_LEN = 29

_Q_MASS, _Q_A_MAX, _Q_LO, _Q_HI = 0, 1, 2, 3
_Q_INERTIA = 4  # 3
_Q_INV = 7  # 16, mixer inverse row-major
_Q_LEN = 23

# Packed per-vehicle rows the simulator keeps for the kernel: setpoints
# [pos(3), vel(3), acc(3), yaw, yaw_rate] and controller state
# [vel_int(3), rate_int(3), prev_vel(3), prev_rates(3), initialised].
SP_WIDTH, SP_YAW, SP_YAW_RATE = 11, 9, 10
CS_WIDTH, CS_INIT = 13, 12


def pack_gains(g: Gains) -> Array:
    """The gains as the compiled kernel's vector."""
    v = np.empty(_G_LEN)
    v[_G_POS_P_XY], v[_G_POS_P_Z] = g.pos_p_xy, g.pos_p_z
    v[_G_VEL_P_XY], v[_G_VEL_I_XY], v[_G_VEL_D_XY] = g.vel_p_xy, g.vel_i_xy, g.vel_d_xy
    v[_G_VEL_P_Z], v[_G_VEL_I_Z], v[_G_VEL_D_Z] = g.vel_p_z, g.vel_i_z, g.vel_d_z
    v[_G_VEL_INT_LIM] = g.vel_int_limit_m_s2
    v[_G_VMAX_XY], v[_G_VMAX_UP], v[_G_VMAX_DN] = (g.vel_max_xy_m_s, g.vel_max_up_m_s,
                                                   g.vel_max_down_m_s)
    v[_G_TAN_TILT] = np.tan(g.tilt_max_rad)
    v[_G_ATT_P_RP], v[_G_ATT_P_YAW] = g.att_p_rp, g.att_p_yaw
    v[_G_RATE_MAX_RP], v[_G_RATE_MAX_YAW] = g.rate_max_rp_rad_s, g.rate_max_yaw_rad_s
    v[_G_RATE_P:_G_RATE_P + 3] = g.rate_p
    v[_G_RATE_I:_G_RATE_I + 3] = g.rate_i
    v[_G_RATE_D:_G_RATE_D + 3] = g.rate_d
    v[_G_RATE_INT_LIM] = g.rate_int_limit_rad_s2
    v[_G_MIN_VERT] = g.min_vertical_accel_g * GRAVITY_M_S2
    v[_G_YAW_W] = min(max(g.yaw_weight, 0.0), 1.0)
    return v


def pack_control_params(p: DynamicsParams) -> Array:
    """The airframe constants the controller needs, as the compiled kernel's vector."""
    v = np.empty(_Q_LEN)
    v[_Q_MASS] = p.mass_kg
    v[_Q_A_MAX] = 4.0 * p.mixer[0, 0] * p.rotor_speed_max_rad_s**2 / p.mass_kg  # THR_MAX = 1
    v[_Q_LO] = p.rotor_speed_min_rad_s**2
    v[_Q_HI] = p.rotor_speed_max_rad_s**2
    v[_Q_INERTIA:_Q_INERTIA + 3] = p.inertia_kg_m2
    v[_Q_INV:_Q_INV + 16] = p.mixer_inverse.ravel()
    return v


_PACK_CACHE: dict[int, tuple[object, object, Array, Array]] = {}


def _packed(g: Gains, p: DynamicsParams) -> tuple[Array, Array]:
    """The gains and airframe constants as the kernel's vectors, built once per pair."""
    key = id(g) ^ (id(p) << 1)
    hit = _PACK_CACHE.get(key)
    if hit is not None and hit[0] is g and hit[1] is p:
        return hit[2], hit[3]
    gv, pv = pack_gains(g), pack_control_params(p)
    if len(_PACK_CACHE) > 64:
        _PACK_CACHE.clear()
    _PACK_CACHE[key] = (g, p, gv, pv)
    return gv, pv


def control(
    x: Array,
    sp: Setpoint,
    cs: ControllerState,
    g: Gains,
    p: DynamicsParams,
    dt_s: float,
) -> tuple[ControlOutput, ControllerState]:
    """One controller tick for all vehicles. ``x`` is the (N, 12) state of dynamics.py.

    The maths is one compiled kernel looping over vehicles (:func:`_control_row`), for
    the same reason as the dynamics: at 250 Hz the ~150 small numpy operations of the
    cascade would cost more than the physics.
    """
    n = x.shape[0]
    init = cs.initialised if cs.initialised.shape == (n,) else np.zeros(n, dtype=bool)
    gv, pv = _packed(g, p)
    rotor = np.empty((n, 4))
    thrust = np.empty(n)
    vel_sp = np.empty((n, 3))
    acc_lim = np.empty((n, 3))
    att_sp = np.empty((n, 3))
    sat = np.empty(n, dtype=np.bool_)
    vel_int = np.empty((n, 3))
    rate_int = np.empty((n, 3))
    f64 = np.float64
    _control_kernel(
        np.ascontiguousarray(x, dtype=f64), np.ascontiguousarray(sp.pos_ned_m, dtype=f64),
        np.ascontiguousarray(sp.vel_ned_m_s, dtype=f64),
        np.ascontiguousarray(sp.acc_ned_m_s2, dtype=f64),
        np.ascontiguousarray(sp.yaw_rad, dtype=f64),
        np.ascontiguousarray(sp.yaw_rate_rad_s, dtype=f64),
        np.ascontiguousarray(cs.vel_int, dtype=f64), np.ascontiguousarray(cs.rate_int, dtype=f64),
        np.ascontiguousarray(cs.prev_vel_ned_m_s, dtype=f64),
        np.ascontiguousarray(cs.prev_rates_rad_s, dtype=f64), np.ascontiguousarray(init),
        gv, pv, float(dt_s), rotor, thrust, vel_sp, acc_lim, att_sp, sat, vel_int, rate_int)
    out = ControlOutput(rotor_cmd_rad_s=rotor, thrust_N=thrust, vel_sp_ned_m_s=vel_sp,
                        acc_sp_ned_m_s2=acc_lim, att_sp_rad=att_sp, motor_saturated=sat)
    new_cs = ControllerState(vel_int=vel_int, rate_int=rate_int,
                             prev_vel_ned_m_s=x[:, 3:6].copy(),
                             prev_rates_rad_s=x[:, 9:12].copy(),
                             initialised=np.ones(n, dtype=bool))
    return out, new_cs


@numba.njit(cache=True)
def control_row(x: Array, sp_pos: Array, sp_vel: Array, sp_acc: Array, sp_yaw: float,
                 sp_yaw_rate: float, vel_int: Array, rate_int: Array, prev_vel: Array,
                 prev_rates: Array, init: bool, gv: Array, pv: Array, dt: float,
                 rotor: Array, vel_sp_out: Array, acc_lim: Array, att_sp: Array,
                 new_vint: Array, new_rint: Array) -> tuple[float, bool]:  # pragma: no cover
    """One vehicle's cascade; returns (thrust N, motor saturated). See the module doc."""
    g0 = GRAVITY_M_S2
    phi, theta, psi = x[6], x[7], x[8]
    vel_sp = np.empty(3)
    active = np.empty(3, dtype=np.bool_)
    e_v = np.empty(3)
    acc_sp = np.empty(3)
    # --- position P: v_sp = Kp (p_sp - p) + v_ff ------------------------------------
    for k in range(3):
        pe = sp_pos[k] - x[k]
        kp = gv[_G_POS_P_XY] if k < 2 else gv[_G_POS_P_Z]
        pos_term = pe * kp if math.isfinite(pe) else 0.0
        vff = sp_vel[k] if math.isfinite(sp_vel[k]) else 0.0
        vel_sp[k] = pos_term + vff
        active[k] = math.isfinite(sp_pos[k]) or math.isfinite(sp_vel[k])
    # speed limits: horizontal norm, then up/down
    vxy = math.hypot(vel_sp[0], vel_sp[1])
    if vxy > gv[_G_VMAX_XY]:
        sc = gv[_G_VMAX_XY] / max(vxy, 1e-9)
        vel_sp[0] *= sc
        vel_sp[1] *= sc
    vel_sp[2] = min(max(vel_sp[2], -gv[_G_VMAX_UP]), gv[_G_VMAX_DN])
    # --- velocity PID: U_v = Kp e + Ki int(e) - Kd dv/dt (derivative on measurement) ---
    for k in range(3):
        xy = k < 2
        kp_v = gv[_G_VEL_P_XY] if xy else gv[_G_VEL_P_Z]
        kd_v = gv[_G_VEL_D_XY] if xy else gv[_G_VEL_D_Z]
        pv_k = prev_vel[k] if init else x[3 + k]
        e_v[k] = vel_sp[k] - x[3 + k] if active[k] else 0.0
        dv = (x[3 + k] - pv_k) / dt
        acc_sp[k] = kp_v * e_v[k] + vel_int[k] - (kd_v * dv if active[k] else 0.0)
        acc_sp[k] += sp_acc[k] if math.isfinite(sp_acc[k]) else 0.0
    # --- thrust and tilt limits (vertical has priority) -----------------------------
    a_max = pv[_Q_A_MAX]
    vert = g0 - acc_sp[2]  # upward specific force needed
    vert_lim = min(max(vert, gv[_G_MIN_VERT]), a_max)
    sat_v = vert_lim != vert
    ah0, ah1 = acc_sp[0], acc_sp[1]
    ah_norm = math.hypot(ah0, ah1)
    ah_max = min(vert_lim * gv[_G_TAN_TILT], math.sqrt(max(a_max * a_max - vert_lim * vert_lim,
                                                           0.0)))
    sat_h = ah_norm > ah_max
    if sat_h:
        hs = ah_max / max(ah_norm, 1e-9)
        ah0 *= hs
        ah1 *= hs
    acc_lim[0], acc_lim[1], acc_lim[2] = ah0, ah1, g0 - vert_lim
    # anti-windup: integrate only while the output is not saturated in that direction
    for k in range(3):
        ki = gv[_G_VEL_I_XY] if k < 2 else gv[_G_VEL_I_Z]
        ok = (not sat_h if k < 2 else not sat_v) and active[k]
        vi = vel_int[k] + ki * e_v[k] * dt if ok else vel_int[k]
        lim = gv[_G_VEL_INT_LIM]
        new_vint[k] = min(max(vi, -lim), lim)
    # --- seed 002 eqs. 7-8 in NED: thrust and desired roll/pitch ----------------------
    #   theta_d = atan(-(a_N cos psi + a_E sin psi) / (g - a_D))
    #   phi_d   = atan(cos theta_d (-a_N sin psi + a_E cos psi) / (g - a_D))
    #   U1      = m (g - a_D) / (cos phi_d cos theta_d)
    yaw_sp = sp_yaw if math.isfinite(sp_yaw) else psi
    cpsi, spsi = math.cos(psi), math.sin(psi)
    theta_d = math.atan(-(ah0 * cpsi + ah1 * spsi) / vert_lim)
    phi_d = math.atan(math.cos(theta_d) * (-ah0 * spsi + ah1 * cpsi) / vert_lim)
    thrust = pv[_Q_MASS] * vert_lim / (math.cos(phi_d) * math.cos(theta_d))
    # --- attitude P, PX4's law: tilt first, then yaw about the thrust axis ------------
    rs = np.empty(3)
    _attitude_rates(phi, theta, psi, ah0, ah1, vert_lim, yaw_sp, sp_yaw_rate,
                    math.isfinite(sp_yaw), gv, rs)
    # --- rate PID -> angular acceleration -> torque (with gyroscopic feed-forward) ----
    e_r = np.empty(3)
    torque = np.empty(3)
    p_, q_, r_ = x[9], x[10], x[11]
    ii = pv[_Q_INERTIA:_Q_INERTIA + 3]
    for k in range(3):
        pr_k = prev_rates[k] if init else x[9 + k]
        e_r[k] = rs[k] - x[9 + k]
        d_rate = (x[9 + k] - pr_k) / dt
        alpha = gv[_G_RATE_P + k] * e_r[k] + rate_int[k] - gv[_G_RATE_D + k] * d_rate
        torque[k] = alpha * ii[k]
    # + omega x (I omega)
    torque[0] += q_ * (r_ * ii[2]) - r_ * (q_ * ii[1])
    torque[1] += r_ * (p_ * ii[0]) - p_ * (r_ * ii[2])
    torque[2] += p_ * (q_ * ii[1]) - q_ * (p_ * ii[0])
    # --- mixer with saturation priority: roll/pitch > collective > yaw ----------------
    saturated = _allocate_row(thrust, torque, pv, rotor)
    for k in range(3):
        ri = rate_int[k] if saturated else rate_int[k] + gv[_G_RATE_I + k] * e_r[k] * dt
        lim = gv[_G_RATE_INT_LIM]
        new_rint[k] = min(max(ri, -lim), lim)
    for k in range(3):
        vel_sp_out[k] = vel_sp[k] if active[k] else np.nan
    att_sp[0], att_sp[1], att_sp[2] = phi_d, theta_d, yaw_sp
    return thrust, saturated


@numba.njit(cache=True)
def _quat(phi: float, theta: float, psi: float) -> Array:  # pragma: no cover - compiled
    """The unit quaternion (w, x, y, z) of ZYX Euler angles (body to NED)."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@numba.njit(cache=True)
def _qmul(a: Array, b: Array) -> Array:  # pragma: no cover - compiled
    return np.array([a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                     a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                     a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                     a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]])


@numba.njit(cache=True)
def _qconj(a: Array) -> Array:  # pragma: no cover - compiled
    return np.array([a[0], -a[1], -a[2], -a[3]])


@numba.njit(cache=True)
def _body_z(q: Array) -> Array:  # pragma: no cover - compiled
    """The body z axis (thrust axis, down) in NED: the rotation matrix's third column."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return np.array([2.0 * (x * z + w * y), 2.0 * (y * z - w * x),
                     w * w - x * x - y * y + z * z])


@numba.njit(cache=True)
def _attitude_rates(phi: float, theta: float, psi: float, ah0: float, ah1: float,
                    vert: float, yaw_sp: float, yaw_rate_sp: float, yaw_controlled: bool, gv: Array,
                    rs: Array) -> None:  # pragma: no cover - compiled
    """Body-rate setpoints ``rs`` (3,) from the attitude error, as PX4's AttitudeControl.

    The reduced attitude (the shortest rotation that brings the thrust axis onto the
    desired one) is corrected fully; the yaw left over, about the thrust axis, only by
    ``yaw_weight`` of it, with the yaw gain divided by the weight so that a small yaw
    error is corrected at MC_YAW_P. A yaw step thus turns the vehicle about its thrust
    axis and never takes tilt from the velocity loop. With no yaw setpoint the yaw
    rate setpoint is fed forward about the world's vertical. ``ah0, ah1, vert``: the
    horizontal acceleration and the upward specific force the thrust must give."""
    q = _quat(phi, theta, psi)
    yaw = yaw_sp if yaw_controlled else psi
    cy, sy = math.cos(yaw), math.sin(yaw)
    theta_d = math.atan(-(ah0 * cy + ah1 * sy) / vert)  # the tilt for that thrust at yaw
    phi_d = math.atan(math.cos(theta_d) * (-ah0 * sy + ah1 * cy) / vert)
    qd = _quat(phi_d, theta_d, yaw)
    ez = _body_z(q)
    ezd = _body_z(qd)
    # the shortest rotation from ez to ezd (world frame), applied to q
    c0 = ez[1] * ezd[2] - ez[2] * ezd[1]
    c1 = ez[2] * ezd[0] - ez[0] * ezd[2]
    c2 = ez[0] * ezd[1] - ez[1] * ezd[0]
    dot = ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]
    red = np.array([1.0 + dot, c0, c1, c2])
    norm = math.sqrt(red[0] ** 2 + red[1] ** 2 + red[2] ** 2 + red[3] ** 2)
    if norm < 1e-6 or abs(red[1] / norm) > 1.0 - 1e-5 or abs(red[2] / norm) > 1.0 - 1e-5:
        qd_red = qd  # opposite thrust axes: the full attitude
    else:
        qd_red = _qmul(red / norm, q)
    mix = _qmul(_qconj(qd_red), qd)
    if mix[0] < 0.0:
        mix = -mix
    w = gv[_G_YAW_W]
    m0 = min(max(mix[0], -1.0), 1.0)
    m3 = min(max(mix[3], -1.0), 1.0)
    qd_w = _qmul(qd_red, np.array([math.cos(w * math.acos(m0)), 0.0, 0.0,
                                   math.sin(w * math.asin(m3))]))
    qe = _qmul(_qconj(q), qd_w)
    sgn = 1.0 if qe[0] >= 0.0 else -1.0
    kp_rp = gv[_G_ATT_P_RP]
    kp_y = gv[_G_ATT_P_YAW] / w if w > 1e-4 else gv[_G_ATT_P_YAW]
    rs[0] = 2.0 * sgn * qe[1] * kp_rp
    rs[1] = 2.0 * sgn * qe[2] * kp_rp
    rs[2] = 2.0 * sgn * qe[3] * kp_y
    if not yaw_controlled and math.isfinite(yaw_rate_sp):
        zb0 = 2.0 * (q[1] * q[3] - q[0] * q[2])  # the world's z in the body frame
        zb1 = 2.0 * (q[2] * q[3] + q[0] * q[1])
        zb2 = q[0] * q[0] - q[1] * q[1] - q[2] * q[2] + q[3] * q[3]
        rs[0] += zb0 * yaw_rate_sp
        rs[1] += zb1 * yaw_rate_sp
        rs[2] += zb2 * yaw_rate_sp
    rmax = gv[_G_RATE_MAX_RP]
    rs[0] = min(max(rs[0], -rmax), rmax)
    rs[1] = min(max(rs[1], -rmax), rmax)
    rs[2] = min(max(rs[2], -gv[_G_RATE_MAX_YAW]), gv[_G_RATE_MAX_YAW])


@numba.njit(cache=True)
def _allocate_row(thrust: float, torque: Array, pv: Array,
                  rotor: Array) -> bool:  # pragma: no cover - compiled
    """Rotor speeds (4,) into ``rotor`` for [U1, tau] through the inverse of seed 003's mixer.

    When the rotors cannot deliver everything, roll/pitch torque is kept first (the
    collective is shifted, then roll/pitch scaled if even that is not enough), and yaw
    gets what headroom remains. Returns the saturation flag.
    """
    inv = pv[_Q_INV:_Q_INV + 16]
    lo, hi = pv[_Q_LO], pv[_Q_HI]
    span = hi - lo
    s_rp = np.empty(4)
    s_y = np.empty(4)
    for r in range(4):
        s_rp[r] = torque[0] * inv[4 * r + 1] + torque[1] * inv[4 * r + 2]
        s_y[r] = torque[2] * inv[4 * r + 3]
    rp_range = s_rp.max() - s_rp.min()
    rp_scale = span / max(rp_range, 1e-12) if rp_range > span else 1.0
    for r in range(4):
        s_rp[r] *= rp_scale
    # collective per rotor, shifted into [lo - min(rp), hi - max(rp)]
    coll = thrust * inv[0]
    coll_lo = lo - s_rp.min()
    coll_hi = hi - s_rp.max()
    coll_new = min(max(coll, coll_lo), max(coll_hi, coll_lo))
    # yaw: largest k in [0, 1] keeping every rotor in range
    k_y = math.inf
    for r in range(4):
        base = s_rp[r] + coll_new
        if s_y[r] > 0.0:
            k_y = min(k_y, (hi - base) / s_y[r])
        elif s_y[r] < 0.0:
            k_y = min(k_y, (lo - base) / s_y[r])
    k_y = min(max(k_y, 0.0), 1.0)
    at_limit = False
    for r in range(4):
        o = min(max(s_rp[r] + coll_new + s_y[r] * k_y, lo), hi)
        at_limit = at_limit or o >= hi * (1.0 - 1e-9) or o <= lo * (1.0 + 1e-9)
        rotor[r] = math.sqrt(o)
    return rp_scale < 1.0 or k_y < 1.0 or at_limit


@numba.njit(cache=True)
def _control_kernel(x: Array, sp_pos: Array, sp_vel: Array, sp_acc: Array, sp_yaw: Array,
                    sp_yaw_rate: Array, vel_int: Array, rate_int: Array, prev_vel: Array,
                    prev_rates: Array, init: NDArray[np.bool_], gv: Array, pv: Array,
                    dt: float, rotor: Array, thrust: Array, vel_sp: Array, acc_lim: Array,
                    att_sp: Array, sat: NDArray[np.bool_], new_vint: Array,
                    new_rint: Array) -> None:  # pragma: no cover - compiled
    for i in range(x.shape[0]):
        thrust[i], sat[i] = control_row(
            x[i], sp_pos[i], sp_vel[i], sp_acc[i], sp_yaw[i], sp_yaw_rate[i], vel_int[i],
            rate_int[i], prev_vel[i], prev_rates[i], init[i], gv, pv, dt, rotor[i], vel_sp[i],
            acc_lim[i], att_sp[i], new_vint[i], new_rint[i])
