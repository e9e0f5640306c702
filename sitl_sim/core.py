"""The simulation core: vehicles, autopilots, controller, world and clock, with no sockets.

:class:`Simulation` advances in fixed physics steps of vehicle time. The MAVLink
endpoint (the ``sitl_sim.endpoint`` package) is one adapter around it; an evaluation
harness can drive the same object in-process through the same autopilot and sensor code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba
import numpy as np
from numpy.typing import NDArray

from offboard.common.airframe import GRAVITY_M_S2
from sitl_sim.autopilot import Autopilot
from sitl_sim.control import (
    CS_INIT,
    CS_WIDTH,
    SP_WIDTH,
    SP_YAW,
    SP_YAW_RATE,
    ControllerState,
    Gains,
    Setpoint,
    control_row,
    pack_control_params,
    pack_gains,
)
from sitl_sim.dynamics import _P_MIX, DynamicsParams, rk4_row, warm_up
from sitl_sim.scenario import Scenario
from sitl_sim.world import (
    CollisionEvent,
    Detection,
    WindState,
    detect,
    find_collisions,
    ground_down_m,
    obstacle_centres,
)

__all__ = ["Simulation", "VehicleTruth"]

_LIMIT_PARAMS = ("MPC_TILTMAX_AIR", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN")

Array = NDArray[np.float64]

AUTOPILOT_RATE_HZ = 50.0  # mode machine and setpoint selection (PX4 commander/navigator rates)
CONTROL_RATE_HZ = 250.0  # controller tick; rotor commands are held between ticks
COLLISION_RATE_HZ = 50.0


@dataclass(frozen=True)
class VehicleTruth:
    """Snapshot of the true state of every vehicle, world NED."""

    t_s: float
    pos_ned_m: Array  # (N, 3)
    vel_ned_m_s: Array  # (N, 3)
    euler_rad: Array  # (N, 3)
    rates_frd_rad_s: Array  # (N, 3)
    rotor_speed_rad_s: Array  # (N, 4)
    armed: NDArray[np.bool_]
    on_ground: NDArray[np.bool_]


class Simulation:
    """N quadrotors in one world. Time advances only through :meth:`step`.

    The state lives in arrays that :meth:`step` updates in place: ``x`` (N, 12) and ``w``
    (N, 4) as in :mod:`sitl_sim.dynamics`. Between the events of the loop (autopilot
    ticks at 50 Hz, collision checks, sensor scans) one compiled kernel runs the
    controller tick and the physics steps that follow it, for every vehicle.
    """

    def __init__(self, scenario: Scenario, gains: Gains | None = None) -> None:
        self.scenario = scenario
        n = len(scenario.vehicles)
        self.n = n
        self.dt_s = 1.0 / scenario.physics_rate_hz
        self.step_count = 0
        self.params = DynamicsParams.from_airframe(scenario.airframe)
        warm_up(self.params)
        self.gains = gains or Gains()
        self.origin = scenario.origin
        spawn = np.array([v.spawn_ned_m for v in scenario.vehicles], dtype=float)
        ground = ground_down_m(scenario.terrain, spawn[:, 0], spawn[:, 1])
        spawn[:, 2] = np.minimum(spawn[:, 2], ground)  # never spawn below ground
        self.home_ned_m = spawn
        self.x = np.zeros((n, 12))
        self.x[:, 0:3] = spawn
        self.x[:, 8] = [v.spawn_yaw_rad for v in scenario.vehicles]
        self.w = np.zeros((n, 4))
        # controller state and setpoints, packed for the kernel (see control.py)
        self._cs = np.zeros((n, CS_WIDTH))
        self._spbuf = np.full((n, SP_WIDTH), np.nan)
        self._spbuf[:, SP_YAW_RATE] = 0.0
        self._sp = Setpoint(
            pos_ned_m=self._spbuf[:, 0:3], vel_ned_m_s=self._spbuf[:, 3:6],
            acc_ned_m_s2=self._spbuf[:, 6:9], yaw_rad=self._spbuf[:, SP_YAW],
            yaw_rate_rad_s=self._spbuf[:, SP_YAW_RATE],
        )
        overrides = dict(scenario.params)
        self.autopilots = [
            Autopilot(i + 1, spawn[i], scenario.vehicles[i].spawn_yaw_rad, overrides)
            for i in range(n)
        ]
        self.on_ground = np.ones(n, dtype=bool)
        self.armed = np.zeros(n, dtype=bool)
        self.wind = WindState.create(scenario.wind)
        self.wind_ned_m_s = np.zeros(3)
        self._ctrl_every = max(1, round(scenario.physics_rate_hz / CONTROL_RATE_HZ))
        self._ctrl_dt_s = self._ctrl_every * self.dt_s
        self._rotor_cmd = np.zeros((n, 4))
        self._ap_every = max(1, round(scenario.physics_rate_hz / AUTOPILOT_RATE_HZ))
        self._coll_every = max(1, round(scenario.physics_rate_hz / COLLISION_RATE_HZ))
        self._sensor_every = max(1, round(scenario.physics_rate_hz / scenario.sensor.rate_hz))
        self._sensor_rng = np.random.default_rng(scenario.sensor.seed)
        self._contacts: set[tuple[str, int, int]] = set()
        self.collisions: list[CollisionEvent] = []
        self.detections: list[Detection] = []  # filled at the sensor rate, drained by adapters
        self.motor_saturated = np.zeros(n, dtype=bool)
        self.thrust_sp_N = np.zeros(n)
        self._limit_params: tuple[float, ...] = ()
        self._gains_packed = pack_gains(self.gains)
        self._ctrl_packed = pack_control_params(self.params)
        self._ctrl_packed_for = self.params
        self._flat = scenario.terrain is None
        self._max_run = max(self._coll_every, 1)  # a kernel call stops at each collision check
        self._impact = np.zeros((self._max_run, n), dtype=np.bool_)
        self._impact_depth = np.zeros((self._max_run, n))
        self._wind_seq = np.zeros((self._max_run, 3))
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the period kernel now, on a scratch copy of
        one vehicle, so the first step of a flight does not pay for it."""
        x, w = self.x[:1].copy(), self.w[:1].copy()
        period_kernel(x, w, self._spbuf[:1].copy(), self._cs[:1].copy(), self.armed[:1].copy(),
                      self._gains_packed, self._ctrl_packed, self.params.packed,
                      self._ctrl_dt_s, self._ctrl_every, 0, self._rotor_cmd[:1].copy(),
                      self.thrust_sp_N[:1].copy(), self.motor_saturated[:1].copy(), self.dt_s,
                      self._wind_seq[:1], self._flat, self.on_ground[:1].copy(),
                      self.params.mass_kg * GRAVITY_M_S2, self._impact[:, :1].copy(),
                      self._impact_depth[:, :1].copy())

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        return self.step_count * self.dt_s

    @property
    def time_boot_ms(self) -> int:
        return int(self.step_count * self.dt_s * 1000.0)

    @property
    def cs(self) -> ControllerState:
        """The controller's integrators and previous measurements (a copy)."""
        c = self._cs
        return ControllerState(vel_int=c[:, 0:3].copy(), rate_int=c[:, 3:6].copy(),
                               prev_vel_ned_m_s=c[:, 6:9].copy(),
                               prev_rates_rad_s=c[:, 9:12].copy(),
                               initialised=c[:, CS_INIT] > 0.5)

    # ------------------------------------------------------------------ stepping
    def _update_autopilots(self) -> None:
        t = self.t_s
        sp = self._sp
        for i, ap in enumerate(self.autopilots):
            out = ap.update(t, self.x[i, 0:3].copy(), float(self.x[i, 8]), bool(self.on_ground[i]))
            if out.armed and not self.armed[i]:
                self._cs[i] = 0.0  # integrators reset on arming
            self.armed[i] = out.armed
            sp.pos_ned_m[i] = out.pos_ned_m
            sp.vel_ned_m_s[i] = out.vel_ned_m_s
            sp.acc_ned_m_s2[i] = out.acc_ned_m_s2
            sp.yaw_rad[i] = out.yaw_rad
            sp.yaw_rate_rad_s[i] = out.yaw_rate_rad_s
        # the limits the velocity and attitude loops apply, from the parameters (as PX4's
        # controllers read MPC_TILTMAX_AIR and the MPC_*_VEL_MAX), the fleet's first's
        ap0 = self.autopilots[0].params
        limits = tuple(ap0[k] for k in _LIMIT_PARAMS)
        if limits != self._limit_params:
            self._limit_params = limits
            tilt, v_xy, v_up, v_dn = limits
            self.gains = replace(self.gains,
                                 tilt_max_rad=math.radians(min(max(tilt, 5.0), 85.0)),
                                 vel_max_xy_m_s=max(v_xy, 0.0), vel_max_up_m_s=max(v_up, 0.0),
                                 vel_max_down_m_s=max(v_dn, 0.0))
            self._gains_packed = pack_gains(self.gains)

    def step(self, n_steps: int = 1) -> None:
        """Advance vehicle time by ``n_steps`` physics steps."""
        end = self.step_count + n_steps
        if self._ctrl_packed_for is not self.params:  # the airframe was replaced
            self._ctrl_packed = pack_control_params(self.params)
            self._ctrl_packed_for = self.params
        while self.step_count < end:
            k = self.step_count
            if k % self._ap_every == 0:
                self._update_autopilots()
            # physics steps until the next event: an autopilot update, a collision check,
            # a sensor scan, or the end of this call (one at a time on terrain); the
            # controller ticks within the run, every ``_ctrl_every`` steps
            m = min(self._ap_every - k % self._ap_every,
                    self._coll_every - k % self._coll_every,
                    self._sensor_every - k % self._sensor_every, end - k)
            if not self._flat:
                m = 1
            self.wind.fill(self.dt_s, self._wind_seq[:m])
            self.wind_ned_m_s = self._wind_seq[m - 1].copy()
            period_kernel(self.x, self.w, self._spbuf, self._cs, self.armed, self._gains_packed,
                          self._ctrl_packed, self.params.packed, self._ctrl_dt_s,
                          self._ctrl_every, k % self._ctrl_every, self._rotor_cmd,
                          self.thrust_sp_N, self.motor_saturated, self.dt_s,
                          self._wind_seq[:m], self._flat, self.on_ground,
                          self.params.mass_kg * GRAVITY_M_S2, self._impact, self._impact_depth)
            if self._flat:
                if self._impact[:m].any():
                    for j, i in zip(*np.nonzero(self._impact[:m])):
                        self.collisions.append(CollisionEvent(
                            (k + j + 1) * self.dt_s, "terrain", int(i), -1,
                            float(self._impact_depth[j, i])))
            self.step_count = k + m
            if not self._flat:
                self._ground_contact(self.x)
            if self.step_count % self._coll_every == 0:
                self._check_collisions()
            if self.scenario.sensor.enabled and self.step_count % self._sensor_every == 0:
                self.detections.extend(
                    detect(self.x[:, 0:3], self.x[:, 6:9], self.scenario.obstacles, self.t_s,
                           self.scenario.sensor, self._sensor_rng,
                           self.scenario.vehicle_radius_m)
                )

    def _ground_contact(self, x: Array) -> None:
        """Terrain: keep vehicles above the ground; one whose thrust cannot lift it rests on
        it (on flat ground, :func:`period_kernel` does the same per physics step)."""
        ground = ground_down_m(self.scenario.terrain, x[:, 0], x[:, 1])
        below = x[:, 2] >= ground
        if not below.any():
            self.on_ground[:] = False
            return
        thrust = (self.w * self.w) @ self.params.mixer[0]
        lifting = thrust * np.cos(x[:, 6]) * np.cos(x[:, 7]) > self.params.mass_kg * GRAVITY_M_S2
        impact = below & ~self.on_ground & (np.linalg.norm(x[:, 3:6], axis=1) > 2.0)
        for i in np.nonzero(impact)[0]:
            self._record(("terrain", int(i), -1), float(x[i, 2] - ground[i]))
        rest = below & ~lifting
        x[below, 2] = ground[below]
        x[below, 5] = np.minimum(x[below, 5], 0.0)
        x[rest, 3:6] = 0.0
        x[rest, 6:8] = 0.0
        x[rest, 9:12] = 0.0
        self.on_ground[:] = rest

    def _record(self, key: tuple[str, int, int], distance_m: float) -> None:
        kind, i, other = key
        self.collisions.append(CollisionEvent(self.t_s, kind, i, other, distance_m))

    def _check_collisions(self) -> None:
        # ground impacts are detected by _ground_contact, at every physics step
        contacts = find_collisions(
            self.t_s, self.x[:, 0:3], self.x[:, 3:6], self.on_ground, None,
            self.scenario.obstacles, self.scenario.vehicle_radius_m,
            no_fly_zones=self.scenario.no_fly_zones,
        )
        for c in sorted(contacts - self._contacts):
            self._record(c, 0.0)
        self._contacts = contacts

    # ------------------------------------------------------------------ views
    def truth(self) -> VehicleTruth:
        return VehicleTruth(
            t_s=self.t_s,
            pos_ned_m=self.x[:, 0:3].copy(),
            vel_ned_m_s=self.x[:, 3:6].copy(),
            euler_rad=self.x[:, 6:9].copy(),
            rates_frd_rad_s=self.x[:, 9:12].copy(),
            rotor_speed_rad_s=self.w.copy(),
            armed=self.armed.copy(),
            on_ground=self.on_ground.copy(),
        )

    def obstacle_positions(self) -> Array:
        return obstacle_centres(self.scenario.obstacles, self.t_s)



@numba.njit(cache=True)
def period_kernel(x: Array, w: Array, sp: Array, cs: Array, armed: NDArray[np.bool_],
                  gv: Array, cpv: Array, dpv: Array, dt_ctrl: float, ctrl_every: int,
                  phase: int,
                  rotor_cmd: Array, thrust: Array, saturated: NDArray[np.bool_], dt: float,
                  wind_seq: Array, flat_ground: bool, on_ground: NDArray[np.bool_],
                  weight_N: float, impact: NDArray[np.bool_],
                  impact_depth: Array) -> None:  # pragma: no cover - compiled
    """``len(wind_seq)`` RK4 steps of every vehicle, the controller ticking before each
    step whose index within the controller period (``phase`` at the first) is 0, with
    contact on flat ground (down = 0) after each step when ``flat_ground``.

    Rotor commands are held between controller ticks; a disarmed vehicle commands 0.
    Ground contact (as ``Simulation._ground_contact``): a vehicle at or below the ground
    is put on it with no downward speed; if its thrust cannot lift it, it rests (no
    velocity, level, no rates). Touching it faster than 2 m/s is flagged in ``impact``.
    """
    n = x.shape[0]
    rot = np.empty(4)
    vsp, acc, att = np.empty(3), np.empty(3), np.empty(3)
    nvi, nri = np.empty(3), np.empty(3)
    scr = np.empty((11, 12))
    mix = dpv[_P_MIX:_P_MIX + 4]
    for j in range(wind_seq.shape[0]):
        if (phase + j) % ctrl_every == 0:
            for i in range(n):  # the cascade of sitl_sim.control, one vehicle
                th, sat = control_row(x[i], sp[i, 0:3], sp[i, 3:6], sp[i, 6:9], sp[i, 9],
                                      sp[i, 10], cs[i, 0:3], cs[i, 3:6], cs[i, 6:9],
                                      cs[i, 9:12], cs[i, 12] > 0.5, gv, cpv, dt_ctrl, rot, vsp,
                                      acc, att, nvi, nri)
                for k in range(3):
                    cs[i, k] = nvi[k]
                    cs[i, 3 + k] = nri[k]
                    cs[i, 6 + k] = x[i, 3 + k]
                    cs[i, 9 + k] = x[i, 9 + k]
                cs[i, 12] = 1.0
                for r in range(4):
                    rotor_cmd[i, r] = rot[r] if armed[i] else 0.0
                thrust[i] = th if armed[i] else 0.0
                saturated[i] = sat and armed[i]
        for i in range(n):
            rk4_row(x[i], w[i], rotor_cmd[i], dpv, dt, wind_seq[j], x[i], w[i], scr)
        if not flat_ground:
            continue
        for i in range(n):
            impact[j, i] = False
            if x[i, 2] < 0.0:
                on_ground[i] = False
                continue
            up = 0.0
            for r in range(4):
                up += mix[r] * w[i, r] * w[i, r]
            lifting = up * math.cos(x[i, 6]) * math.cos(x[i, 7]) > weight_N
            speed = math.sqrt(x[i, 3] ** 2 + x[i, 4] ** 2 + x[i, 5] ** 2)
            if not on_ground[i] and speed > 2.0:
                impact[j, i] = True
                impact_depth[j, i] = x[i, 2]
            x[i, 2] = 0.0
            x[i, 5] = min(x[i, 5], 0.0)
            rest = not lifting
            if rest:
                for k in range(3, 8):
                    x[i, k] = 0.0
                for k in range(9, 12):
                    x[i, k] = 0.0
            on_ground[i] = rest
