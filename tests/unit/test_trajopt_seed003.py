"""Seed 003 end to end: the six-drone minimum-time reconfiguration solved by
``solve_plan`` (hp-adaptive Radau) and checked by the independent verification.

The mesh refinement must converge to the mission's tolerance; the plan must be what its
inputs fly (RK4 per grid interval at 1 kHz), stay within its bounds, end at the goals and
keep the fleet apart, in no more than seed 003's own 7.87 s. The optimum of this problem
on t_f alone, from the finest meshes, is 7.3772 s; the input penalty
(``input_weight``) may move it by 0.1 % at most."""

from __future__ import annotations

from pathlib import Path

import pytest

from offboard.mission import load_mission
from offboard.planning.trajopt.offline import params_of, solve_plan, task_from_mission
from offboard.planning.trajopt.verify import verify_plan

REPO = Path(__file__).resolve().parents[2]
SEED003 = REPO / "config" / "missions" / "seed003_reconfiguration.toml"
TF_UNREGULARISED_S = 7.3772  # t_f alone, the refinement run to 0.14 ms segments


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_seed003_converges_and_verifies() -> None:
    mission = load_mission(SEED003)
    params = params_of(mission)
    task = task_from_mission(mission)
    res = solve_plan(task, params, mission.name)

    last = res.result.iterations[-1]
    assert res.result.converged
    assert res.plan.meta["ipopt_status"] == "Solve_Succeeded"
    assert last.max_error <= params.tolerance
    assert res.plan.meta["max_error"] <= params.tolerance

    tf = res.plan.tf_s
    assert tf <= 7.87  # seed 003's t_f*
    assert abs(tf - TF_UNREGULARISED_S) <= 1e-3 * TF_UNREGULARISED_S

    v = verify_plan(res.plan, task, params, res.model, res.formulation.limits)
    assert v.passed, v.failures
    assert v.substeps / res.plan.dt_s >= 1000.0 - 1e-6  # RK4 at 1 kHz or finer
    assert v.final_position_error_m <= 0.1
    assert v.worst_bound_share <= 0.01
    assert v.min_separation_m is not None and v.min_separation_m >= 0.5
    assert v.position_drift_bound_m <= params.verify_drift_m
