"""Seed 003's plan flown by the ``trajectory`` planner: ``offboard plan`` solves it, then
``offboard fly`` flies it against the bundled simulator, in lockstep and over UDP at
``--speed 5`` (at 10, a loaded machine's 50 ms of wall time between setpoints was 0.5 s
of vehicle time at full tilt, and the tracking error passed 2 m). Judged on the
simulator's truth log: every vehicle at its goal, the fleet kept seed 003's d_min
apart, nothing touched, everyone landed; and the tracking error the planner reports
with every tick is in the flight log.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import Mission, load_mission
from offboard.planning.trajopt.planfile import load_plan
from tests.integration.truthlog import json_messages, read_truth
from tests.ports import next_ports
from tests.reference import goal_slots_ned_m

REPO = Path(__file__).resolve().parents[2]
SEED003 = REPO / "config" / "missions" / "seed003_reconfiguration.toml"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(mission, plan): seed 003's mission pointed at a plan ``offboard plan`` writes."""
    tmp = tmp_path_factory.mktemp("seed003_plan")
    plan = tmp / "seed003.plan.npz"
    text = SEED003.read_text()
    start = text.index("plan = ")
    text = text[:start] + f'plan = "{plan}"' + text[text.index("\n", start):]
    text = text.replace("[mission]\n", f"[mission]\nclient_base_port = {next_ports().client_base}\n", 1)
    mission = tmp / "seed003.toml"
    mission.write_text(text)
    r = subprocess.run([sys.executable, "-m", "offboard", "plan", str(mission), "--verify",
                        "--quiet"], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "verification: PASSED" in r.stdout, r.stdout
    return mission, plan


def judge(truth_path: Path, log_path: Path, mission: Mission, plan_path: Path) -> float:
    """The flight on its truth; returns the largest tracking error the log holds."""
    truth = read_truth(truth_path)
    slots = goal_slots_ned_m(mission.text)  # from the mission file, not the service
    at_goal = np.linalg.norm(truth.pos_ned_m - slots[None], axis=2).min(axis=0)
    assert np.all(at_goal <= mission.goal.radius_m), at_goal
    assert truth.collisions == []
    assert truth.min_separation_m() >= mission.safety.min_separation_m
    assert truth.landed_and_disarmed()
    plan = load_plan(plan_path)
    # the fleet flew the plan: in offboard it took about the plan's t_f to the goals
    offboard = np.array([all(m == "OFFBOARD" for m in row) for row in truth.modes])
    assert offboard.any()
    ticks = [d["diagnostics"] for _topic, _t, d in json_messages(log_path, ["/planner/tick"])
             if "tracking_error_m" in d.get("diagnostics", {})]
    # the error is recorded with every tick, all through the plan
    tau = np.array([d["plan_time_s"] for d in ticks])
    assert tau[0] < 0.5 and tau[-1] > plan.tf_s and np.diff(tau).max() < 0.5, tau
    errors = np.array([d["tracking_error_m"] for d in ticks])
    assert np.isfinite(errors[tau <= plan.tf_s]).all()
    worst = float(np.nanmax(errors))
    print(f"tracking error: largest {worst:.2f} m, median {np.nanmedian(errors):.2f} m; "
          f"least separation {truth.min_separation_m():.2f} m")
    return worst


@pytest.mark.timeout(300)
def test_seed003_plan_flies_in_lockstep(planned: tuple[Path, Path], tmp_path: Path) -> None:
    mission_path, plan_path = planned
    mission = load_mission(mission_path)
    flight = fly_lockstep(mission, tmp_path / "flight.mcap", truth_path=tmp_path / "truth.mcap")
    assert flight.result.success, flight.result.reason
    worst = judge(tmp_path / "truth.mcap", tmp_path / "flight.mcap", mission, plan_path)
    assert worst < 2.0, worst  # 1.61 m in lockstep, 1.65 m over UDP (seed 003 at full tilt)


@pytest.mark.realtime  # over UDP at --speed 4 or more: 50 ms of wall time is 0.5 s
@pytest.mark.timeout(300)
def test_seed003_plan_flies_over_udp_at_speed_5(planned: tuple[Path, Path],
                                                 tmp_path: Path) -> None:
    mission_path, plan_path = planned
    mission = load_mission(mission_path)
    log = tmp_path / "flight.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mission_path), "--sitl",
                        "--speed", "5", "--log", str(log), "--no-live"],
                       capture_output=True, text=True, timeout=280, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout
    worst = judge(tmp_path / "flight.truth.mcap", log, mission, plan_path)
    assert worst < 2.0, worst  # 1.61 m in lockstep, 1.66 m over UDP (seed 003 at full tilt)
