"""The simulation core: vehicles, autopilots, controller, world and clock, with no sockets.

:class:`Simulation` advances in fixed physics steps of vehicle time. The UDP endpoint
(``endpoint.py``) is one adapter around it; an evaluation harness can drive the same
object in-process through the same autopilot and sensor code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from offboard.common.airframe import GRAVITY_M_S2
from sitl_sim.autopilot import Autopilot
from sitl_sim.control import ControllerState, Gains, Setpoint, control
from sitl_sim.dynamics import DynamicsParams, step, warm_up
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
    """N quadrotors in one world. Time advances only through :meth:`step`."""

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
        self.cs = ControllerState.zeros(n)
        overrides = dict(scenario.params)
        self.autopilots = [
            Autopilot(i + 1, spawn[i], scenario.vehicles[i].spawn_yaw_rad, overrides)
            for i in range(n)
        ]
        self.on_ground = np.ones(n, dtype=bool)
        self.armed = np.zeros(n, dtype=bool)
        self.wind = WindState.create(scenario.wind)
        self.wind_ned_m_s = np.zeros(3)
        self._sp = Setpoint(
            pos_ned_m=np.full((n, 3), np.nan), vel_ned_m_s=np.full((n, 3), np.nan),
            acc_ned_m_s2=np.full((n, 3), np.nan), yaw_rad=np.full(n, np.nan),
            yaw_rate_rad_s=np.zeros(n),
        )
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
        self._tilt_limit_param = math.nan

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        return self.step_count * self.dt_s

    @property
    def time_boot_ms(self) -> int:
        return int(self.step_count * self.dt_s * 1000.0)

    # ------------------------------------------------------------------ stepping
    def _update_autopilots(self) -> None:
        t = self.t_s
        sp = self._sp
        for i, ap in enumerate(self.autopilots):
            out = ap.update(t, self.x[i, 0:3].copy(), float(self.x[i, 8]), bool(self.on_ground[i]))
            if out.armed and not self.armed[i]:
                self.cs = self.cs.reset(np.arange(self.n) == i)
            self.armed[i] = out.armed
            sp.pos_ned_m[i] = out.pos_ned_m
            sp.vel_ned_m_s[i] = out.vel_ned_m_s
            sp.acc_ned_m_s2[i] = out.acc_ned_m_s2
            sp.yaw_rad[i] = out.yaw_rad
            sp.yaw_rate_rad_s[i] = out.yaw_rate_rad_s
        tilt = self.autopilots[0].params["MPC_TILTMAX_AIR"]
        if tilt != self._tilt_limit_param:
            self._tilt_limit_param = tilt
            self.gains = replace(self.gains, tilt_max_rad=math.radians(min(max(tilt, 5.0), 85.0)))

    def step(self, n_steps: int = 1) -> None:
        """Advance vehicle time by ``n_steps`` physics steps."""
        for _ in range(n_steps):
            self._step_once()

    def _step_once(self) -> None:
        k = self.step_count
        if k % self._ap_every == 0:
            self._update_autopilots()
        if k % self._ctrl_every == 0:
            out, self.cs = control(
                self.x, self._sp, self.cs, self.gains, self.params, self._ctrl_dt_s
            )
            self._rotor_cmd = np.where(self.armed[:, None], out.rotor_cmd_rad_s, 0.0)
            self.motor_saturated = out.motor_saturated & self.armed
            self.thrust_sp_N = np.where(self.armed, out.thrust_N, 0.0)
        rotor_cmd = self._rotor_cmd
        self.wind_ned_m_s = self.wind.advance(self.dt_s)
        wind = np.broadcast_to(self.wind_ned_m_s, (self.n, 3))
        x_new, self.w = step(self.x, self.w, rotor_cmd, self.params, self.dt_s, wind)
        self.step_count = k + 1
        self._ground_contact(x_new)
        self.x = x_new
        if self.step_count % self._coll_every == 0:
            self._check_collisions()
        if self.scenario.sensor.enabled and self.step_count % self._sensor_every == 0:
            self.detections.extend(
                detect(self.x[:, 0:3], self.x[:, 6:9], self.scenario.obstacles, self.t_s,
                       self.scenario.sensor, self._sensor_rng)
            )

    def _ground_contact(self, x: Array) -> None:
        """Keep vehicles above ground; a vehicle whose thrust cannot lift it rests on it."""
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
        self.on_ground = rest

    def _record(self, key: tuple[str, int, int], distance_m: float) -> None:
        kind, i, other = key
        self.collisions.append(CollisionEvent(self.t_s, kind, i, other, distance_m))

    def _check_collisions(self) -> None:
        ground = ground_down_m(self.scenario.terrain, self.x[:, 0], self.x[:, 1])
        contacts = find_collisions(
            self.t_s, self.x[:, 0:3], self.x[:, 3:6], self.on_ground, ground,
            self.scenario.obstacles, self.scenario.vehicle_radius_m,
            no_fly_zones=self.scenario.no_fly_zones,
        )
        contacts = {c for c in contacts if c[0] != "terrain"}  # impacts come from _ground_contact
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

