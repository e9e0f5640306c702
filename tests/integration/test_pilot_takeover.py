"""A ground station takes a vehicle out of offboard mid-mission, over UDP.

Plain pymavlink on the simulator's GCS port plays the pilot: once uav2 flies the mission
in OFFBOARD, it switches uav2 to Hold (AUTO.LOITER), as QGroundControl's mode menu does.
Whoever switched it flies it now: the service must send uav2 nothing more, land the
other two, and report uav2 as still armed. Judged on the flight log's raw frames
(plain pymavlink) and on the simulator's truth.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conformance.rawlog import of_type, raw_frames
from tests.integration.sitl import command_long, mavutil
from tests.integration.truthlog import read_truth
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"
BASE = next_ports().client_base  # this worker's block (tests/ports.py)
MAV = mavutil.mavlink
PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_a_vehicle_a_ground_station_takes_out_of_offboard_is_left_to_it(
        tmp_path: Path) -> None:
    mission = tmp_path / "demo.toml"
    mission.write_text(DEMO.read_text().replace(
        "[mission]\n", f"[mission]\nclient_base_port = {BASE}\n", 1))
    log = tmp_path / "flight.mcap"
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{BASE + 10}", source_system=255,
                                     source_component=190, dialect="ardupilotmega")
    proc = subprocess.Popen([sys.executable, "-m", "offboard", "fly", str(mission), "--sitl",
                             "--speed", "2", "--log", str(log), "--no-live"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        deadline = time.monotonic() + 90
        since = None
        while since is None or time.monotonic() - since < 1.5:  # 3 s of the mission
            assert time.monotonic() < deadline, "uav2 never flew in offboard"
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if (since is None and hb is not None and hb.get_srcSystem() == 2
                    and hb.custom_mode == PX4_OFFBOARD
                    and hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED):
                since = time.monotonic()
        ack = command_long(gcs, 2, MAV.MAV_CMD_DO_SET_MODE, 1, 4, 3)  # AUTO.LOITER
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        out, err = proc.communicate(timeout=100)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        gcs.close()
    assert proc.returncode == 1, out + err
    assert "uav2: left offboard for mode px4:hold (armed, in air" in out, out
    assert "still armed: uav2" in out, out

    frames = raw_frames(log)
    rx2 = frames["/mavlink/uav2/rx"]
    hb2 = [(t, m.custom_mode) for t, m in rx2
           if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    t_offboard = next(t for t, mode in hb2 if mode == PX4_OFFBOARD)
    t_left = next(t for t, mode in hb2 if t > t_offboard and mode != PX4_OFFBOARD)
    assert dict(hb2)[t_left] == PX4_LOITER
    after = [m for t, m in frames["/mavlink/uav2/tx"] if t >= t_left]
    # nothing but the service's own heartbeat: no setpoint, no mode, no landing
    assert {m.get_type() for m in after} <= {"HEARTBEAT"}, {m.get_type() for m in after}
    for name in ("uav1", "uav3"):
        rx = frames[f"/mavlink/{name}/rx"]
        cmds = [m.command for m in of_type(frames[f"/mavlink/{name}/tx"], "COMMAND_LONG")]
        assert MAV.MAV_CMD_NAV_LAND in cmds, name
        assert of_type(rx, "EXTENDED_SYS_STATE")[-1].landed_state == MAV.MAV_LANDED_STATE_ON_GROUND
        hb = [m for m in of_type(rx, "HEARTBEAT") if m.get_srcComponent() == 1]
        assert not hb[-1].base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, name

    truth = read_truth(tmp_path / "flight.truth.mcap")
    assert truth.collisions == []
    i2 = truth.names.index("uav2")
    assert truth.armed[-1, i2] and not truth.on_ground[-1, i2]  # still flown, by its pilot
    others = [i for i, n in enumerate(truth.names) if n != "uav2"]
    assert not truth.armed[-1, others].any() and truth.on_ground[-1, others].all()
