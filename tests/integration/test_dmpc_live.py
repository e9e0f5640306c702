"""Seed 000's formation flown live with ``[planner] kind = "dmpc"`` in the bundled SITL,
in lockstep and over UDP at ``--speed 5``, judged on the simulator's truth log.

The three vehicles start where seed 000's do, 400 m apart; their straight references to
the formation cross 19 m apart near the goal, so the separation rows (R = 25 m) must act.
Over UDP the decisions run in a worker process beside the tick; at ``--speed 5`` a
decision has a fifth of a second of wall time before it is due, and many come late.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import Mission, load_mission
from offboard.planning.dmpc.planner import DmpcParams
from tests.integration.truthlog import json_messages, read_truth
from tests.ports import next_ports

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


def check_diagnostics(log: Path, min_decisions: int = 30) -> dict[str, object]:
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
    assert last["decisions"] >= min_decisions  # one a second over the flight, in time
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


@pytest.mark.realtime  # over UDP at --speed 4 or more: 50 ms of wall time is 0.5 s
# in the real autopilots' group, one at a time (tests/conftest.py): beside PX4's
# instances, whose threads run SCHED_FIFO ahead of this test's niceness, three
# clean-clone runs in a row stalled a tick of this or the other speed-5 flight past a
# vehicle's offboard timeout or the planner's budget
@pytest.mark.alone
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_dmpc_flies_seed000_over_udp_at_speed_5_keeping_R(tmp_path: Path) -> None:
    text = MISSION.read_text().replace("[mission]\n", f"[mission]\nclient_base_port = {next_ports().client_base}\n", 1)
    path = tmp_path / "seed000_formation.toml"
    path.write_text(text)
    m = load_mission(path)
    log = tmp_path / "flight.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(path), "--sitl",
                        "--speed", "5", "--log", str(log), "--no-live"],
                       capture_output=True, text=True, timeout=280, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout
    judge(tmp_path / "flight.truth.mcap", m)  # measured 27.71 m
    # decisions of 55-540 ms of wall time, due 200 ms after they were asked for: on a
    # loaded machine some come late, and the tick follows the plan before them meanwhile
    last = check_diagnostics(log, min_decisions=15)
    assert last["runs"] == "worker process" and last["dropped"] == 0, last
    ticks = [d for _topic, _t, d in json_messages(log, ["/planner/tick"])
             if d.get("planner") == "dmpc"]
    plan_ms = np.array([t["plan_s"] for t in ticks if t.get("plan_s") is not None]) * 1e3
    assert np.median(plan_ms) < 1.0, np.median(plan_ms)  # measured 0.28 ms (p99 1.8 ms)
    # a replay commits every decision when it is due: it is the flight until the first
    # decision that came late (the flight waited for it on the wall clock)
    replay_check(log, until_s=first_late_s(log))


def first_late_s(log: Path) -> float:
    """The vehicle time of the first tick at which a decision was due and not there (inf:
    none was late)."""
    at = {t: d["vehicle_time_s"] for _topic, t, d in json_messages(log, ["/planner/setpoints"])}
    for _topic, t, d in json_messages(log, ["/planner/tick"]):
        if d.get("diagnostics", {}).get("late"):
            return float(at[t])
    return math.inf


def replay_check(log: Path, until_s: float = math.inf) -> None:
    """``offboard replay --check``: the recorded frames through the pipeline again give
    every recorded setpoint, bit for bit (up to vehicle time ``until_s``, if given: the
    first divergence is then no sooner)."""
    r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(log), "--check"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    if "identical to the recording" in r.stdout:
        assert r.returncode == 0, r.stdout + r.stderr
        return
    found = re.search(r"first divergence at t = ([0-9.]+) s", r.stdout)
    assert found is not None and math.isfinite(until_s), r.stdout + r.stderr
    assert float(found.group(1)) >= until_s - 1e-6, (until_s, r.stdout)
