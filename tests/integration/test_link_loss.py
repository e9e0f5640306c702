"""Link liveness: packet loss does not end a flight; a link that really stops does, in time.

A vehicle is lost when no valid frame of it arrived for ``link_timeout_s`` (3 s by
default). Telemetry streams at about 100 frames a second, so at 30 % loss the chance
that 3 s pass without one is 0.3^300: a lossy link is never taken for a lost one.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.harness.lockstep import fly_lockstep, load_sim_scenario
from offboard.mission import load_mission
from tests.integration.truthlog import json_messages, read_truth
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"
LOSS, LATENCY_MS = 0.3, 100.0


GOAL_NED_M = np.array([40.0, 0.0, -4.0])  # the demo's goal point, its triangle's centre
CIRCUMRADIUS_M, GOAL_RADIUS_M = 3.0, 1.0


def _judge_lossy_flight(log: Path, truth_path: Path) -> None:
    """On the simulator's truth: the triangle's centroid came within the goal radius of
    the goal point with every vehicle at its vertex distance from it, nothing touched
    anything, and every vehicle landed and disarmed. On the flight log's phases: the
    sequence ran to its end without an abort, so no link was taken for lost. (The
    service's own bounds are not judged here: with a 200 ms loop delay the demo's 1 m
    clearance bound can be missed, and the service then exits 1, as it should.)"""
    truth = read_truth(truth_path)
    centroid = truth.pos_ned_m.mean(axis=1)
    near = np.linalg.norm(centroid - GOAL_NED_M, axis=1) <= GOAL_RADIUS_M
    assert near.any(), np.linalg.norm(centroid - GOAL_NED_M, axis=1).min()
    radii = np.linalg.norm(truth.pos_ned_m[near] - GOAL_NED_M, axis=2)
    assert (np.abs(radii - CIRCUMRADIUS_M) <= GOAL_RADIUS_M).all(axis=1).any()
    assert truth.collisions == []
    assert truth.landed_and_disarmed()
    phases = [d["phase"] for _topic, _t, d in json_messages(log, ["/planner/phase"])]
    assert "abort" not in phases, phases
    assert {"mission", "land"} <= set(phases) and phases[-1] == "done", phases


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_thirty_percent_loss_and_100_ms_latency_in_lockstep(tmp_path: Path) -> None:
    mission = load_mission(DEMO)
    scenario = load_sim_scenario(mission, loss=LOSS, latency_ms=LATENCY_MS)
    assert all(v.link.loss == LOSS for v in scenario.vehicles)
    fly_lockstep(mission, tmp_path / "f.mcap", scenario=scenario, seed=5,
                 truth_path=tmp_path / "truth.mcap")
    _judge_lossy_flight(tmp_path / "f.mcap", tmp_path / "truth.mcap")


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_thirty_percent_loss_and_100_ms_latency_over_udp(tmp_path: Path) -> None:
    mission = tmp_path / "demo.toml"
    # the planner's budget is one tick period (the most a mission may give), not the
    # 20 ms default: at --speed 2 that is 10 ms of the machine's time, and on a clean-clone
    # run with the suite's other workers busy on both cores (PX4's instances beside it
    # then at twice real time) NSB overran it five times in a row 2 s into the mission (a
    # planner fault, the safe outcome, but not what this test looks at: the links)
    text = DEMO.read_text().replace(
        "[mission]\n", f"[mission]\nclient_base_port = {next_ports().client_base}\n", 1
    ).replace('kind = "nsb"\nrate_hz = 25\n', 'kind = "nsb"\nrate_hz = 25\nbudget_s = 0.04\n')
    assert "budget_s = 0.04" in text
    mission.write_text(text)
    log = tmp_path / "flight.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mission), "--sitl",
                        "--speed", "2", "--loss", str(LOSS), "--latency-ms", str(LATENCY_MS),
                        "--seed", "5", "--log", str(log), "--no-live"],
                       capture_output=True, text=True, timeout=220, cwd=REPO)
    assert r.returncode in (0, 1), r.stdout + r.stderr  # 1: a bound of the service's own
    _judge_lossy_flight(log, tmp_path / "flight.truth.mcap")


OUTAGE_AT_S = 12.0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_link_that_stops_is_declared_lost_within_the_timeout_and_reported_armed(
        tmp_path: Path) -> None:
    text = DEMO.read_text().replace(
        'name = "uav2"\n', f'name = "uav2"\nlink = {{ outage_after_s = {OUTAGE_AT_S} }}\n', 1)
    path = tmp_path / "outage.toml"
    path.write_text(text)
    mission = load_mission(path)
    log, truth_path = tmp_path / "f.mcap", tmp_path / "truth.mcap"
    flight = fly_lockstep(mission, log, truth_path=truth_path)
    r = flight.result
    assert not r.success and r.lost_vehicles == ["uav2"]
    assert r.reason.startswith("uav2: link lost (no valid frame for 3.0 s")
    report = {a.name: a for a in r.left_armed}
    assert set(report) == {"uav2"} and report["uav2"].lost
    assert "last known: armed, in air, mode px4:offboard" in report["uav2"].detail
    # in a lockstep log, log_time is vehicle time: the abort began within the timeout
    abort_ns = next(t for _topic, t, d in json_messages(log, ["/planner/phase"])
                    if d["phase"] == "abort")
    assert OUTAGE_AT_S < abort_ns / 1e9 <= OUTAGE_AT_S + mission.link_timeout_s + 0.05
    truth = read_truth(truth_path)
    assert truth.collisions == []
    others = [i for i, n in enumerate(truth.names) if n != "uav2"]
    assert not truth.armed[-1, others].any() and truth.on_ground[-1, others].all()
