"""A mission's world on the wire: OBSTACLE_DISTANCE_3D in BODY_FRD, collisions, truth MCAP."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.integration.sitl import mavutil, sitl, wait_for
from tests.ports import next_ports
from tests.reference import geodetic_to_ned

MAV = mavutil.mavlink

MISSION = """
[mission]
origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }
[[vehicles]]
name = "seer"
spawn_ned_m = [0.0, 0.0, 0.0]
[[vehicles]]
name = "victim"
spawn_ned_m = [0.0, 20.0, 0.0]
[sim.sensor]
range_m = 10.0
fov_deg = 180.0
noise_std_m = 0.0
rate_hz = 10.0
[[world.obstacles]]
kind = "sphere"
center_ned_m = [6.0, 0.0, 0.0]
radius_m = 1.0
[[world.obstacles]]
kind = "sphere"
id = 42
center_ned_m = [-12.0, 20.0, -0.2]
radius_m = 1.0
velocity_ned_m_s = [2.0, 0.0, 0.0]
"""


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_obstacle_sensor_collisions_and_truth_log(tmp_path: Path) -> None:
    mission = tmp_path / "world.toml"
    mission.write_text(MISSION)
    truth = tmp_path / "truth.mcap"
    with sitl("--mission", str(mission), "--truth-log", str(truth), base_port=next_ports().sitl_base, speed=2.0,
              vehicles=None, tmp_path=tmp_path) as sim:
        seer = sim.connect(0)
        victim = sim.connect(1)
        det = wait_for(seer, "OBSTACLE_DISTANCE_3D")
        assert det.frame == MAV.MAV_FRAME_BODY_FRD
        assert det.obstacle_id == 65535
        assert (det.x, det.y, det.z) == pytest.approx((5.0, 0.0, 0.0), abs=1e-4)
        assert det.max_distance == pytest.approx(10.0)
        # the moving sphere reaches the parked vehicle after ~5.36 s of vehicle time
        st = wait_for(victim, "STATUSTEXT", lambda m: "Collision" in m.text, timeout_s=10)
        assert "obstacle 42" in st.text
        gp = wait_for(victim, "GLOBAL_POSITION_INT")
        hp = None
        victim.mav.command_long_send(2, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0,
                                     MAV.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
        hp = wait_for(victim, "HOME_POSITION")
        home = geodetic_to_ned(47.397742, 8.545594, 488.0, hp.latitude * 1e-7,
                               hp.longitude * 1e-7, hp.altitude * 1e-3)
        assert home == pytest.approx((0.0, 20.0, 0.0), abs=0.02)
        pos = geodetic_to_ned(47.397742, 8.545594, 488.0, gp.lat * 1e-7, gp.lon * 1e-7,
                              gp.alt * 1e-3)
        assert pos == pytest.approx((0.0, 20.0, 0.0), abs=0.05)
        time.sleep(0.5)
    with open(truth, "rb") as f:
        reader = make_reader(f)
        topics: dict[str, list[dict]] = {}
        for _schema, channel, message in reader.iter_messages():
            topics.setdefault(channel.topic, []).append(json.loads(message.data))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    assert json.loads(meta["sitl_sim"]["vehicles"]) == ["seer", "victim"]
    assert attachments == ["mission.toml"]
    coll = topics["/truth/collisions"]
    assert [(c["kind"], c["vehicle"], c["other"]) for c in coll] == [("obstacle", 1, 42)]
    assert coll[0]["t_s"] == pytest.approx((12.0 - math.sqrt(1.3**2 - 0.2**2)) / 2.0, abs=0.03)
    veh = topics["/truth/vehicles"]
    assert len(veh) > 50
    assert veh[-1]["vehicles"][1]["pos_ned_m"] == pytest.approx([0.0, 20.0, 0.0], abs=1e-6)
    obs = topics["/truth/obstacles"]
    last = {o["id"]: o for o in obs[-1]["obstacles"]}
    t_last = obs[-1]["t_s"]
    assert last[42]["center_ned_m"][0] == pytest.approx(-12.0 + 2.0 * t_last, abs=1e-6)
    assert not math.isnan(veh[-1]["t_s"])
