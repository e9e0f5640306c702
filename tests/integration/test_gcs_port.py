"""pymavlink on the GCS port (14550 by default) sees every vehicle and can command one."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.integration.sitl import command_long, mavutil, sitl
from tests.ports import next_ports

MAV = mavutil.mavlink


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_gcs_port_sees_every_vehicle_and_arms_one(tmp_path: Path) -> None:
    with sitl(base_port=next_ports().sitl_base, speed=2.0, vehicles=4, tmp_path=tmp_path) as sim:
        gcs = sim.listen(sim.gcs_port)
        seen: dict[int, object] = {}
        deadline = time.monotonic() + 10
        while len(seen) < 4 and time.monotonic() < deadline:
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None:
                seen[hb.get_srcSystem()] = hb
        assert sorted(seen) == [1, 2, 3, 4]
        for hb in seen.values():
            assert hb.autopilot == MAV.MAV_AUTOPILOT_PX4  # type: ignore[attr-defined]
            assert hb.type == MAV.MAV_TYPE_QUADROTOR  # type: ignore[attr-defined]
            assert not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED  # type: ignore[attr-defined]

        ack = command_long(gcs, 3, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        assert ack.get_srcComponent() == 1
        armed: dict[int, bool] = {}
        deadline = time.monotonic() + 5
        while len(armed) < 4 and time.monotonic() < deadline:
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None:
                armed[hb.get_srcSystem()] = bool(hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
        assert armed == {1: False, 2: False, 3: True, 4: False}
        ack = command_long(gcs, 3, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        # every vehicle's position telemetry arrives on the GCS link too
        systems = set()
        deadline = time.monotonic() + 5
        while len(systems) < 4 and time.monotonic() < deadline:
            m = gcs.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.5)
            if m is not None:
                systems.add(m.get_srcSystem())
        assert systems == {1, 2, 3, 4}


def _ftp_payload(seq: int, session: int, opcode: int, path: bytes = b"") -> list[int]:
    payload = bytearray(251)
    payload[0:2] = seq.to_bytes(2, "little")
    payload[2], payload[3], payload[4] = session, opcode, len(path)
    payload[12:12 + len(path)] = path
    return list(payload)


def _ftp(gcs, target: int, seq: int, session: int, opcode: int, path: bytes = b""):  # type: ignore[no-untyped-def]
    gcs.mav.file_transfer_protocol_send(0, target, 1, _ftp_payload(seq, session, opcode, path))
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        m = gcs.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.1)
        if m is not None and m.get_srcSystem() == target:
            return bytes(m.payload)
    raise AssertionError(f"no FTP reply to opcode {opcode}")


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_mavlink_ftp_is_answered_at_once_as_px4_answers_a_missing_file(tmp_path: Path) -> None:
    """The replies real PX4 v1.16 gives (observed): MAVProxy's parameter download over FTP
    (OpenFileRO ``@PARAM/param.pck?withdefaults=1``) gets NAK FileNotFound, its
    TerminateSession then NAK InvalidSession; seq is the request's + 1, the session echoed."""
    with sitl(base_port=next_ports().sitl_base, speed=1.0, vehicles=2, tmp_path=tmp_path) as sim:
        gcs = sim.listen(sim.gcs_port)
        assert gcs.wait_heartbeat(timeout=10) is not None
        r = _ftp(gcs, 2, 0, 230, 4, b"@PARAM/param.pck?withdefaults=1")
        seq, session, opcode, size, req_op = int.from_bytes(r[0:2], "little"), r[2], r[3], r[4], r[5]
        assert (seq, session, opcode, size, req_op, r[12]) == (1, 230, 129, 1, 4, 10)
        r = _ftp(gcs, 2, 1, 230, 1)  # TerminateSession
        assert (r[3], r[5], r[12]) == (129, 1, 4)
        r = _ftp(gcs, 2, 2, 0, 2)  # ResetSessions: ACK, no data
        assert (r[3], r[4], r[5]) == (128, 0, 2)
        r = _ftp(gcs, 2, 3, 0, 3, b"/")  # ListDirectory: nothing there
        assert (r[3], r[5], r[12]) == (129, 3, 10)
        r = _ftp(gcs, 2, 4, 0, 99)  # an unknown opcode
        assert (r[3], r[5], r[12]) == (129, 99, 7)


def test_an_ftp_request_is_answered_in_the_poll_that_reads_it() -> None:
    """At once, in vehicle time: the NAK leaves in the same poll of the simulator's
    endpoint that read the request, before any physics step (in memory, no sockets)."""
    from offboard.harness.memory import MemoryNetwork
    from sitl_sim.core import Simulation
    from sitl_sim.endpoint import MavlinkEndpoint, PortConfig
    from sitl_sim.scenario import default_scenario

    net = MemoryNetwork()
    ports = PortConfig(host="127.0.0.1", base_port=9000, client_base_port=9100, gcs_port=9200,
                       gcs_bind_port=9300)
    endpoint = MavlinkEndpoint(Simulation(default_scenario(2)), ports, port_factory=net.bind)
    endpoint.open()
    try:
        client = net.port("127.0.0.1", 9200)
        client.open()
        mav = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
        request = MAV.MAVLink_file_transfer_protocol_message(
            0, 2, 1, _ftp_payload(0, 230, 4, b"@PARAM/param.pck?withdefaults=1"))
        client.send(bytes(request.pack(mav)), ("127.0.0.1", 9300))
        t_s = endpoint.sim.t_s
        endpoint.poll(0.0)
        assert endpoint.sim.t_s == t_s
        parser = MAV.MAVLink(None)
        replies = []
        while (got := client.recv()) is not None:
            replies += [m for m in parser.parse_buffer(bytearray(got[0])) or []
                        if m.get_type() == "FILE_TRANSFER_PROTOCOL" and m.get_srcSystem() == 2]
        assert len(replies) == 1
        r = bytes(replies[0].payload)
        assert (int.from_bytes(r[0:2], "little"), r[2], r[3], r[5], r[12]) == (1, 230, 129, 4, 10)
    finally:
        endpoint.close()
