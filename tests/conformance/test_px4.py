"""The service against real PX4 v1.16 SITL with SIH, from fresh parameters.

One mission file flies the bundled simulator (in lockstep) and three PX4 instances
unchanged: its vehicles have system ids 6-8, as PX4 instances 5-7 do. Judged on the raw
frames of each flight log, decoded with plain pymavlink. SIH runs in real time.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from tests.conformance.peers import REPO_ROOT, mission_toml, px4_fleet
from tests.conformance.rawlog import assert_landed_at_goal, of_type, raw_frames

CACHE = Path(__file__).resolve().parents[2] / ".pytest_cache" / "peers"
pytestmark = [pytest.mark.slow,
              pytest.mark.usefixtures("px4_peer")]

SPAWNS = [(0.0, -4.0, 0.0), (0.0, 0.0, 0.0), (0.0, 4.0, 0.0)]
FIRST = 5  # PX4 instances 5, 6, 7: system ids 6, 7, 8, sending to 14545..14547


def _mission_text() -> str:
    conns = [f"udpin:127.0.0.1:{14540 + FIRST + i}" for i in range(len(SPAWNS))]
    parts = mission_toml("px4_line", SPAWNS, "px4", conns).split("[[vehicles]]\n")
    for i in range(len(SPAWNS)):
        parts[i + 1] = f"sysid = {FIRST + i + 1}\n" + parts[i + 1]
    return "[[vehicles]]\n".join(parts)


@pytest.mark.timeout(300)
def test_one_mission_file_flies_the_bundled_simulator_and_three_px4_instances(
        tmp_path: Path) -> None:
    mpath = tmp_path / "mission.toml"
    mpath.write_text(_mission_text())
    mission = load_mission(mpath)
    assert [v.sysid for v in mission.vehicles] == [6, 7, 8]
    # the bundled simulator, in lockstep
    ls_log = tmp_path / "lockstep.mcap"
    flight = fly_lockstep(mission, ls_log)
    assert flight.result.success, flight.result.reason
    assert_landed_at_goal(ls_log, mission, autopilot_id=12, landing_drift_m=0.2)
    # PX4 SIH x3, the same file
    log = tmp_path / "px4.mcap"
    with px4_fleet(CACHE, tmp_path, SPAWNS, FIRST):
        r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mpath), "--no-live",
                            "--log", str(log)], capture_output=True, text=True, timeout=240,
                           cwd=REPO_ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout
    # PX4 SIH's estimate moved 0.2-0.95 m between the land command and the last frame on
    # the ground (8 flights, 24 landings in place): it brakes from its last velocity and
    # its GPS-grade estimate wanders in the descent
    assert_landed_at_goal(log, mission, autopilot_id=12, landing_drift_m=1.5)
    frames = raw_frames(log)
    for v in mission.vehicles:
        tx = frames[f"/mavlink/{v.name}/tx"]
        cmds = of_type(tx, "COMMAND_LONG")
        assert {511, 400, 22, 176, 21} <= {c.command for c in cmds}
        assert {c.target_system for c in cmds} == {v.sysid}


@pytest.mark.timeout(120)
def test_a_px4_heartbeat_on_an_ardupilot_vehicle_is_refused_before_any_command(
        tmp_path: Path) -> None:
    mpath = tmp_path / "mission.toml"
    mpath.write_text(mission_toml("px4_as_ardupilot", SPAWNS[:1], "ardupilot",
                                  ["udpin:127.0.0.1:14549"])
                     .replace("[[vehicles]]\n", "[[vehicles]]\nsysid = 10\n", 1))
    log = tmp_path / "flight.mcap"
    with px4_fleet(CACHE, tmp_path, SPAWNS[:1], 9):
        r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mpath), "--no-live",
                            "--log", str(log)], capture_output=True, text=True, timeout=90,
                           cwd=REPO_ROOT)
    assert r.returncode == 1, r.stdout + r.stderr
    assert ("uav1 (system id 10): its HEARTBEAT says autopilot PX4 (12), the mission says "
            "ardupilot (3)") in r.stdout
    tx = raw_frames(log).get("/mavlink/uav1/tx", [])
    assert {m.get_type() for _, m in tx} <= {"HEARTBEAT"}  # nothing but the service's own
