"""Per-vehicle link knobs (loss, latency) and the telemetry scheduler, measured from a client."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.integration.sitl import command_long, mavutil, sitl, wait_for
from tests.ports import next_ports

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


def rate_hz(conn, msg_type: str, seconds: float, clock_conn=None) -> float:  # type: ignore[no-untyped-def]
    """Rate of ``msg_type`` in vehicle time over the next ``seconds`` of wall time.

    Vehicle time comes from the messages' own ``time_boot_ms`` (or, for a lossy link,
    from ``clock_conn``'s), so the figure does not depend on how loaded the machine is.
    """
    drain(conn)
    if clock_conn is not None:
        drain(clock_conn)
    stamps = []
    clock = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = conn.recv_match(type=msg_type, blocking=True, timeout=0.02)
        if m is not None:
            stamps.append(m.time_boot_ms)
        if clock_conn is not None:
            c = clock_conn.recv_match(type="ATTITUDE", blocking=False)
            if c is not None:
                clock.append(c.time_boot_ms)
    span_ms = (max(clock) - min(clock)) if clock_conn is not None else (stamps[-1] - stamps[0])
    n = len(stamps) if clock_conn is not None else len(stamps) - 1
    return 1000.0 * n / span_ms if span_ms > 0 else 0.0


def request_delay_s(conn, sysid: int) -> float:  # type: ignore[no-untyped-def]
    """Vehicle time from the newest ATTITUDE stamp the client holds to the stamp of the
    HOME_POSITION it asks for right then."""
    drain(conn)
    seen = wait_for(conn, "ATTITUDE").time_boot_ms
    while (m := conn.recv_match(type="ATTITUDE", blocking=False)) is not None:
        seen = m.time_boot_ms
    conn.mav.command_long_send(sysid, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0,
                               MAV.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
    hp = wait_for(conn, "HOME_POSITION", timeout_s=10)
    return float(hp.time_usec / 1e6 - seen / 1e3)


def least_delay_s(conn, sysid: int, low_s: float, high_s: float) -> float:  # type: ignore[no-untyped-def]
    """:func:`request_delay_s`, asked again (10 times at most) until it is at most
    ``high_s``; every answer is at least ``low_s``. The client's own time between the
    newest stamp and the request only adds to the delay, and depends on the machine's
    load: the least of the answers is the link's."""
    delays = []
    for _ in range(10):
        d = request_delay_s(conn, sysid)
        assert d >= low_s, (d, delays)
        delays.append(d)
        if d <= high_s:
            return d
    raise AssertionError(f"no request delay within {high_s} s of vehicle time: {delays}")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_loss_and_latency_knobs_and_default_rates(tmp_path: Path) -> None:
    mission = tmp_path / "links.toml"
    mission.write_text(MISSION)
    with sitl("--mission", str(mission), base_port=next_ports().sitl_base, speed=1.0, vehicles=None,
              tmp_path=tmp_path) as sim:
        clean, lossy, slow = (sim.connect(i, timeout_s=15) for i in range(3))
        # default rates: LOCAL_POSITION_NED 30 Hz; about half of it over the lossy link
        assert rate_hz(clean, "LOCAL_POSITION_NED", 2.0) == pytest.approx(30.0, rel=0.05)
        lossy_rate = rate_hz(lossy, "LOCAL_POSITION_NED", 3.0, clock_conn=clean)
        assert 0.35 * 30.0 <= lossy_rate <= 0.65 * 30.0, lossy_rate
        # latency applies in both directions, in vehicle time: the telemetry we see is
        # 150 ms old, and the request takes 150 ms to arrive, so the reply is stamped
        # ~300 ms after the newest stamp we had seen when we sent it
        assert 0.29 <= least_delay_s(slow, 3, 0.29, 0.34) <= 0.34
        assert 0.0 <= least_delay_s(clean, 1, 0.0, 0.05) < 0.05
        # SET_MESSAGE_INTERVAL changes a rate; -1 stops a stream; 0 restores the default
        ack = command_long(clean, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                           MAV.MAVLINK_MSG_ID_ATTITUDE, 100_000)
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        assert rate_hz(clean, "ATTITUDE", 2.0) == pytest.approx(10.0, rel=0.05)
        command_long(clean, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, -1)
        time.sleep(0.1)
        drain(clean)
        assert clean.recv_match(type="ATTITUDE", blocking=True, timeout=1.0) is None
        command_long(clean, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 0)
        assert rate_hz(clean, "ATTITUDE", 2.0) == pytest.approx(50.0, rel=0.05)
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
