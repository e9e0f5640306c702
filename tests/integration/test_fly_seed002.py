"""Seed 002's mission flown end to end: ``offboard fly --sitl --speed 10``, judged on the truth log."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from offboard.common.geometry import obstacle_clearance_m
from offboard.mission import load_mission

REPO = Path(__file__).resolve().parents[2]
MISSION = REPO / "config" / "missions" / "seed002_tetrahedron.toml"


def read_truth(path: Path) -> tuple[np.ndarray, np.ndarray, list[list[str]], np.ndarray, np.ndarray]:
    """(t (T,), pos (T, N, 3), modes [T][N], armed (T, N), on_ground (T, N))."""
    ts, pos, modes, armed, ground = [], [], [], [], []
    with open(path, "rb") as f:
        for _s, _ch, msg in make_reader(f).iter_messages(topics=["/truth/vehicles"]):
            d = json.loads(msg.data)
            ts.append(d["t_s"])
            pos.append([v["pos_ned_m"] for v in d["vehicles"]])
            modes.append([v["mode"] for v in d["vehicles"]])
            armed.append([v["armed"] for v in d["vehicles"]])
            ground.append([v["on_ground"] for v in d["vehicles"]])
    return np.array(ts), np.array(pos), modes, np.array(armed), np.array(ground)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_seed002_tetrahedron_flies_end_to_end_at_speed_10(tmp_path: Path) -> None:
    text = MISSION.read_text().replace("[mission]\n", "[mission]\nclient_base_port = 30540\n", 1)
    mission_path = tmp_path / "seed002_tetrahedron.toml"
    mission_path.write_text(text)
    mission = load_mission(mission_path)
    log = tmp_path / "flight.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mission_path), "--sitl",
                        "--speed", "10", "--log", str(log), "--no-live"],
                       capture_output=True, text=True, timeout=220, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout
    truth = tmp_path / "flight.truth.mcap"
    t, pos, modes, armed, ground = read_truth(truth)
    n = len(mission.vehicles)
    slots = mission.final_slots_ned_m()

    # 1. every vehicle reached its goal slot, then landed and disarmed
    dist_goal = np.linalg.norm(pos - slots[None], axis=2).min(axis=0)
    assert np.all(dist_goal <= mission.goal.radius_m), dist_goal
    assert not armed[-1].any() and ground[-1].all()

    # 2. the safety distances held throughout, from ground truth
    clear = obstacle_clearance_m(pos.reshape(-1, 3), mission.world.obstacles, 0.0)
    min_clear = float(clear.min())
    assert min_clear >= mission.safety.min_obstacle_clearance_m, min_clear
    d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=3)
    iu = np.triu_indices(n, 1)
    min_sep = float(d[:, iu[0], iu[1]].min())
    assert min_sep >= mission.safety.min_separation_m, min_sep
    # the obstacles really were in the way: the avoidance task had to act
    assert min_clear < mission.safety.d_safe_obstacle_m

    # 3. after the obstacles the formation error falls back below the mission's bound
    offboard = np.array([all(m == "OFFBOARD" for m in row) for row in modes])
    near = (clear.reshape(len(t), n, -1) < mission.safety.d_safe_obstacle_m).any(axis=(1, 2))
    last_near = t[near].max()
    window = offboard & (t >= last_near + mission.safety.settle_s)
    assert window.sum() > 50, "the mission must continue after the obstacles"
    rel = pos - pos.mean(axis=1, keepdims=True)
    want = mission.offsets_array - mission.offsets_array.mean(axis=0)
    err = np.linalg.norm(rel - want[None], axis=2).max(axis=1)
    assert err[window].max() <= mission.safety.max_formation_error_m, err[window].max()
    assert err[offboard & near].max() > err[window].max()  # the obstacles did disturb it

    assert not math.isnan(float(err[window].max()))
    check_flight_log(log, mission)


def check_flight_log(log: Path, mission) -> None:  # type: ignore[no-untyped-def]
    """The raw frames decode with plain pymavlink into what was sent and received."""
    from pymavlink.dialects.v20 import ardupilotmega as plain

    frames: dict[str, list[tuple[int, object]]] = {}
    setpoint_ticks = 0
    with open(log, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages():
            if channel.topic == "/planner/setpoints":
                setpoint_ticks += 1
            if channel.message_encoding != "mavlink":
                continue
            assert channel.topic.endswith("/" + channel.metadata["direction"])
            assert int(channel.metadata["sysid"]) >= 1
            parser = plain.MAVLink(None)
            msgs = parser.parse_buffer(message.data)
            assert msgs is not None and len(msgs) == 1, message.data
            frames.setdefault(channel.topic, []).append((message.log_time, msgs[0]))
        attachments = [a.name for a in reader.iter_attachments()]
    assert attachments == ["mission.toml"]
    for v in mission.vehicles:
        rx = [m for _, m in frames[f"/mavlink/{v.name}/rx"]]
        tx = [m for _, m in frames[f"/mavlink/{v.name}/tx"]]
        # received: the vehicle's own telemetry, PX4 heartbeats from its system id
        hb = [m for m in rx if m.get_type() == "HEARTBEAT"]
        assert hb and all(m.get_srcSystem() == v.sysid and m.autopilot == 12 for m in hb)
        assert {"ATTITUDE", "LOCAL_POSITION_NED", "COMMAND_ACK", "HOME_POSITION"} <= {
            m.get_type() for m in rx}
        # sent: velocity setpoints in LOCAL_NED to this vehicle, one per planner tick
        sp = [m for m in tx if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert all(m.target_system == v.sysid and m.coordinate_frame == 1 for m in sp)
        assert abs(len(sp) - setpoint_ticks) <= 2
        cmds = [m.command for m in tx if m.get_type() == "COMMAND_LONG"]
        assert {400, 22, 176, 21} <= set(cmds)  # arm, takeoff, set mode, land
        acks = [m for m in rx if m.get_type() == "COMMAND_ACK"]
        assert all(a.result == 0 for a in acks)
        # sequence numbers of each direction run on without gaps on loopback
        seqs = [m.get_seq() for m in tx]
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))
        times = [t for t, _ in frames[f"/mavlink/{v.name}/rx"]]
        assert times == sorted(times)
