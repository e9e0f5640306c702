"""Seed 000's formation flown live with ``[planner] kind = "dmpc"`` in the bundled SITL,
in lockstep and over UDP at ``--speed 10``, judged on the simulator's truth log.

The three vehicles start where seed 000's do, 400 m apart; their straight references to
the formation cross 19 m apart near the goal, so the separation rows (R = 25 m) must act.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import Mission, load_mission
from offboard.planning.dmpc.planner import DmpcParams
from tests.integration.truthlog import json_messages, read_truth

REPO = Path(__file__).resolve().parents[2]
MISSION = REPO / "config" / "missions" / "seed000_formation.toml"


def straight_line_separation(mission: Mission) -> float:
    """The least distance between the vehicles if each flew straight to its slot, all
    arriving together: what the planner must avoid."""
    a = np.array([v.spawn_ned_m for v in mission.vehicles])[:, :2]
    b = mission.final_slots_ned_m()[:, :2]
    s = np.linspace(0.0, 1.0, 2001)[:, None, None]
    p = a[None] + s * (b - a)[None]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=3)
    iu = np.triu_indices(len(a), 1)
    return float(d[:, iu[0], iu[1]].min())


def judge(truth_path: Path, mission: Mission) -> float:
    truth = read_truth(truth_path)
    R = mission.safety.d_safe_vehicle_m
    assert truth.collisions == []
    sep = truth.min_separation_m()
    assert sep >= R, sep  # seed 000's R, over the whole flight, from ground truth
    slots = mission.final_slots_ned_m()
    closest = np.linalg.norm(truth.pos_ned_m - slots[None], axis=2).min(axis=0)
    assert np.all(closest <= mission.goal.radius_m), closest
    assert truth.landed_and_disarmed()
    return sep


def check_diagnostics(log: Path) -> dict[str, object]:
    """The planner's solver statistics went out with the setpoints and were recorded."""
    ticks = [d for topic, _t, d in json_messages(log, ["/planner/tick"])
             if d.get("planner") == "dmpc"]
    assert ticks
    diag = [t["diagnostics"] for t in ticks if t.get("diagnostics", {}).get("decisions")]
    assert diag, "no decision was recorded"
    last = diag[-1]
    for key in ("nash_iterations", "converged", "solve_ms", "osqp_ms", "cost", "status",
                "fallbacks"):
        assert key in last, (key, last)
    assert last["decisions"] >= 30  # one a second over the flight
    assert all(d["osqp_ms"] <= d["solve_ms"] for d in diag)
    return last


def test_the_mission_needs_the_separation_rows() -> None:
    m = load_mission(MISSION)
    assert m.planner.kind == "dmpc" and isinstance(m.planner.params, DmpcParams)
    assert m.safety.d_safe_vehicle_m == 25.0
    # flown straight, the references would come within 19 m of each other
    assert straight_line_separation(m) < m.safety.d_safe_vehicle_m - 5.0


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_dmpc_flies_seed000_in_lockstep_keeping_R(tmp_path: Path) -> None:
    m = load_mission(MISSION)
    log = tmp_path / "flight.mcap"
    flight = fly_lockstep(m, log_path=log, truth_path=tmp_path / "truth.mcap")
    assert flight.result.success, flight.result.reason
    judge(tmp_path / "truth.mcap", m)  # measured 27.67 m
    last = check_diagnostics(log)
    assert last["fallbacks"] == 0, last
    replay_check(log)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_dmpc_flies_seed000_over_udp_at_speed_10_keeping_R(tmp_path: Path) -> None:
    text = MISSION.read_text().replace("[mission]\n", "[mission]\nclient_base_port = 30740\n", 1)
    path = tmp_path / "seed000_formation.toml"
    path.write_text(text)
    m = load_mission(path)
    log = tmp_path / "flight.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(path), "--sitl",
                        "--speed", "10", "--log", str(log), "--no-live"],
                       capture_output=True, text=True, timeout=280, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout
    judge(tmp_path / "flight.truth.mcap", m)  # measured 27.70-27.74 m
    check_diagnostics(log)
    replay_check(log)


def replay_check(log: Path) -> None:
    """``offboard replay --check``: the recorded frames through the pipeline again give
    every recorded setpoint, bit for bit."""
    r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(log), "--check"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical to the recording" in r.stdout
