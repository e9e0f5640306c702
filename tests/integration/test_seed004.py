"""Seed 004's findings, flown: the suite's fast form (missions (a)-(c), every planner) as
the documentation gives the command, once, judged on the simulator's truth (each
flight's truth log: the vehicle's true track against the obstacles' true centres) and on
the rows it writes.

Mission (a), the goal at a static obstacle's centre: the geometric method circles the
obstacle; A* finds no path, says the goal is unreachable and ends the mission; the
repulsion method holds off outside r_s, librating in and out, until the safety layer
ends the mission: the goal lies inside the obstacle's margin. Mission (b), an obstacle
met head-on at 5 m/s: every method avoids it. Mission (c), three moving obstacles
crossing: no method collides.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offboard.harness.evaluate import ROW_FIELDS, load_suite, truth_path_of
from tests.integration.truthlog import Truth, read_truth

REPO = Path(__file__).resolve().parents[2]
SUITE = REPO / "config" / "suites" / "seed004"
#: the command as the documentation gives it (tests/integration/test_readme.py names
#: this module for it); --out and --truth-logs put what it writes in the test's directory
COMMAND = "offboard evaluate config/suites/seed004 --fast"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fast_suite(tmp_path_factory: pytest.TempPathFactory
               ) -> tuple[subprocess.CompletedProcess[str], list[dict[str, Any]], Path]:
    """(the run, its rows, the directory of its truth logs)."""
    tmp = tmp_path_factory.mktemp("seed004")
    r = subprocess.run([sys.executable, "-m", *COMMAND.split()[:1], *COMMAND.split()[1:],
                        "--out", str(tmp / "eval"), "--truth-logs", str(tmp / "truth")],
                       cwd=REPO, capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rows = json.loads((tmp / "eval" / "results.json").read_text())["rows"]
    return r, rows, tmp


def _flown(fast_suite: Any, mission: str, planner: str
           ) -> tuple[dict[str, Any], Truth, np.ndarray]:
    """(row, truth, true obstacle centre (3,)) of one flight of the fast suite."""
    _r, rows, tmp = fast_suite
    (row,) = [r for r in rows if r["mission"] == mission and r["planner"] == planner]
    truth = read_truth(truth_path_of(tmp / "truth", mission, planner, 0))
    centre = np.array(truth.obstacles[0][1][0]["center_ned_m"], dtype=float)
    return row, truth, centre


@pytest.mark.timeout(300)
def test_the_fast_suite_runs_as_the_documentation_gives_it(fast_suite: Any) -> None:
    r, rows, tmp = fast_suite
    assert "r_s violations (static obstacles)" in r.stdout, r.stdout[-3000:]
    suite = tomllib.loads((SUITE / "suite.toml").read_text())
    missions = suite["fast"]["missions"]
    assert len(rows) == len(missions) * len(suite["suite"]["planners"])
    for row in rows:  # every row of the fast form, every field
        assert set(ROW_FIELDS) <= set(row) and row["mission"] in missions
    for planner in suite["suite"]["planners"]:
        assert planner in r.stdout
    assert (tmp / "eval" / "results.png").stat().st_size > 1000


def test_a_geometric_circles_the_obstacle_on_the_goal(fast_suite: Any) -> None:
    row, truth, c = _flown(fast_suite, "a_goal_in_obstacle", "geometric")
    assert truth.collisions == [] and row["collisions"] == 0
    rel = truth.pos_ned_m[:, 0, :2] - c[:2]
    dist = np.linalg.norm(rel, axis=1)
    near = dist < 10.0
    angle = np.unwrap(np.arctan2(rel[near, 1], rel[near, 0]))
    turns = abs(angle[-1] - angle[0]) / (2 * np.pi)
    assert turns >= 1.0, turns  # round and round: marginally stable, as seed 004 found
    assert dist[near].min() > 1.0  # never within a collision of it
    assert not row["completed"]  # the goal is never reached


def test_a_astar_finds_no_path_and_ends_the_mission(fast_suite: Any) -> None:
    row, truth, c = _flown(fast_suite, "a_goal_in_obstacle", "astar")
    assert row["reason"].startswith("goal unreachable"), row["reason"]
    assert row["time_to_goal_s"] == "unreachable"
    assert truth.collisions == [] and truth.landed_and_disarmed()
    # ended when it knew, not at the 70 s time limit: disarmed within 35 s of the
    # simulation's start (take-off, under 20 s of mission, the landing)
    assert truth.t_s[np.nonzero(truth.armed[:, 0])[0][-1]] < 20.0 + 15.0
    pos = truth.pos_ned_m[-1, 0]
    assert np.linalg.norm(pos - c) > 3.0 and pos[2] > -0.2  # landed short of it


def test_a_repulsion_holds_off_outside_the_safety_distance(fast_suite: Any) -> None:
    row, truth, c = _flown(fast_suite, "a_goal_in_obstacle", "repulsion")
    assert truth.collisions == [] and not row["completed"]
    dist = np.linalg.norm(truth.pos_ned_m[:, 0] - c, axis=1)
    first = truth.t_s[int(np.argmax(dist < 10.5))]  # first within sensing range
    # held off its goal, the vehicle makes no progress and no way round reaches the goal:
    # the safety layer ends the mission as unreachable (stall_s and unreachable_s after),
    # and until then the vehicle is held off
    assert row["reason"].startswith("goal unreachable: uav1"), row["reason"]
    held = dist[(truth.t_s >= first + 5.0) & (truth.t_s < first + 20.0)]  # 5 s on, for 15 s
    assert len(held) >= 15 * 40
    assert held.min() > 3.0  # outside r_s all along, librating in and out


@pytest.mark.parametrize("planner", ["geometric", "repulsion", "astar", "nsb"])
def test_b_every_method_avoids_the_head_on_obstacle(fast_suite: Any, planner: str) -> None:
    row, truth, _c = _flown(fast_suite, "b_head_on", planner)
    assert truth.collisions == []
    assert row["truth_collisions"] == [] and row["moving_collisions"] == 0
    (enc,) = row["encounters"]
    assert enc["closest_m"] > 2.0, enc  # a collision is 1 m; evade = false: 0.1-1.4 m
    assert row["success"], row["reason"]  # and it goes on to the goal


@pytest.mark.parametrize("planner", ["geometric", "repulsion", "astar", "nsb"])
def test_c_no_method_collides_with_three_crossing_obstacles(fast_suite: Any,
                                                            planner: str) -> None:
    row, truth, _c = _flown(fast_suite, "c_three_crossing", planner)
    assert truth.collisions == []
    assert row["moving_collisions"] == 0, row["encounters"]
    assert row["truth_collisions"] == []
    assert all(e["closest_m"] is not None and e["closest_m"] > 1.0 for e in row["encounters"])


@pytest.mark.timeout(300)
def test_a_dask_cluster_gives_the_rows_of_one_local_worker(fast_suite: Any) -> None:
    """Mission (b) with nsb and A*, two repeats, on a two-worker Dask cluster: the first
    repeat's rows are the fast suite's (one local process), the second's have another
    noise seed."""
    from dask.distributed import LocalCluster

    from offboard.harness.evaluate import evaluate

    suite = load_suite(SUITE)
    suite = type(suite)(**{**suite.__dict__, "fast_missions": ("b_head_on",)})
    planners = ("nsb", "astar")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, host="127.0.0.1") as cluster:
        remote = evaluate(suite, planners, repeats=2, dask=cluster.scheduler_address, fast=True)
    remote = json.loads(json.dumps(remote))  # as results.json holds the local rows
    timing = {"wall_s", "plan_median_ms", "plan_p99_ms", "ticks_over_budget"}

    def scores(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in timing} for r in rows]

    _r, rows, _tmp = fast_suite
    local = sorted((r for r in rows if r["mission"] == "b_head_on" and r["planner"] in planners),
                   key=lambda r: r["planner"])
    assert len(remote) == 4 and len(local) == 2
    first = sorted((r for r in remote if r["repeat"] == 0), key=lambda r: r["planner"])
    assert scores(first) == scores(local)
    by = {(r["planner"], r["repeat"]): r for r in remote}
    for planner in planners:  # repeats differ in their noise seed
        assert by[(planner, 0)]["seed"] != by[(planner, 1)]["seed"]
