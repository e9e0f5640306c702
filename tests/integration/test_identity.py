"""Who a vehicle is: its system id from the mission, and its autopilot checked first.

Flown in lockstep against the bundled simulator (which says PX4 in its HEARTBEAT);
judged on the raw frames of the flight log, decoded with plain pymavlink.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from tests.conformance.rawlog import of_type, raw_frames

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"


def _with_vehicle_keys(tmp: Path, keys: dict[int, str]) -> Path:
    """The demo mission with ``keys[i]`` added to vehicle i's table."""
    parts = DEMO.read_text().split("[[vehicles]]\n")
    for i, extra in keys.items():
        parts[i + 1] = extra + "\n" + parts[i + 1]
    path = tmp / "mission.toml"
    path.write_text("[[vehicles]]\n".join(parts))
    return path


@pytest.mark.timeout(60)
def test_a_px4_heartbeat_on_an_ardupilot_vehicle_is_refused_before_any_command(
        tmp_path: Path) -> None:
    mission = load_mission(_with_vehicle_keys(tmp_path, {1: 'autopilot = "ardupilot"'}))
    log = tmp_path / "flight.mcap"
    flight = fly_lockstep(mission, log)
    r = flight.result
    assert not r.success
    name = mission.vehicles[1].name
    assert (f"{name} (system id 2): its HEARTBEAT says autopilot PX4 (12), the mission says "
            f"ardupilot (3)") in r.reason
    assert "no command was sent" in r.reason
    frames = raw_frames(log)
    for v in mission.vehicles:  # nothing but heartbeats went to any vehicle
        tx = frames.get(f"/mavlink/{v.name}/tx", [])
        assert {m.get_type() for _, m in tx} <= {"HEARTBEAT"}


@pytest.mark.timeout(120)
def test_a_vehicle_flies_with_the_system_id_the_mission_gives_it(tmp_path: Path) -> None:
    mission = load_mission(_with_vehicle_keys(tmp_path, {0: "sysid = 6"}))
    assert [v.sysid for v in mission.vehicles][:2] == [6, 2]
    log = tmp_path / "flight.mcap"
    flight = fly_lockstep(mission, log)
    assert flight.result.success, flight.result.reason
    frames = raw_frames(log)
    v0 = mission.vehicles[0]
    rx, tx = frames[f"/mavlink/{v0.name}/rx"], frames[f"/mavlink/{v0.name}/tx"]
    assert {m.get_srcSystem() for m in of_type(rx, "HEARTBEAT")} == {6}
    cmds = of_type(tx, "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED")
    assert cmds and {m.target_system for m in cmds} == {6}
