"""Seed 004's findings, flown: the suite's missions on the lockstep harness, judged on the
simulator's truth (the vehicle's true track against the obstacles' true centres).

Mission (a), the goal at a static obstacle's centre: the geometric method circles the
obstacle; A* finds no path, says the goal is unreachable and ends the mission; the
repulsion method holds off outside r_s, librating in and out, until the safety layer
ends the mission: the goal lies inside the obstacle's margin. Mission (b), an obstacle
met head-on at 5 m/s: every method avoids it. Mission (c), three moving obstacles
crossing: no method collides. (The command's fast form runs as the documentation
gives it in tests/integration/test_readme.py, which also checks its results.json.)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offboard.fleet import Fleet
from offboard.harness.evaluate import Job, load_suite, run_job
from offboard.harness.lockstep import Lockstep
from offboard.service import build_planner

REPO = Path(__file__).resolve().parents[2]
SUITE = REPO / "config" / "suites" / "seed004"


def _job(mission: str, planner: str) -> Job:
    suite = load_suite(SUITE)
    name, src, text = next(m for m in suite.missions if m[0] == mission)
    return Job(name, text, src, planner, 0, suite.rs_m, suite.collision_m)


def _flown(mission: str, planner: str) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """(row, true vehicle positions (T, 3), true obstacle centre (3,)) of one flight."""
    from offboard.harness import evaluate as ev

    job = _job(mission, planner)
    m, scenario, _budget = ev._mission_for(job)
    harness = Lockstep(m, scenario, seed=scenario.sensor.seed)
    track: list[np.ndarray] = []
    harness.on_step = lambda: track.append(harness.sim.x[0, 0:3].copy())
    harness.open()
    try:
        result = Fleet(m, harness.links(), build_planner(m), clock=harness.clock).run()
    finally:
        harness.close()
    centre = np.array(scenario.obstacles[0].center_ned_m)
    return {"result": result, "collisions": harness.sim.collisions}, np.array(track), centre


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_geometric_circles_the_obstacle_on_the_goal() -> None:
    out, pos, c = _flown("a_goal_in_obstacle", "geometric")
    assert out["collisions"] == []
    rel = pos[:, :2] - c[:2]
    dist = np.linalg.norm(rel, axis=1)
    near = dist < 10.0
    angle = np.unwrap(np.arctan2(rel[near, 1], rel[near, 0]))
    turns = abs(angle[-1] - angle[0]) / (2 * np.pi)
    assert turns >= 1.0, turns  # round and round: marginally stable, as seed 004 found
    assert dist[near].min() > 1.0  # never within a collision of it
    assert not out["result"].success  # the goal is never reached


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_astar_finds_no_path_and_ends_the_mission() -> None:
    out, pos, c = _flown("a_goal_in_obstacle", "astar")
    r = out["result"]
    assert not r.success and r.reason.startswith("goal unreachable"), r.reason
    assert r.mission_time_s < 20.0  # ended when it knew, not at the 70 s time limit
    assert out["collisions"] == [] and r.left_armed == []
    assert np.linalg.norm(pos[-1] - c) > 3.0 and pos[-1][2] > -0.2  # landed short of it


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_repulsion_holds_off_outside_the_safety_distance() -> None:
    out, pos, c = _flown("a_goal_in_obstacle", "repulsion")
    assert out["collisions"] == [] and not out["result"].success
    dist = np.linalg.norm(pos - c, axis=1)
    first = int(np.argmax(dist < 10.5))  # first within sensing range
    # held off its goal, the vehicle makes no progress and no way round reaches the goal:
    # the safety layer ends the mission as unreachable (stall_s and unreachable_s after),
    # and until then the vehicle is held off
    r = out["result"]
    assert r.reason.startswith("goal unreachable: uav1"), r.reason
    held = dist[first + 500: first + 500 + 1500]  # from 5 s after, for 15 s
    assert len(held) == 1500
    assert held.min() > 3.0  # outside r_s all along, librating in and out


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("planner", ["geometric", "repulsion", "astar", "nsb"])
def test_b_every_method_avoids_the_head_on_obstacle(planner: str) -> None:
    row = run_job(_job("b_head_on", planner))
    assert row["truth_collisions"] == [] and row["moving_collisions"] == 0
    (enc,) = row["encounters"]
    assert enc["closest_m"] > 2.0, enc  # a collision is 1 m; evade = false: 0.1-1.4 m
    assert row["success"], row["reason"]  # and it goes on to the goal


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("planner", ["geometric", "repulsion", "astar"])
def test_c_no_method_collides_with_three_crossing_obstacles(planner: str) -> None:
    row = run_job(_job("c_three_crossing", planner))
    assert row["moving_collisions"] == 0, row["encounters"]
    assert row["truth_collisions"] == []
    assert all(e["closest_m"] is not None and e["closest_m"] > 1.0 for e in row["encounters"])


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_dask_cluster_gives_the_rows_of_one_local_worker() -> None:
    from dask.distributed import LocalCluster

    from offboard.harness.evaluate import evaluate

    suite = load_suite(SUITE)
    suite = type(suite)(**{**suite.__dict__, "fast_missions": ("b_head_on",)})
    planners = ("nsb", "astar")
    local = evaluate(suite, planners, repeats=2, workers=1, fast=True)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, host="127.0.0.1") as cluster:
        remote = evaluate(suite, planners, repeats=2, dask=cluster.scheduler_address, fast=True)
    timing = {"wall_s", "plan_median_ms", "plan_p99_ms", "ticks_over_budget"}

    def scores(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in timing} for r in rows]

    assert len(local) == 4
    assert scores(remote) == scores(local)
    assert local[0]["seed"] != local[1]["seed"]  # repeats differ in their noise seed
