"""Cascaded multicopter controller: pure functions of state, setpoint and controller state.

The cascade is seed 002's, with PX4's structure around it::

    position P  ->  velocity PID  ->  accelerations (U_x, U_y, U_z)
      -> thrust U1 and desired roll/pitch (seed 002 eqs. 7-8, written for NED)
      -> attitude P (angles to body rates)  ->  rate PID  ->  torques  ->  mixer

Everything is vectorised over vehicles: arrays have the vehicle on axis 0.
Setpoints use NaN for "not controlled", as MAVLink's SET_POSITION_TARGET does
after type_mask is applied: an axis whose position is NaN is velocity controlled;
a NaN yaw means the yaw rate setpoint is flown instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from offboard.common.airframe import GRAVITY_M_S2
from sitl_sim.dynamics import DynamicsParams, wrap_pi

__all__ = ["Gains", "Setpoint", "ControllerState", "ControlOutput", "control", "hover_setpoint"]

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


def _nan_to_zero(a: Array) -> Array:
    return np.where(np.isfinite(a), a, 0.0)


def control(
    x: Array,
    sp: Setpoint,
    cs: ControllerState,
    g: Gains,
    p: DynamicsParams,
    dt_s: float,
) -> tuple[ControlOutput, ControllerState]:
    """One controller tick for all vehicles. ``x`` is the (N, 12) state of dynamics.py."""
    n = x.shape[0]
    pos, vel = x[:, 0:3], x[:, 3:6]
    euler, rates = x[:, 6:9], x[:, 9:12]
    phi, theta, psi = euler[:, 0], euler[:, 1], euler[:, 2]
    init = cs.initialised if cs.initialised.shape == (n,) else np.zeros(n, dtype=bool)
    prev_vel = np.where(init[:, None], cs.prev_vel_ned_m_s, vel)
    prev_rates = np.where(init[:, None], cs.prev_rates_rad_s, rates)

    # --- position P: v_sp = Kp (p_sp - p) + v_ff -----------------------------------
    pos_err = sp.pos_ned_m - pos
    kp_pos = np.array([g.pos_p_xy, g.pos_p_xy, g.pos_p_z])
    pos_term = np.where(np.isfinite(pos_err), pos_err * kp_pos, 0.0)
    vel_sp = pos_term + _nan_to_zero(sp.vel_ned_m_s)
    vel_active = np.isfinite(sp.pos_ned_m) | np.isfinite(sp.vel_ned_m_s)
    # speed limits: horizontal norm, then up/down
    vxy = np.hypot(vel_sp[:, 0], vel_sp[:, 1])
    scale = np.where(vxy > g.vel_max_xy_m_s, g.vel_max_xy_m_s / np.maximum(vxy, 1e-9), 1.0)
    vel_sp[:, 0:2] *= scale[:, None]
    vel_sp[:, 2] = np.clip(vel_sp[:, 2], -g.vel_max_up_m_s, g.vel_max_down_m_s)

    # --- velocity PID: U_v = Kp e + Ki int(e) + Kd de/dt, e = v_sp - v (seed 002) --
    e_v = np.where(vel_active, vel_sp - vel, 0.0)
    kp_v = np.array([g.vel_p_xy, g.vel_p_xy, g.vel_p_z])
    ki_v = np.array([g.vel_i_xy, g.vel_i_xy, g.vel_i_z])
    kd_v = np.array([g.vel_d_xy, g.vel_d_xy, g.vel_d_z])
    # derivative on measurement (no kick on setpoint steps)
    dv_meas = (vel - prev_vel) / dt_s
    acc_sp = kp_v * e_v + cs.vel_int - np.where(vel_active, kd_v * dv_meas, 0.0)
    acc_sp += _nan_to_zero(sp.acc_ned_m_s2)

    # --- thrust and tilt limits (vertical has priority) ---------------------------
    a_max_total = 4.0 * p.mixer[0, 0] * p.rotor_speed_max_rad_s**2 / p.mass_kg  # THR_MAX = 1
    vert = GRAVITY_M_S2 - acc_sp[:, 2]  # upward specific force needed
    vert_lim = np.clip(vert, g.min_vertical_accel_g * GRAVITY_M_S2, a_max_total)
    sat_v = vert_lim != vert
    a_h = acc_sp[:, 0:2]
    a_h_norm = np.hypot(a_h[:, 0], a_h[:, 1])
    a_h_max = np.minimum(
        vert_lim * np.tan(g.tilt_max_rad),
        np.sqrt(np.maximum(a_max_total**2 - vert_lim**2, 0.0)),
    )
    sat_h = a_h_norm > a_h_max
    h_scale = np.where(sat_h, a_h_max / np.maximum(a_h_norm, 1e-9), 1.0)
    a_h = a_h * h_scale[:, None]
    acc_lim = np.column_stack([a_h, GRAVITY_M_S2 - vert_lim])

    # anti-windup: integrate only while the output is not saturated in that direction
    new_int = cs.vel_int + ki_v * e_v * dt_s
    int_ok = np.column_stack([~sat_h, ~sat_h, ~sat_v]) & vel_active
    new_int = np.where(int_ok, new_int, cs.vel_int)
    new_int = np.clip(new_int, -g.vel_int_limit_m_s2, g.vel_int_limit_m_s2)

    # --- seed 002 eqs. 7-8 in NED: thrust and desired roll/pitch ------------------
    #   theta_d = atan(-(a_N cos psi + a_E sin psi) / (g - a_D))
    #   phi_d   = atan(cos theta_d (-a_N sin psi + a_E cos psi) / (g - a_D))
    #   U1      = m (g - a_D) / (cos phi_d cos theta_d)
    yaw_sp = np.where(np.isfinite(sp.yaw_rad), sp.yaw_rad, psi)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    theta_d = np.arctan(-(a_h[:, 0] * cpsi + a_h[:, 1] * spsi) / vert_lim)
    phi_d = np.arctan(np.cos(theta_d) * (-a_h[:, 0] * spsi + a_h[:, 1] * cpsi) / vert_lim)
    thrust = p.mass_kg * vert_lim / (np.cos(phi_d) * np.cos(theta_d))

    # --- attitude P: Euler-angle errors -> Euler rates -> body rates --------------
    e_att = np.column_stack([phi_d - phi, theta_d - theta, wrap_pi(yaw_sp - psi)])
    eul_rate = e_att * np.array([g.att_p_rp, g.att_p_rp, g.att_p_yaw])
    yaw_rate_ff = _nan_to_zero(sp.yaw_rate_rad_s)
    eul_rate[:, 2] = np.where(np.isfinite(sp.yaw_rad), eul_rate[:, 2], yaw_rate_ff)
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    rate_sp = np.column_stack(
        [
            eul_rate[:, 0] - eul_rate[:, 2] * st,
            eul_rate[:, 1] * cf + eul_rate[:, 2] * sf * ct,
            -eul_rate[:, 1] * sf + eul_rate[:, 2] * cf * ct,
        ]
    )
    rate_sp[:, 0:2] = np.clip(rate_sp[:, 0:2], -g.rate_max_rp_rad_s, g.rate_max_rp_rad_s)
    rate_sp[:, 2] = np.clip(rate_sp[:, 2], -g.rate_max_yaw_rad_s, g.rate_max_yaw_rad_s)

    # --- rate PID -> angular acceleration -> torque (with gyroscopic feed-forward) --
    e_r = rate_sp - rates
    d_rates = (rates - prev_rates) / dt_s
    alpha = np.asarray(g.rate_p) * e_r + cs.rate_int - np.asarray(g.rate_d) * d_rates
    inertia = p.inertia_kg_m2
    torque = alpha * inertia + np.cross(rates, rates * inertia)

    # --- mixer with saturation priority: roll/pitch > collective > yaw ------------
    rotor_sq, saturated = _allocate(thrust, torque, p)
    rotor_cmd = np.sqrt(rotor_sq)

    new_rate_int = cs.rate_int + np.asarray(g.rate_i) * e_r * dt_s
    new_rate_int = np.where(saturated[:, None], cs.rate_int, new_rate_int)
    new_rate_int = np.clip(new_rate_int, -g.rate_int_limit_rad_s2, g.rate_int_limit_rad_s2)

    out = ControlOutput(
        rotor_cmd_rad_s=rotor_cmd,
        thrust_N=thrust,
        vel_sp_ned_m_s=np.where(vel_active, vel_sp, np.nan),
        acc_sp_ned_m_s2=acc_lim,
        att_sp_rad=np.column_stack([phi_d, theta_d, yaw_sp]),
        motor_saturated=saturated,
    )
    new_cs = ControllerState(
        vel_int=new_int,
        rate_int=new_rate_int,
        prev_vel_ned_m_s=vel.copy(),
        prev_rates_rad_s=rates.copy(),
        initialised=np.ones(n, dtype=bool),
    )
    return out, new_cs


def _allocate(thrust: Array, torque: Array, p: DynamicsParams) -> tuple[Array, NDArray[np.bool_]]:
    """Squared rotor speeds (N, 4) for [U1, tau] through the inverse of seed 003's mixer.

    When the rotors cannot deliver everything, roll/pitch torque is kept first (the
    collective is shifted, then roll/pitch scaled if even that is not enough), and yaw
    gets what headroom remains. Returns the squared speeds and a saturation flag.
    """
    inv = p.mixer_inverse
    lo = p.rotor_speed_min_rad_s**2
    hi = p.rotor_speed_max_rad_s**2
    span = hi - lo
    s_t = np.outer(thrust, inv[:, 0])
    s_rp = torque[:, 0:2] @ inv[:, 1:3].T
    s_y = np.outer(torque[:, 2], inv[:, 3])

    rp_range = s_rp.max(axis=1) - s_rp.min(axis=1)
    rp_scale = np.where(rp_range > span, span / np.maximum(rp_range, 1e-12), 1.0)
    s_rp = s_rp * rp_scale[:, None]
    # collective per rotor, shifted into [lo - min(rp), hi - max(rp)]
    coll = s_t[:, 0]
    coll_lo = lo - s_rp.min(axis=1)
    coll_hi = hi - s_rp.max(axis=1)
    coll_new = np.clip(coll, coll_lo, np.maximum(coll_hi, coll_lo))
    base = s_rp + coll_new[:, None]
    # yaw: largest k in [0, 1] keeping every rotor in range
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(s_y > 0, (hi - base) / s_y, np.inf)
        dn = np.where(s_y < 0, (lo - base) / s_y, np.inf)
    k_y = np.clip(np.minimum(up.min(axis=1), dn.min(axis=1)), 0.0, 1.0)
    out = base + s_y * k_y[:, None]
    out = np.clip(out, lo, hi)
    at_limit = (out >= hi * (1.0 - 1e-9)) | (out <= lo * (1.0 + 1e-9))
    saturated = (rp_scale < 1.0) | (k_y < 1.0) | at_limit.any(axis=1)
    return out, saturated
