"""The plan verification (offboard.planning.trajopt.verify), on plans whose truth is known
in closed form: a hover, and a climb at constant acceleration under constant thrust.

A plan that is what its inputs fly passes; each way a plan can be wrong (a state its
inputs do not reach, a bound passed between samples, a goal missed, two vehicles too
close, a terrain or a zone too near) fails with a message that names it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from offboard.common.airframe import GRAVITY_M_S2, load_airframe
from offboard.common.geometry import NoFlyZone
from offboard.planning.trajopt.formulation import Limits, Task
from offboard.planning.trajopt.model import QuadModel
from offboard.planning.trajopt.params import TrajectoryParams
from offboard.planning.trajopt.planfile import Plan
from offboard.planning.trajopt.verify import verify_plan

PARAMS = TrajectoryParams(drag=False, rotor_speed_max_rad_s=1207.37)
AF = load_airframe(PARAMS.airframe)
MODEL = QuadModel.from_airframe(AF, drag=False)
LIMITS = Limits.of(AF, PARAMS)
HZ = 100.0


def climb_plan(starts: np.ndarray, accel_up: float, tf: float) -> tuple[Plan, np.ndarray]:
    """Level flight straight up at constant ``accel_up`` (0: a hover) from each start; the
    exact solution of the model under constant U1 = m (g + a). Returns the plan and each
    vehicle's end point."""
    t = np.linspace(0.0, tf, round(tf * HZ) + 1)
    v = len(starts)
    x = np.zeros((v, len(t), 12))
    x[:, :, 0:3] = starts[:, None, :]
    x[:, :, 2] -= 0.5 * accel_up * t[None, :] ** 2
    x[:, :, 5] = -accel_up * t[None, :]
    u = np.zeros((v, len(t), 4))
    u[:, :, 0] = MODEL.mass_kg * (GRAVITY_M_S2 + accel_up)
    return Plan(t, x, u, {"vehicles": [f"v{i}" for i in range(v)]}), x[:, -1, 0:3].copy()


def task(starts: np.ndarray, goals: np.ndarray, zones: tuple[NoFlyZone, ...] = ()) -> Task:
    n = len(starts)
    return Task(tuple(f"v{i}" for i in range(n)), starts, goals, np.zeros(n), None, None,
                zones, ())


def verify(plan: Plan, tk: Task, params: TrajectoryParams = PARAMS):
    return verify_plan(plan, tk, params, MODEL, LIMITS)


STARTS = np.array([[0.0, 0.0, -3.0], [0.0, 3.0, -3.0]])


def test_a_plan_its_inputs_fly_passes_with_defects_at_rounding() -> None:
    plan, ends = climb_plan(STARTS, 1.5, 2.0)  # 3 m/s up at the end, within 5 m/s
    v = verify(plan, task(STARTS, ends))
    assert v.passed, v.failures
    assert v.defects["position"] < 1e-9 and v.defects["velocity"] < 1e-9
    assert v.final_position_error_m < 1e-9
    assert v.min_separation_m == pytest.approx(3.0)


def test_a_state_the_inputs_do_not_reach_fails_as_a_defect() -> None:
    # the same climb, but U1 says hover: the states climb, the inputs do not
    plan, ends = climb_plan(STARTS, 1.5, 2.0)
    u = plan.control.copy()
    u[:, :, 0] = MODEL.hover_thrust_N
    v = verify(replace(plan, control=u), task(STARTS, ends))
    assert not v.passed
    assert any("do not fly its states" in f for f in v.failures), v.failures
    # each interval is 10 ms: the velocity defect is a dt = 0.015 m/s, the drift of the
    # whole plan about what 2 s at 1.5 m/s^2 less would miss (3 m)
    assert v.defects["velocity"] == pytest.approx(1.5 / HZ, rel=1e-6)
    assert v.position_drift_bound_m > 1.0


def test_one_sample_off_its_path_fails() -> None:
    plan, ends = climb_plan(STARTS, 1.0, 2.0)
    x = plan.state.copy()
    x[1, 100, 1] += 0.3  # 0.3 m east at t = 1 s, and back
    v = verify(replace(plan, state=x), task(STARTS, ends))
    assert not v.passed
    assert v.defects["position"] == pytest.approx(0.3, rel=1e-6)
    assert v.defect_at["position"][0] == 1


def test_a_bound_passed_on_the_dense_grid_is_named() -> None:
    plan, ends = climb_plan(STARTS, 3.0, 2.0)  # 6 m/s up at the end: past 5 m/s
    v = verify(plan, task(STARTS, ends))
    assert any(f.startswith("velocity down 20.00 % past its bound") for f in v.failures), \
        v.failures
    assert v.worst_bound_share == pytest.approx(0.2, abs=1e-9)


def test_a_missed_goal_close_vehicles_and_a_zone_fail() -> None:
    plan, ends = climb_plan(STARTS, 1.0, 2.0)
    v = verify(plan, task(STARTS, ends + np.array([0.5, 0.0, 0.0])))
    assert any("final position error 0.500 m" in f for f in v.failures), v.failures
    close = np.array([[0.0, 0.0, -3.0], [0.0, 0.3, -3.0]])
    plan2, ends2 = climb_plan(close, 1.0, 2.0)
    v = verify(plan2, task(close, ends2))
    assert any("separation 0.300 m < 0.5 m" in f for f in v.failures), v.failures
    zone = NoFlyZone(1, (0.0, 0.0), 1.0, height_m=100.0)
    v = verify(plan, task(STARTS, ends, (zone,)))
    assert v.no_fly_clearance_m == pytest.approx(-1.0)
    assert any("enters a no-fly zone" in f for f in v.failures), v.failures


def test_verification_integrates_at_1_khz_or_finer() -> None:
    plan, ends = climb_plan(STARTS[:1], 0.0, 1.0)
    v = verify(plan, task(STARTS[:1], ends))
    assert v.substeps == math.ceil(1000.0 / HZ)
    assert v.passed
