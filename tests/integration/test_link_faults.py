"""Per-vehicle link knobs (loss, latency) and the telemetry scheduler, measured from a client."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.integration.sitl import command_long, mavutil, sitl, wait_for

MAV = mavutil.mavlink

MISSION = """
[[vehicles]]
name = "clean"
spawn_ned_m = [0.0, 0.0, 0.0]
[[vehicles]]
name = "lossy"
spawn_ned_m = [0.0, 3.0, 0.0]
link = { loss = 0.5 }
[[vehicles]]
name = "slow"
spawn_ned_m = [0.0, 6.0, 0.0]
link = { latency_ms = 150.0 }
"""


def drain(conn) -> None:  # type: ignore[no-untyped-def]
    while conn.recv_match(blocking=False) is not None:
        pass


def count(conn, msg_type: str, seconds: float) -> int:  # type: ignore[no-untyped-def]
    """Messages of ``msg_type`` that arrive in the next ``seconds`` (after a drain)."""
    drain(conn)
    n = 0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = conn.recv_match(type=msg_type, blocking=True, timeout=0.05)
        if m is not None:
            n += 1
    return n


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_loss_and_latency_knobs_and_default_rates(tmp_path: Path) -> None:
    mission = tmp_path / "links.toml"
    mission.write_text(MISSION)
    with sitl("--mission", str(mission), base_port=29580, speed=1.0, vehicles=None,
              tmp_path=tmp_path) as sim:
        clean, lossy, slow = (sim.connect(i, timeout_s=15) for i in range(3))
        # default rates over 2 s: LOCAL_POSITION_NED 30 Hz; half of it over the lossy link
        n_clean = count(clean, "LOCAL_POSITION_NED", 2.0)
        n_lossy = count(lossy, "LOCAL_POSITION_NED", 2.0)
        assert 54 <= n_clean <= 62
        assert 0.35 * n_clean <= n_lossy <= 0.65 * n_clean
        # latency applies in both directions: a command round trip takes ~2 x 150 ms
        drain(slow)
        t0 = time.monotonic()
        ack = command_long(slow, 3, MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_HOME_POSITION,
                           timeout_s=6.0, retries=1)
        rtt = time.monotonic() - t0
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        assert 0.29 <= rtt <= 0.45, rtt
        t0 = time.monotonic()
        command_long(clean, 1, MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_HOME_POSITION)
        assert time.monotonic() - t0 < 0.1
        # SET_MESSAGE_INTERVAL changes a rate; -1 stops a stream; 0 restores the default
        ack = command_long(clean, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                           MAV.MAVLINK_MSG_ID_ATTITUDE, 100_000)
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        assert 18 <= count(clean, "ATTITUDE", 2.0) <= 22
        command_long(clean, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, -1)
        time.sleep(0.1)
        assert count(clean, "ATTITUDE", 1.0) == 0
        command_long(clean, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 0)
        assert 95 <= count(clean, "ATTITUDE", 2.0) <= 103
        ack = command_long(clean, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)
        assert ack.result == MAV.MAV_RESULT_DENIED
        # the parameter list is complete and typed
        clean.mav.param_request_list_send(1, 1)
        params = {}
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            m = clean.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None:
                params[m.param_id] = m
                if len(params) == m.param_count:
                    break
        assert params["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
        assert params["MIS_TAKEOFF_ALT"].param_type == MAV.MAV_PARAM_TYPE_REAL32
        assert params["MAV_SYS_ID"].param_type == MAV.MAV_PARAM_TYPE_INT32
        assert sorted(p.param_index for p in params.values()) == list(range(len(params)))
        av = command_long(clean, 1, MAV.MAV_CMD_REQUEST_MESSAGE,
                          MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert av.result == MAV.MAV_RESULT_ACCEPTED
        ver = wait_for(clean, "AUTOPILOT_VERSION")
        assert ver.capabilities & MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
