"""The PX4-like mode machine, stepped in-process through the simulation core."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_sim.autopilot import LAND, LOITER, OFFBOARD, POSCTL, CommandResult, FlightMode
from sitl_sim.core import Simulation
from sitl_sim.scenario import default_scenario

POS_ONLY = 0x9F8  # x, y, z + yaw
VEL_ONLY = 0x9C7
ACC_ONLY = 0b1100_0011_1111  # afx, afy, afz, no yaw -> yaw rate 0
YAW_RATE_VEL = 0x5C7  # velocity + yaw rate


def flying(n: int = 1) -> Simulation:
    sim = Simulation(default_scenario(n))
    for ap in sim.autopilots:
        assert ap.arm(True) == CommandResult.ACCEPTED
        assert ap.takeoff(math.nan, sim.origin.alt_m) == CommandResult.ACCEPTED
    sim.step(int(6 / sim.dt_s))
    assert sim.autopilots[0].mode == LOITER
    return sim


def stream(sim: Simulation, seconds: float, mask: int, pos=(0, 0, 0), vel=(0, 0, 0),  # type: ignore[no-untyped-def]
           acc=(0, 0, 0), yaw=0.0, yaw_rate=0.0) -> None:
    for _ in range(int(seconds * 20)):
        for ap in sim.autopilots:
            ap.handle_position_target(sim.t_s, mask, pos, vel, acc, yaw, yaw_rate)
        sim.step(int(0.05 / sim.dt_s))


def test_custom_mode_encoding_is_px4s() -> None:
    assert OFFBOARD.custom_mode == 393216
    assert POSCTL.custom_mode == 196608
    assert LOITER.custom_mode == 50593792
    assert LAND.custom_mode == 100925440
    assert FlightMode.from_custom(33816576).name == "AUTO.TAKEOFF"


def test_takeoff_reaches_mis_takeoff_alt_and_holds() -> None:
    sim = flying()
    sim.step(int(3 / sim.dt_s))
    assert -sim.x[0, 2] == pytest.approx(2.5, abs=0.05)
    assert np.linalg.norm(sim.x[0, 3:6]) < 0.05


def test_position_setpoint_in_local_ned_is_relative_to_home() -> None:
    sim = Simulation(default_scenario(2))  # vehicle 1's home is 3 m east of vehicle 0's
    for ap in sim.autopilots:
        ap.arm(True)
        ap.takeoff(math.nan, sim.origin.alt_m)
    sim.step(int(6 / sim.dt_s))
    stream(sim, 0.5, VEL_ONLY)
    for ap in sim.autopilots:
        assert ap.set_mode(OFFBOARD) == CommandResult.ACCEPTED
    stream(sim, 10.0, POS_ONLY, pos=(4.0, -2.0, -5.0), yaw=math.radians(45))
    np.testing.assert_allclose(sim.x[0, 0:3], (4.0, -2.0, -5.0), atol=0.05)
    np.testing.assert_allclose(sim.x[1, 0:3], (4.0, 1.0, -5.0), atol=0.05)
    assert sim.x[0, 8] == pytest.approx(math.radians(45), abs=0.01)


def test_acceleration_and_yaw_rate_setpoints_are_honoured() -> None:
    sim = flying()
    stream(sim, 0.5, VEL_ONLY)
    assert sim.autopilots[0].set_mode(OFFBOARD) == CommandResult.ACCEPTED
    stream(sim, 0.5, ACC_ONLY, acc=(1.0, 0.0, 0.0))  # the tilt settles
    v1 = sim.x[0, 3]
    stream(sim, 1.0, ACC_ONLY, acc=(1.0, 0.0, 0.0))
    v2 = sim.x[0, 3]
    # dv/dt = a_sp - (K/m) v: the commanded acceleration less seed 001's drag
    af = sim.scenario.airframe
    expected = 1.0 - af.drag_lin_N_s_m[0] / af.mass_kg * 0.5 * (v1 + v2)
    assert (v2 - v1) / 1.0 == pytest.approx(expected, rel=0.05)
    stream(sim, 2.0, YAW_RATE_VEL, yaw_rate=0.5)
    assert sim.x[0, 11] == pytest.approx(0.5, abs=0.02)


def test_arming_in_the_air_and_disarming_in_the_air_are_refused_unless_forced() -> None:
    sim = flying()
    ap = sim.autopilots[0]
    assert ap.arm(False) == CommandResult.TEMPORARILY_REJECTED  # PX4 v1.16's answer
    assert ap.armed
    assert ap.arm(False, force=True) == CommandResult.ACCEPTED
    sim.step(int(0.5 / sim.dt_s))
    assert sim.x[0, 5] > 3.0  # motors off: falling
    assert sim.w.max() < 100.0


def test_takeoff_is_refused_when_disarmed_and_offboard_without_stream() -> None:
    sim = Simulation(default_scenario(1))
    ap = sim.autopilots[0]
    assert ap.mode == LOITER  # PX4 boots in Hold
    assert ap.takeoff(math.nan, sim.origin.alt_m) == CommandResult.DENIED
    # on the ground and disarmed PX4 v1.16 accepts OFFBOARD, then will not arm in it
    assert ap.set_mode(OFFBOARD) == CommandResult.ACCEPTED
    assert ap.arm(True) == CommandResult.TEMPORARILY_REJECTED
    assert "Resolve system health failures first" in ap.messages[-1][1]
    assert ap.set_mode(LOITER) == CommandResult.ACCEPTED
    sim = flying()
    ap = sim.autopilots[0]
    assert ap.set_mode(OFFBOARD) == CommandResult.TEMPORARILY_REJECTED  # armed: no stream
    # a stream at 1 Hz is too slow; at 2 Hz or more it is enough
    for _ in range(3):
        ap.handle_position_target(sim.t_s, VEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 0.0)
        sim.step(int(1.0 / sim.dt_s))
    assert ap.set_mode(OFFBOARD) == CommandResult.TEMPORARILY_REJECTED
    ap.handle_position_target(sim.t_s, VEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 0.0)
    sim.step(int(0.6 / sim.dt_s))  # a gap longer than a 2 Hz stream has
    assert ap.set_mode(OFFBOARD) == CommandResult.TEMPORARILY_REJECTED
    for _ in range(4):
        ap.handle_position_target(sim.t_s, VEL_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 0.0)
        sim.step(int(0.25 / sim.dt_s))
    assert ap.set_mode(OFFBOARD) == CommandResult.ACCEPTED
    assert ap.set_mode(FlightMode(5)) == CommandResult.UNSUPPORTED  # ACRO


def test_takeoff_below_where_it_is_is_accepted_and_it_stays_on_the_ground() -> None:
    sim = Simulation(default_scenario(1))
    ap = sim.autopilots[0]
    assert ap.arm(True) == CommandResult.ACCEPTED
    assert ap.takeoff(sim.origin.alt_m - 5.0, sim.origin.alt_m) == CommandResult.ACCEPTED
    assert ap.messages[-1][1] == "Already higher than takeoff altitude"
    sim.step(int(3.0 / sim.dt_s))
    assert ap.landed and sim.x[0, 2] == pytest.approx(0.0, abs=1e-6)


def test_offboard_loss_without_rc_descends_at_once_in_posctl_and_disarms_on_the_ground() -> None:
    """As PX4 v1.16 SIH with no RC: "Failsafe activated", POSCTL, down with no LANDING state."""
    sim = flying()
    ap = sim.autopilots[0]
    stream(sim, 0.5, VEL_ONLY)
    assert ap.set_mode(OFFBOARD) == CommandResult.ACCEPTED
    stream(sim, 1.0, VEL_ONLY)
    t_last = sim.t_s
    sim.step(int(1.2 / sim.dt_s))
    assert ap.mode == POSCTL and ap.failsafe
    assert any(t == "Failsafe activated" for _s, t in ap.messages)
    states = set()
    while ap.armed and sim.t_s - t_last < 20.0:
        states.add(ap.landed_state.name)
        sim.step(10)
    assert not ap.armed and sim.x[0, 2] == pytest.approx(0.0, abs=1e-6)
    assert "LANDING" not in states and "IN_AIR" in states


@pytest.mark.parametrize("action, mode", [(5, LOITER), (4, LAND)])
def test_offboard_loss_flies_com_obl_rc_act(action: int, mode: FlightMode) -> None:
    """COM_OBL_RC_ACT 5 holds where the vehicle is (PX4 v1.16 SIH does, side by side in
    tests/conformance), 4 lands."""
    sim = flying()
    ap = sim.autopilots[0]
    assert ap.set_param("COM_OBL_RC_ACT", action)
    stream(sim, 0.5, VEL_ONLY)
    assert ap.set_mode(OFFBOARD) == CommandResult.ACCEPTED
    stream(sim, 1.0, VEL_ONLY, vel=(1.0, 0.0, 0.0))
    z_loss = float(sim.x[0, 2])
    sim.step(int(1.2 / sim.dt_s))
    assert ap.mode == mode and not ap.failsafe
    assert any(t == "Failsafe activated" for _s, t in ap.messages)
    sim.step(int(8.0 / sim.dt_s))
    if action == 5:
        assert ap.armed and abs(float(sim.x[0, 2]) - z_loss) < 0.2
        assert np.linalg.norm(sim.x[0, 3:6]) < 0.1  # still
    else:
        assert ap.landed


def test_com_obl_rc_act_values_not_simulated_are_refused() -> None:
    ap = flying().autopilots[0]
    for value in (1, 2, 3, 6, 7, 4.5):
        assert not ap.set_param("COM_OBL_RC_ACT", value)
    assert ap.params["COM_OBL_RC_ACT"] == 0
    assert any("COM_OBL_RC_ACT" in t for _s, t in ap.messages)


@pytest.mark.parametrize("height_m, speed_m_s, heading_rad",
                         [(1.27, 3.5, 1.0), (1.5, 3.5, 0.0), (1.0, 2.5, 2.5)])
def test_a_landing_that_touches_down_sliding_is_detected_and_disarms(
        height_m: float, speed_m_s: float, heading_rad: float) -> None:
    """LAND from low while flying sideways (as after an avoidance): the vehicle touches
    down away from where LAND began, rests there, is detected as landed and disarms.
    (Before the hold point followed the touchdown, 26 of 48 such landings never rested:
    the vehicle tilted back towards the hold point, lifted on the extra thrust, and sat
    armed on the ground.)"""
    sim = flying()
    ap = sim.autopilots[0]
    stream(sim, 0.5, VEL_ONLY)
    assert ap.set_mode(OFFBOARD) == CommandResult.ACCEPTED
    stream(sim, (-float(sim.x[0, 2]) - height_m) / 0.7, VEL_ONLY, vel=(0.0, 0.0, 0.7))
    stream(sim, 1.5, VEL_ONLY, vel=(speed_m_s * math.cos(heading_rad),
                                    speed_m_s * math.sin(heading_rad), 0.0))
    assert ap.land() == CommandResult.ACCEPTED
    t0 = sim.t_s
    while ap.armed and sim.t_s - t0 < 25.0:
        sim.step(10)
    assert not ap.armed and ap.landed, (sim.t_s - t0, sim.x[0, 0:3])
    assert sim.collisions == []


def test_preflight_auto_disarm_after_com_disarm_prflt() -> None:
    sim = Simulation(default_scenario(1))
    ap = sim.autopilots[0]
    ap.arm(True)
    sim.step(int(9.5 / sim.dt_s))
    assert ap.armed
    sim.step(int(1.0 / sim.dt_s))
    assert not ap.armed


def test_land_detects_landing_and_disarms_com_disarm_land_later() -> None:
    sim = flying()
    ap = sim.autopilots[0]
    assert ap.land() == CommandResult.ACCEPTED
    landed_at = None
    for _ in range(int(15 / 0.02)):
        sim.step(10)
        if landed_at is None and ap.landed:
            landed_at = sim.t_s
        if not ap.armed:
            break
    assert landed_at is not None and not ap.armed
    assert sim.t_s - landed_at == pytest.approx(2.0, abs=0.05)
    assert sim.x[0, 2] == pytest.approx(0.0, abs=1e-9)


def test_velocity_setpoints_are_limited_by_mpc_params() -> None:
    sim = flying()
    ap = sim.autopilots[0]
    assert ap.set_param("MPC_XY_VEL_MAX", 2.0)
    stream(sim, 0.5, VEL_ONLY)
    ap.set_mode(OFFBOARD)
    stream(sim, 6.0, VEL_ONLY, vel=(6.0, 8.0, 0.0))
    assert float(np.hypot(sim.x[0, 3], sim.x[0, 4])) == pytest.approx(2.0, abs=0.05)
    assert math.atan2(sim.x[0, 4], sim.x[0, 3]) == pytest.approx(math.atan2(8, 6), abs=0.02)
