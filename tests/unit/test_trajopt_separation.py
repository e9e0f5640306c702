"""The separation constraint binds when the geometry needs it: two drones of seed 003
fly head-on past each other on lines 0.3 m apart, which the straight-line guess would
keep at 0.3 m. The plan keeps seed 003's d_min = 0.5 m on its dense grid, as the
independent verification measures it, and passes the verification."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from offboard.mission import load_mission
from offboard.planning.trajopt.offline import params_of, solve_plan, task_from_mission
from offboard.planning.trajopt.verify import verify_plan

REPO = Path(__file__).resolve().parents[2]
SEED003 = REPO / "config" / "missions" / "seed003_reconfiguration.toml"

PAIR = '''[[vehicles]]
name = "d1"
spawn_ned_m = [0.0, 0.0, 0.0]
goal_ned_m = [10.0, 0.0, -3.0]
[[vehicles]]
name = "d2"
spawn_ned_m = [10.0, 0.3, 0.0]
goal_ned_m = [0.0, 0.3, -3.0]

'''


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_head_on_pair_is_kept_d_min_apart(tmp_path: Path) -> None:
    text = SEED003.read_text()
    text = text[:text.index("[[vehicles]]")] + PAIR + text[text.index("[goal]"):]
    path = tmp_path / "pair.toml"
    path.write_text(text)
    mission = load_mission(path)
    params = params_of(mission)
    task = task_from_mission(mission)
    res = solve_plan(task, params, mission.name)
    assert res.result.converged
    assert res.formulation.n_slots == 2  # the pair needs its separation: a slot each
    pos = res.plan.state[:, :, 0:3]
    gap = np.linalg.norm(pos[0] - pos[1], axis=1)
    assert gap.min() >= params.separation_m - 1e-3
    assert gap.min() < params.separation_m + 0.2  # it binds: they pass close, not wide

    v = verify_plan(res.plan, task, params, res.model, res.formulation.limits)
    assert v.passed, v.failures
    assert v.min_separation_m is not None and v.min_separation_m >= params.separation_m
    assert v.final_position_error_m <= 0.1
