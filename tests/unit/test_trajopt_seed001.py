"""Seed 001 end to end: the six-drone leader-follower formation over the terrain and
around the no-fly zones, solved by ``solve_plan`` (hp-adaptive Gauss collocation, fixed
t_f = 330 s, energy cost) and checked by the independent verification.

The mesh refinement must converge to the mission's tolerance, and the plan must meet
seed 001's own results as the verification measures them from the plan's arrays alone
(RK4 per grid interval at 1 kHz, the dense grid's bounds and clearances): arrival at
exactly 330 s, a final position error under 0.1 m, a formation geometry error under
0.05 m, more than 5 m above the terrain, outside the no-fly zones, and every input
within its bound."""

from __future__ import annotations

from pathlib import Path

import pytest

from offboard.mission import load_mission
from offboard.planning.trajopt.formulation import input_bounds
from offboard.planning.trajopt.offline import params_of, solve_plan, task_from_mission
from offboard.planning.trajopt.verify import verify_plan

REPO = Path(__file__).resolve().parents[2]
SEED001 = REPO / "config" / "missions" / "seed001_formation.toml"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_seed001_converges_and_verifies() -> None:
    mission = load_mission(SEED001)
    params = params_of(mission)
    assert params.problem == "leader_follower" and params.method == "gauss"
    task = task_from_mission(mission)
    assert task.n == 6
    res = solve_plan(task, params, mission.name)

    last = res.result.iterations[-1]
    assert res.result.converged
    assert res.plan.meta["ipopt_status"] == "Solve_Succeeded"
    assert last.max_error <= params.tolerance
    assert res.plan.meta["max_error"] <= params.tolerance
    assert res.formulation.n_slots == 1  # the leader's problem alone

    assert res.plan.tf_s == pytest.approx(330.0, abs=1e-9)  # seed 001's time of arrival

    _lo, hi = input_bounds(res.formulation.airframe, params)
    assert list(hi) == [21.03, 0.67, 0.67, 0.1]  # seed 001's table (U4 the mission's)
    assert list(res.formulation.limits.u_max) == list(hi)
    v = verify_plan(res.plan, task, params, res.model, res.formulation.limits)
    assert v.passed, v.failures
    assert v.substeps / res.plan.dt_s >= 1000.0 - 1e-6  # RK4 at 1 kHz or finer
    assert v.position_drift_bound_m <= params.verify_drift_m
    assert v.final_position_error_m < 0.1
    assert v.formation_error_m is not None and v.formation_error_m < 0.05
    assert v.terrain_clearance_m is not None and v.terrain_clearance_m > 5.0
    assert v.no_fly_clearance_m is not None and v.no_fly_clearance_m >= 0.0
    assert v.worst_bound_share <= params.verify_bound_share
    assert v.min_separation_m is not None and v.min_separation_m >= params.separation_m
