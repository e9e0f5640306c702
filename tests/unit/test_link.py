"""The MAVLink link against a scripted peer on loopback: flavours, retries, refusals, telemetry."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.link.base import Mode
from offboard.link.flavours import ARDUPILOT, PX4
from offboard.link.mavlink_link import MavlinkLink

MAV = mavlink
ORIGIN = (47.397742, 8.545594, 488.0)


class Peer:
    """A vehicle that answers nothing unless told: receives the link's frames, sends its own."""

    def __init__(self, sysid: int = 1, autopilot: int = 12) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = MAV.MAVLink(None)
        self.addr: tuple[str, int] | None = None
        self.autopilot = autopilot

    def send(self, msg: MAV.MAVLink_message) -> None:
        assert self.addr is not None
        self.sock.sendto(msg.pack(self.mav), self.addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def recv_all(self, seconds: float = 0.1) -> list[MAV.MAVLink_message]:
        out = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, self.addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            out.extend(self.parser.parse_buffer(data) or [])
        return out

    def close(self) -> None:
        self.sock.close()


def pump(link: MavlinkLink, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        link.poll(time.monotonic())
        time.sleep(0.01)


@pytest.fixture
def ardupilot():  # type: ignore[no-untyped-def]
    peer = Peer(autopilot=3)
    link = MavlinkLink("ap", 1, f"udpout:127.0.0.1:{peer.port}", ARDUPILOT, ORIGIN)
    link.open()
    link.send_heartbeat()
    peer.recv_all(0.1)
    yield peer, link
    link.close()
    peer.close()


def test_ardupilot_flavour_uses_guided_and_relative_takeoff(ardupilot) -> None:  # type: ignore[no-untyped-def]
    peer, link = ardupilot
    link.set_mode(Mode.OFFBOARD)
    link.takeoff(4.0)
    link.send_velocity(np.array([1.0, -2.0, 0.5]), math.nan)
    msgs = [m for m in peer.recv_all(0.2) if m.get_type() != "HEARTBEAT"]
    mode, takeoff, sp = msgs[0], msgs[1], msgs[2]
    assert (mode.command, mode.param1, mode.param2) == (MAV.MAV_CMD_DO_SET_MODE, 1.0, 4.0)  # GUIDED
    assert takeoff.command == MAV.MAV_CMD_NAV_TAKEOFF and takeoff.param7 == 4.0
    assert sp.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert sp.type_mask == 0xDC7 and sp.coordinate_frame == MAV.MAV_FRAME_LOCAL_NED
    assert (sp.vx, sp.vy, sp.vz) == (1.0, -2.0, 0.5)
    # ArduPilot's mode numbers decode from HEARTBEAT.custom_mode directly
    assert ARDUPILOT.decode_mode(9)[0] == Mode.LAND and ARDUPILOT.decode_mode(17)[0] == Mode.HOLD
    assert link.land().command == MAV.MAV_CMD_DO_SET_MODE  # LAND is a mode on ArduPilot


def test_px4_flavour_encodes_custom_modes_and_amsl_takeoff() -> None:
    assert PX4.set_mode_params(Mode.OFFBOARD)[:3] == (1.0, 6.0, 0.0)
    assert PX4.set_mode_params(Mode.HOLD)[:3] == (1.0, 4.0, 3.0)
    assert PX4.decode_mode((4 << 16) | (6 << 24))[0] == Mode.LAND
    p = PX4.takeoff_params(2.5, 500.0)
    assert p[6] == 502.5 and math.isnan(p[0])
    assert math.isnan(PX4.takeoff_params(2.5, None)[6])  # unknown home: MIS_TAKEOFF_ALT


def test_commands_are_retried_until_acked(ardupilot) -> None:  # type: ignore[no-untyped-def]
    peer, link = ardupilot
    pc = link.arm(True)
    pump(link, 1.2)  # no ACK yet: resent every 0.5 s
    sent = [m for m in peer.recv_all(0.05) if m.get_type() == "COMMAND_LONG"]
    assert len(sent) >= 3 and not pc.done
    assert [m.confirmation for m in sent[:3]] == [0, 1, 2]
    peer.send(MAV.MAVLink_command_ack_message(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, 191))
    pump(link, 0.1)
    assert pc.done and pc.ok and pc.error is None


def test_a_refused_command_is_an_error_naming_vehicle_command_and_result(ardupilot) -> None:  # type: ignore[no-untyped-def]
    peer, link = ardupilot
    pc = link.arm(True)
    peer.recv_all(0.05)
    peer.send(MAV.MAVLink_command_ack_message(MAV.MAV_CMD_COMPONENT_ARM_DISARM,
                                              MAV.MAV_RESULT_DENIED, 0, 0, 255, 191))
    pump(link, 0.1)
    assert pc.done and not pc.ok
    assert pc.error == "ap: arm (COMPONENT_ARM_DISARM) refused: DENIED"


def test_a_command_never_acked_times_out_with_a_clear_error(ardupilot) -> None:  # type: ignore[no-untyped-def]
    _peer, link = ardupilot
    pc = link.set_mode(Mode.HOLD)
    pump(link, 3.5)
    assert pc.error == "ap: set mode hold: no COMMAND_ACK after 6 attempts"


def test_telemetry_is_decoded_and_others_and_garbage_are_ignored(ardupilot) -> None:  # type: ignore[no-untyped-def]
    peer, link = ardupilot
    peer.send(MAV.MAVLink_heartbeat_message(2, 3, 128 | 1, 4, 4, 3))
    peer.send(MAV.MAVLink_local_position_ned_message(1234, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
    peer.send(MAV.MAVLink_home_position_message(473977420, 85455940, 490000, 0.5, 0.0, -0.2,
                                                [1, 0, 0, 0], 0, 0, 0))
    assert peer.addr is not None
    peer.sock.sendto(b"\xfd\x09garbage-not-mavlink", peer.addr)
    other = MAV.MAVLink(None, srcSystem=7, srcComponent=1)  # another system: ignored
    peer.sock.sendto(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(other), peer.addr)
    pump(link, 0.2)
    tel = link.telemetry
    assert tel.armed and tel.mode == Mode.OFFBOARD  # GUIDED
    assert tel.pos_local_ned_m == pytest.approx([1.0, 2.0, -3.0])
    assert tel.time_boot_ms == 1234
    origin = link.local_origin_ned_m()
    assert origin is not None
    # home is 2 m above the mission origin and at local (0.5, 0, -0.2)
    assert origin == pytest.approx([-0.5, 0.0, -2.0 + 0.2], abs=1e-6)
    assert link.bad_frames >= 1
