"""Seed 004's three planners flown on the lockstep harness, judged on the simulator's
truth log (never on the service's own figures).

* A* keeps a formation: four vehicles in a line, 5 m apart, fly past three pillars
  and a sphere shuttling across their way, then 80 m of open air. Once no vehicle has
  been within 10 m of an obstacle's surface for ``settle_s``, the formation error on
  the true positions stays under 2 m. (Planning each vehicle's own path, as A* did,
  left 4 m.)
* Without the safety filter, the geometric and repulsion methods' own commands keep
  every pair at 0.9 ``d_safe_vehicle_m`` or more on an eight-vehicle swap through one
  centre, and every vehicle reaches its goal. (They collided, or stalled.)
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offboard.commands.fly import without_safety_filter
from offboard.harness.evaluate import Job, run_job
from sitl_sim.scenario import parse_scenario
from sitl_sim.world import obstacle_clearance_m
from tests.integration.truthlog import Truth, read_truth

REPO = Path(__file__).resolve().parents[2]

OFFSETS = [[0.0, -7.5, 0.0], [0.0, -2.5, 0.0], [0.0, 2.5, 0.0], [0.0, 7.5, 0.0]]
FORMATION = """
[mission]
name = "formation_reform"
origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }
takeoff_alt_m = 5.0
time_limit_s = 90.0
log_path = "logs/formation_reform.mcap"

[[vehicles]]
name = "uav1"
spawn_ned_m = [0.0, -7.5, 0.0]
[[vehicles]]
name = "uav2"
spawn_ned_m = [0.0, -2.5, 0.0]
[[vehicles]]
name = "uav3"
spawn_ned_m = [0.0, 2.5, 0.0]
[[vehicles]]
name = "uav4"
spawn_ned_m = [0.0, 7.5, 0.0]

[formation]
offsets_ned_m = [[0.0, -7.5, 0.0], [0.0, -2.5, 0.0], [0.0, 2.5, 0.0], [0.0, 7.5, 0.0]]

[goal]
point_ned_m = [130.0, 0.0, -5.0]
radius_m = 1.5
hold_s = 1.0

[planner]
kind = "astar"

[safety]
v_max_m_s = 5.0
d_safe_obstacle_m = 3.0
d_safe_vehicle_m = 2.5
min_obstacle_clearance_m = 1.0
min_separation_m = 2.25
max_formation_error_m = 2.0
settle_s = 5.0

[sim]
airframe = "seed002_1p4kg"

[[world.obstacles]]
id = 1
kind = "cylinder"
center_ned_m = [15.0, 4.0, 0.0]
radius_m = 1.0
height_m = 20.0

[[world.obstacles]]
id = 2
kind = "cylinder"
center_ned_m = [25.0, -6.0, 0.0]
radius_m = 1.0
height_m = 20.0

[[world.obstacles]]
id = 3
kind = "cylinder"
center_ned_m = [35.0, 3.0, 0.0]
radius_m = 1.0
height_m = 20.0

[[world.obstacles]]
id = 4
kind = "sphere"            # shuttles across the way at x = 45 m, 4 m/s
center_ned_m = [45.0, 18.0, -5.0]
radius_m = 1.0
path_ned_m = [[45.0, -18.0, -5.0]]
path_speed_m_s = 4.0
"""


def _fly(tmp_path: Path, name: str, text: str, planner: str) -> tuple[dict[str, Any], Truth]:
    src = tmp_path / f"{name}.toml"
    src.write_text(text)
    truth = tmp_path / f"{name}_{planner}.truth.mcap"
    row = run_job(Job(name, text, str(src), planner, 0, 3.0, 1.0, truth_path=str(truth)))
    assert not row["failed"], row["failure"]
    return row, read_truth(truth)


def _mission_phase(row: dict[str, Any], truth: Truth) -> np.ndarray:
    t0, t1 = row["truth_window_s"]
    return (truth.t_s >= t0) & (truth.t_s <= t1)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_astar_keeps_the_formation_once_settled(tmp_path: Path) -> None:
    row, truth = _fly(tmp_path, "formation_reform", FORMATION, "astar")
    assert row["collisions"] == 0 and row["completed"], row["reason"]
    scenario = parse_scenario(tomllib.loads(FORMATION), "formation_reform", tmp_path)
    phase = _mission_phase(row, truth)
    t = truth.t_s[phase] - truth.t_s[phase][0]
    pos = truth.pos_ned_m[phase]
    off = np.array(OFFSETS)
    error = np.linalg.norm((pos - pos.mean(axis=1, keepdims=True)) - (off - off.mean(axis=0)),
                           axis=2).max(axis=1)
    near = np.array([obstacle_clearance_m(p, scenario.obstacles, tt).min() < 10.0
                     for p, tt in zip(pos, truth.t_s[phase])])
    settle_s = 5.0
    last = np.maximum.accumulate(np.where(near, t, -np.inf))
    settled = (t >= settle_s) & (t - last >= settle_s)
    assert float(np.diff(t)[settled[1:]].sum()) >= 5.0  # judged over 5 s or more
    assert float(error[settled].max()) < 2.0, float(error[settled].max())


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("planner", ["geometric", "repulsion"])
def test_separation_comes_first_without_the_safety_filter(tmp_path: Path, planner: str) -> None:
    text = without_safety_filter((REPO / "config" / "missions" / "swap_8.toml").read_text())
    assert tomllib.loads(text)["safety"]["filter"]["enabled"] is False
    row, truth = _fly(tmp_path, "swap_8", text, planner)
    d_safe = tomllib.loads(text)["safety"]["d_safe_vehicle_m"]
    phase = _mission_phase(row, truth)
    p = truth.pos_ned_m[phase]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=3)
    iu = np.triu_indices(p.shape[1], 1)
    assert float(d[:, iu[0], iu[1]].min()) >= 0.9 * d_safe
    assert row["collisions"] == 0
    assert row["completed"], row["reason"]
