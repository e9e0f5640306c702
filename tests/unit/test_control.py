"""Closed-loop behaviour of the cascaded controller on the nonlinear model."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from offboard.common.airframe import GRAVITY_M_S2, load_airframe
from sitl_sim.autopilot import OFFBOARD
from sitl_sim.control import ControllerState, Gains, Setpoint, control
from sitl_sim.core import Simulation
from sitl_sim.dynamics import DynamicsParams
from sitl_sim.scenario import default_scenario

VEL_ONLY = 0x9C7  # ignore position, accel, yaw rate -> velocity + yaw (MAVSDK: 2503)


def airborne_sim(n: int = 1, airframe: str = "seed002_1p4kg", alt_m: float = 10.0) -> Simulation:
    sc = default_scenario(n, airframe=airframe)
    sim = Simulation(replace(sc, params=(("MIS_TAKEOFF_ALT", alt_m),)))
    for ap in sim.autopilots:
        assert ap.arm(True) == 0
        assert ap.takeoff(math.nan, sim.origin.alt_m) == 0
    sim.step(int(alt_m / 1.5 / sim.dt_s) + 2500)
    assert all(ap.mode.name == "AUTO.LOITER" for ap in sim.autopilots)
    return sim


def fly_velocity(sim: Simulation, vel: tuple[float, float, float], seconds: float,
                 sample: list[np.ndarray] | None = None) -> None:
    """Stream a velocity setpoint at 20 Hz of vehicle time for ``seconds``."""
    for _ in range(int(round(seconds * 20))):
        for ap in sim.autopilots:
            ap.handle_position_target(sim.t_s, VEL_ONLY, (0, 0, 0), vel, (0, 0, 0), 0.0, 0.0)
        for _ in range(int(round(0.05 / sim.dt_s))):
            sim.step()
            if sample is not None:
                sample.append(np.concatenate([sim.x[0].copy(), [sim.motor_saturated[0]],
                                              sim.w[0].copy()]))


def enter_offboard(sim: Simulation) -> None:
    fly_velocity(sim, (0.0, 0.0, 0.0), 0.5)
    for ap in sim.autopilots:
        assert ap.set_mode(OFFBOARD) == 0


def test_hover_settles_at_m_g_of_thrust() -> None:
    sim = airborne_sim()
    sim.step(2500)
    thrust = float(((sim.w * sim.w) @ sim.params.mixer[0])[0])
    af = sim.scenario.airframe
    assert thrust == pytest.approx(af.mass_kg * GRAVITY_M_S2, rel=2e-3)
    assert sim.thrust_sp_N[0] == pytest.approx(af.mass_kg * GRAVITY_M_S2, rel=2e-3)
    assert -sim.x[0, 2] == pytest.approx(10.0, abs=0.02)


@pytest.mark.parametrize("airframe", ["seed002_1p4kg", "seed003_0p625kg", "seed004_0p5kg"])
def test_velocity_step_has_under_10_percent_overshoot_and_keeps_the_tilt_limit(airframe: str) -> None:
    sim = airborne_sim(airframe=airframe)
    enter_offboard(sim)
    samples: list[np.ndarray] = []
    fly_velocity(sim, (5.0, 0.0, 0.0), 8.0, samples)
    s = np.array(samples)
    vn = s[:, 3]
    overshoot = (vn.max() - 5.0) / 5.0
    assert overshoot < 0.10, f"overshoot {overshoot:.1%}"
    assert abs(vn[-1] - 5.0) < 0.05  # settled
    tilt = np.arccos(np.cos(s[:, 6]) * np.cos(s[:, 7]))
    assert tilt.max() <= sim.gains.tilt_max_rad + math.radians(1.0)
    assert tilt.max() > math.radians(15)  # the step really asked for a large tilt
    # 90 % rise time: a responsive loop, not a sluggish one that trivially avoids overshoot
    t_rise = np.argmax(vn >= 4.5) * sim.dt_s
    assert 0.3 < t_rise < 2.5


def test_motor_saturation_is_reached_and_handled() -> None:
    """A 3 m/s climb on a heavy airframe saturates the rotors; attitude holds, no windup."""
    sim = airborne_sim(alt_m=5.0)
    # 2.2 kg of payload on the 1.4 kg frame: thrust-to-weight drops to 1.07
    heavy = replace(sim.scenario.airframe, mass_kg=3.6)
    sim.params = DynamicsParams.from_airframe(heavy)
    sim.step(5000)  # the integrator takes up the new weight
    enter_offboard(sim)
    samples: list[np.ndarray] = []
    fly_velocity(sim, (0.0, 0.0, -3.0), 6.0, samples)
    fly_velocity(sim, (0.0, 0.0, 0.0), 6.0, samples)
    s = np.array(samples)
    saturated = s[:, 12].astype(bool)
    w = s[:, 13:17]
    assert saturated.mean() > 0.3, "the climb should saturate the rotors"
    assert w.max() == pytest.approx(heavy.rotor_speed_max_rad_s, rel=1e-6)
    tilt = np.arccos(np.cos(s[:, 6]) * np.cos(s[:, 7]))
    assert tilt.max() < math.radians(3.0), "attitude must keep priority over collective"
    climb = -s[: len(s) // 2, 5]
    assert climb.max() < 3.0  # cannot reach 3 m/s with T/W 1.07 ...
    assert climb.max() > 0.3  # ... but it does climb
    # anti-windup: after the climb command ends, vertical speed returns to 0 without a
    # large overshoot into descent, and settles
    vz_after = s[len(s) // 2:, 5]
    assert vz_after.max() < 0.5
    assert abs(vz_after[-1]) < 0.05


def test_batched_controller_equals_per_vehicle_loop() -> None:
    af = load_airframe("seed002_1p4kg")
    p = DynamicsParams.from_airframe(af)
    g = Gains()
    rng = np.random.default_rng(11)
    n = 6
    x = np.column_stack([rng.normal(0, 5, (n, 3)), rng.normal(0, 2, (n, 3)),
                         rng.uniform(-0.4, 0.4, (n, 3)), rng.normal(0, 0.5, (n, 3))])
    pos = rng.normal(0, 5, (n, 3))
    pos[::2, 2] = np.nan
    sp = Setpoint(pos, rng.normal(0, 2, (n, 3)), np.full((n, 3), np.nan),
                  rng.uniform(-3, 3, n), np.zeros(n))
    cs = ControllerState.zeros(n)
    out, cs2 = control(x, sp, cs, g, p, 0.004)
    for i in range(n):
        spi = Setpoint(sp.pos_ned_m[i:i + 1], sp.vel_ned_m_s[i:i + 1], sp.acc_ned_m_s2[i:i + 1],
                       sp.yaw_rad[i:i + 1], sp.yaw_rate_rad_s[i:i + 1])
        oi, csi = control(x[i:i + 1], spi, ControllerState.zeros(1), g, p, 0.004)
        np.testing.assert_allclose(out.rotor_cmd_rad_s[i], oi.rotor_cmd_rad_s[0], rtol=1e-12)
        np.testing.assert_allclose(cs2.vel_int[i], csi.vel_int[0], rtol=1e-12, atol=1e-15)


def test_yaw_setpoint_is_tracked_the_short_way_round() -> None:
    sim = airborne_sim()
    enter_offboard(sim)
    target = math.radians(170.0)
    yaws = []
    for _ in range(80):
        sim.autopilots[0].handle_position_target(sim.t_s, VEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, 0),
                                                 target, 0.0)
        sim.step(25)
        yaws.append(sim.x[0, 8])
    assert abs(math.remainder(yaws[-1] - target, 2 * math.pi)) < math.radians(2)
    sim.autopilots[0].handle_position_target(sim.t_s, VEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, 0),
                                             math.radians(-170.0), 0.0)
    sim.step(100)
    # -170 is 20 degrees away through 180, so yaw must not swing back through 0
    assert abs(sim.x[0, 8]) > math.radians(150)


def _reverse(flip_yaw: bool) -> np.ndarray:
    """From 4.6 m/s north, a step to (-2, 1.5) m/s, the yaw held or flipped to face it."""
    sim = airborne_sim()
    enter_offboard(sim)
    fly_velocity(sim, (4.6, 0.0, 0.0), 5.0)
    mask = VEL_ONLY & ~0x400 if flip_yaw else VEL_ONLY  # 0x400: ignore yaw
    yaw = math.atan2(1.5, -2.0) if flip_yaw else 0.0
    out = []
    for _ in range(60):
        for ap in sim.autopilots:
            ap.handle_position_target(sim.t_s, mask, (0, 0, 0), (-2.0, 1.5, 0.0), (0, 0, 0),
                                      yaw, 0.0)
        for _ in range(int(round(0.05 / sim.dt_s))):
            sim.step()
            out.append(sim.x[0].copy())
    return np.array(out)


def test_a_yaw_flip_while_tilted_takes_no_tilt_from_the_velocity_loop() -> None:
    # PX4's attitude law (AttitudeControl: the reduced attitude first, yaw about the
    # thrust axis at MC_YAW_WEIGHT): a 143 deg yaw step in a hard reversal turns the
    # vehicle about its thrust axis, and its velocity follows the setpoint as with the
    # heading held. Rolling towards a yaw rate the mixer cannot give (Euler rates mapped
    # to body rates) sent it 0.7 m/s the wrong way across.
    held, flipped = _reverse(False), _reverse(True)
    assert np.abs(flipped[:, 3:5] - held[:, 3:5]).max() < 0.35
    assert flipped[:, 4].min() > -0.05  # east velocity never goes against the setpoint
    assert math.degrees(flipped[-1, 8]) == pytest.approx(143.1, abs=2.0)  # and it turned


@pytest.mark.parametrize("param, value, vel, axis, expect", [
    ("MPC_Z_VEL_MAX_UP", None, (0.0, 0.0, -5.0), 2, -3.0),  # PX4's default climb limit
    ("MPC_Z_VEL_MAX_UP", 6.0, (0.0, 0.0, -5.0), 2, -5.0),
    ("MPC_Z_VEL_MAX_DN", 2.5, (0.0, 0.0, 4.0), 2, 2.5),
    ("MPC_XY_VEL_MAX", 4.0, (6.0, 0.0, 0.0), 0, 4.0),
])
def test_the_velocity_limit_parameters_reach_the_velocity_loop(
        param: str, value: float | None, vel: tuple[float, float, float], axis: int,
        expect: float) -> None:
    """A parameter set at run time (PARAM_SET) limits the velocity the controller flies,
    not only the setpoint the autopilot accepts: the vehicle settles at the limit."""
    sim = airborne_sim(alt_m=40.0)
    enter_offboard(sim)
    if value is not None:
        assert all(ap.set_param(param, value) for ap in sim.autopilots)
    fly_velocity(sim, vel, 3.0)
    assert sim.x[0, 3 + axis] == pytest.approx(expect, abs=0.1)
