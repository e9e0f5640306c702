"""The MAVLink link against a scripted peer on loopback: flavours, retries, refusals, telemetry."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.link.base import CommandResult, LandedState, Mode
from offboard.link.fake import FakeClock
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

    def recv_all(self) -> list[MAV.MAVLink_message]:
        """Every message that has come, read until the socket stays quiet for its 50 ms
        timeout (what the link sent before the call is queued already)."""
        out = []
        while True:
            try:
                data, self.addr = self.sock.recvfrom(65535)
            except socket.timeout:
                return out
            out.extend(self.parser.parse_buffer(data) or [])

    def recv_until(self, done: Callable[[list[MAV.MAVLink_message]], bool], what: str,
                   timeout_s: float = 10.0) -> list[MAV.MAVLink_message]:
        """Messages, read until ``done`` holds for them (a loaded machine delivers late)."""
        out: list[MAV.MAVLink_message] = []
        deadline = time.monotonic() + timeout_s
        while not done(out):
            assert time.monotonic() < deadline, f"the peer never got {what}: {out}"
            out += self.recv_all()
        return out

    def close(self) -> None:
        self.sock.close()


def advance(link: MavlinkLink, clock: FakeClock, seconds: float) -> None:
    """``seconds`` of the link's clock, polled every 10 ms of it (no sleeping)."""
    end = clock.now() + seconds
    while clock.now() < end - 1e-9:
        clock.sleep(0.01)
        link.poll(clock.now())


def pump_until(link: MavlinkLink, done: Callable[[], bool], what: str,
               timeout_s: float = 10.0) -> None:
    """Poll the link, its clock standing still, until ``done`` holds: what the peer sent
    is read whenever the machine delivers it, and nothing is retried meanwhile."""
    deadline = time.monotonic() + timeout_s
    while True:
        link.poll(link._clock.monotonic_s())
        if done():
            return
        assert time.monotonic() < deadline, f"the link never got {what}"
        time.sleep(0.01)


@pytest.fixture
def ardupilot():  # type: ignore[no-untyped-def]
    peer = Peer(autopilot=3)
    clock = FakeClock()  # retries run on the link's clock, moved by the tests alone
    link = MavlinkLink("ap", 1, f"udpout:127.0.0.1:{peer.port}", ARDUPILOT, ORIGIN,
                       clock=clock)
    link.open()
    link.send_heartbeat()
    peer.recv_until(lambda m: any(x.get_type() == "HEARTBEAT" for x in m), "a heartbeat")
    yield peer, link, clock
    link.close()
    peer.close()


def test_ardupilot_flavour_uses_guided_and_relative_takeoff(ardupilot) -> None:  # type: ignore[no-untyped-def]
    peer, link, _clock = ardupilot
    link.set_mode(Mode.OFFBOARD)
    link.takeoff(4.0)
    link.send_velocity(np.array([1.0, -2.0, 0.5]), math.nan)
    msgs = [m for m in peer.recv_until(lambda m: len(m) >= 3, "three frames")
            if m.get_type() != "HEARTBEAT"]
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


def test_modes_the_fleet_does_not_ask_for_are_named_as_their_autopilot_names_them() -> None:
    # PX4's px4_custom_mode.h: main mode in byte 2, AUTO's sub mode in byte 3
    assert PX4.decode_mode(3 << 16) == (Mode.OTHER, "px4:posctl")
    assert PX4.decode_mode((4 << 16) | (5 << 24)) == (Mode.OTHER, "px4:auto.rtl")
    assert PX4.decode_mode(6 << 16) == (Mode.OFFBOARD, "px4:offboard")
    # ArduPilot Copter's mode numbers
    assert ARDUPILOT.decode_mode(5) == (Mode.OTHER, "ardupilot:LOITER")
    assert ARDUPILOT.decode_mode(6) == (Mode.OTHER, "ardupilot:RTL")
    assert ARDUPILOT.decode_mode(99) == (Mode.OTHER, "ardupilot:99")  # unknown: the number


def test_commands_are_retried_until_acked(ardupilot) -> None:  # type: ignore[no-untyped-def]
    peer, link, clock = ardupilot
    pc = link.arm(True)
    # no ACK yet: resent every RETRY_INTERVAL_S (0.3 s) of the link's clock, at 0, 0.3, 0.6
    advance(link, clock, 2.5 * link.RETRY_INTERVAL_S)
    sent = [m for m in peer.recv_until(lambda m: len(m) >= 3, "three attempts")
            if m.get_type() == "COMMAND_LONG"]
    assert len(sent) == 3 and not pc.done
    assert [m.confirmation for m in sent] == [0, 1, 2]
    peer.send(MAV.MAVLink_command_ack_message(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, 191))
    pump_until(link, lambda: pc.done, "the COMMAND_ACK")
    assert pc.done and pc.ok and pc.error is None


def test_a_refused_command_is_an_error_naming_vehicle_command_and_result(ardupilot) -> None:  # type: ignore[no-untyped-def]
    peer, link, _clock = ardupilot
    pc = link.arm(True)
    peer.recv_until(lambda m: any(x.get_type() == "COMMAND_LONG" for x in m), "the command")
    peer.send(MAV.MAVLink_command_ack_message(MAV.MAV_CMD_COMPONENT_ARM_DISARM,
                                              MAV.MAV_RESULT_DENIED, 0, 0, 255, 191))
    pump_until(link, lambda: pc.done, "the COMMAND_ACK")
    assert pc.done and not pc.ok
    assert pc.error == "ap: arm (COMPONENT_ARM_DISARM) refused: DENIED"


@pytest.mark.parametrize(("code", "result", "error"), [
    (MAV.MAV_RESULT_TEMPORARILY_REJECTED, CommandResult.TEMPORARILY_REJECTED,
     "refused: TEMPORARILY_REJECTED"),
    (MAV.MAV_RESULT_FAILED, CommandResult.FAILED, "refused: FAILED"),
    (6, CommandResult.CANCELLED, "refused: CANCELLED"),
    (42, CommandResult.OTHER, "refused: 42"),  # a code the service does not know
])
def test_command_results_reach_the_fleet_as_the_services_own_values(  # type: ignore[no-untyped-def]
        ardupilot, code, result, error) -> None:
    peer, link, _clock = ardupilot
    pc = link.arm(True)
    peer.recv_until(lambda m: any(x.get_type() == "COMMAND_LONG" for x in m), "the command")
    peer.send(MAV.MAVLink_command_ack_message(MAV.MAV_CMD_COMPONENT_ARM_DISARM, code, 0, 0,
                                              255, 191))
    pump_until(link, lambda: pc.done, "the COMMAND_ACK")
    assert pc.result is result and not pc.ok
    assert (pc.error or "").endswith(error)


def test_landed_states_and_the_autopilot_reach_the_fleet_as_the_services_own_values(  # type: ignore[no-untyped-def]
        ardupilot) -> None:
    peer, link, _clock = ardupilot
    tel = link.telemetry
    for code, state in ((MAV.MAV_LANDED_STATE_ON_GROUND, LandedState.ON_GROUND),
                        (MAV.MAV_LANDED_STATE_TAKEOFF, LandedState.TAKEOFF),
                        (MAV.MAV_LANDED_STATE_IN_AIR, LandedState.IN_AIR),
                        (MAV.MAV_LANDED_STATE_LANDING, LandedState.LANDING),
                        (9, LandedState.UNDEFINED)):  # a state the service does not know
        peer.send(MAV.MAVLink_extended_sys_state_message(0, code))
        pump_until(link, lambda s=state: tel.landed_state is s, f"landed state {code}")
        assert tel.landed_state is state and tel.landed_reported
    assert tel.in_air is (state in (LandedState.TAKEOFF, LandedState.IN_AIR,
                                    LandedState.LANDING))
    peer.send(MAV.MAVLink_heartbeat_message(2, 12, 0x81, 4, 4, 3))  # PX4's, not ArduPilot's
    pump_until(link, lambda: link.wrong_autopilot() is not None, "PX4's HEARTBEAT")
    assert link.wrong_autopilot() == ("its HEARTBEAT says autopilot PX4 (12), the mission says "
                                      "ardupilot (3)")
    peer.send(MAV.MAVLink_heartbeat_message(2, 3, 0x81, 4, 4, 3))
    pump_until(link, lambda: link.wrong_autopilot() is None, "ArduPilot's HEARTBEAT")


def test_a_command_never_acked_is_retried_then_times_out_with_a_clear_error() -> None:
    peer = Peer(autopilot=3)
    clock = FakeClock()  # retries run on the injected clock: no sleeping here
    link = MavlinkLink("ap", 1, f"udpout:127.0.0.1:{peer.port}", ARDUPILOT, ORIGIN, clock=clock)
    link.open()
    try:
        pc = link.set_mode(Mode.HOLD)
        t0 = clock.now()
        while not pc.done and clock.now() - t0 < 60.0:
            clock.sleep(0.05)
            link.poll(clock.now())
        attempts = link.MAX_ATTEMPTS
        assert pc.error == f"ap: set mode hold: no COMMAND_ACK after {attempts} attempts"
        assert clock.now() - t0 == pytest.approx(attempts * link.RETRY_INTERVAL_S, abs=0.06)
        sent = [m for m in peer.recv_until(lambda m: len(m) >= attempts, f"{attempts} attempts")
                if m.get_type() == "COMMAND_LONG"]
        assert [m.confirmation for m in sent] == list(range(attempts))
    finally:
        link.close()
        peer.close()


def test_telemetry_is_decoded_and_others_and_garbage_are_ignored(ardupilot) -> None:  # type: ignore[no-untyped-def]
    peer, link, _clock = ardupilot
    peer.send(MAV.MAVLink_heartbeat_message(2, 3, 128 | 1, 4, 4, 3))
    peer.send(MAV.MAVLink_local_position_ned_message(1234, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
    peer.send(MAV.MAVLink_home_position_message(473977420, 85455940, 490000, 0.5, 0.0, -0.2,
                                                [1, 0, 0, 0], 0, 0, 0))
    assert peer.addr is not None
    peer.sock.sendto(b"\xfd\x09garbage-not-mavlink", peer.addr)
    other = MAV.MAVLink(None, srcSystem=7, srcComponent=1)  # another system: ignored
    peer.sock.sendto(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(other), peer.addr)
    peer.send(MAV.MAVLink_statustext_message(6, b"last"))  # after it, all the rest was read
    pump_until(link, lambda: link.telemetry.last_status_text == "last", "the last frame")
    tel = link.telemetry
    assert tel.armed and tel.mode == Mode.OFFBOARD  # GUIDED
    assert tel.pos_local_ned_m == pytest.approx([1.0, 2.0, -3.0])
    assert tel.time_boot_ms == 1234
    origin = link.local_origin_ned_m()
    assert origin is not None
    # home is 2 m above the mission origin and at local (0.5, 0, -0.2)
    assert origin == pytest.approx([-0.5, 0.0, -2.0 + 0.2], abs=1e-6)
    assert link.bad_frames >= 1


def _telemetry_fields(link: MavlinkLink) -> dict[str, object]:
    tel = link.telemetry
    return {"time_boot_ms": tel.time_boot_ms, "pos": tuple(tel.pos_local_ned_m),
            "vel": tuple(tel.vel_ned_m_s), "local_tb": tel.local_time_boot_ms,
            "yaw": tel.yaw_rad, "global": tel.global_lat_lon_alt, "armed": tel.armed,
            "mode": tel.mode_name, "healthy": tel.healthy, "landed": tel.landed_state,
            "last_rx": tel.last_rx_wall_s, "bad": link.bad_frames}


def test_fast_frame_path_matches_pymavlink_parser(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The split-and-unpack fast path gives the same telemetry and recorded bytes as
    pymavlink's byte-wise parser, on clean datagrams, trailing-zero payloads, several
    frames per datagram, other systems, MAVLink 1 and garbage."""
    import offboard.link.mavlink_link as ml

    rng = np.random.default_rng(7)
    own = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    other = MAV.MAVLink(None, srcSystem=2, srcComponent=1)

    def pack(msg: MAV.MAVLink_message, mav: MAV.MAVLink = own, v1: bool = False) -> bytes:
        data = msg.pack(mav, force_mavlink1=v1)
        mav.seq = (mav.seq + 1) % 256
        return data

    datagrams: list[bytes] = []
    for k in range(300):
        tb = 1000 + 10 * k
        f = rng.normal(0.0, 5.0, 6)
        if k % 3 == 0:
            f[3:] = 0.0  # zero velocity: MAVLink 2 truncates the trailing payload bytes
        lpn = MAV.MAVLink_local_position_ned_message(tb, *f)
        att = MAV.MAVLink_attitude_message(tb + 1, *rng.uniform(-3.1, 3.1, 3), 0.0, 0.0, 0.0)
        gpi = MAV.MAVLink_global_position_int_message(
            tb + 2, int(rng.integers(-900000000, 900000000)),
            int(rng.integers(-1800000000, 1800000000)), int(rng.integers(0, 900000)),
            0, 0, 0, 0, 0)
        choice = k % 6
        if choice == 0:
            datagrams.append(pack(lpn) + pack(att))  # two frames in one datagram
        elif choice == 1:
            datagrams.append(pack(gpi))
        elif choice == 2:
            datagrams.append(pack(lpn, other))  # another system: recorded, not used
        elif choice == 3:
            datagrams.append(pack(att, v1=True))  # MAVLink 1: the full parser
        elif choice == 4:
            datagrams.append(pack(lpn) + b"\x00garbage")  # a clean frame, then junk
        else:
            datagrams.append(pack(MAV.MAVLink_heartbeat_message(2, 12, 128 | 1, 0, 4, 3))
                             + pack(MAV.MAVLink_extended_sys_state_message(0, 2)))
            datagrams.append(pack(att)[:-3])  # truncated

    def run(force_slow: bool) -> tuple[list[dict[str, object]], list[tuple[str, bytes]]]:
        taps: list[tuple[str, bytes]] = []
        states: list[dict[str, object]] = []  # after every datagram
        link = MavlinkLink("v", 1, "udpout:127.0.0.1:9", PX4, ORIGIN,
                           tap=lambda name, d, frame, t: taps.append((d, frame)))
        with monkeypatch.context() as m:
            if force_slow:
                m.setattr(ml, "split_frames", lambda data: None)
            for i, data in enumerate(datagrams):
                link._handle(data, float(i))
                states.append(_telemetry_fields(link))
        return states, taps

    clean = [d for d in datagrams if ml.split_frames(d) is not None]
    assert len(clean) >= len(datagrams) // 2  # the fast path is the one exercised
    fast, fast_taps = run(False)
    slow, slow_taps = run(True)
    assert fast == slow
    assert fast_taps == slow_taps
    assert fast[-1]["bad"] > 0 and fast[-1]["armed"] and fast[-1]["landed"] == LandedState.IN_AIR


def test_split_frames_accepts_only_whole_clean_mavlink2() -> None:
    from offboard.common.mavwire import split_frames

    mav = MAV.MAVLink(None, srcSystem=4, srcComponent=1)
    frame = MAV.MAVLink_local_position_ned_message(5, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0).pack(mav)
    assert split_frames(frame) == [(MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 4, 1, frame)]
    assert split_frames(frame + frame) is not None and len(split_frames(frame + frame)) == 2
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 0xFF])
    for data in (frame[:-1], frame + b"\x00", bad_crc, b"", b"\xfe" + frame[1:],
                 frame[:2] + b"\x01" + frame[3:]):  # truncated, tail, CRC, ..., signed flag
        assert (split_frames(data) is None) == (data != b"")
    assert split_frames(b"") == []


def test_setpoints_encode_to_the_bytes_pymavlink_sends() -> None:
    """send_velocity's direct encoding equals pymavlink's SET_POSITION_TARGET_LOCAL_NED
    frame for the same fields and sequence number, yaw or NaN yaw, over a seq wrap."""
    rng = np.random.default_rng(11)
    peer = Peer()
    taps: list[bytes] = []
    link = MavlinkLink("v", 3, f"udpout:127.0.0.1:{peer.port}", PX4, ORIGIN,
                       tap=lambda name, d, frame, t: taps.append(frame) if d == "tx" else None)
    link.open()
    ref = MAV.MAVLink(None, srcSystem=255, srcComponent=191)
    got: list[MAV.MAVLink_message] = []
    try:
        for k in range(300):  # > 256: the sequence number wraps
            link.telemetry.time_boot_ms = int(rng.integers(0, 2**32 + 5))
            vel = np.zeros(3) if k % 5 == 0 else rng.normal(0.0, 3.0, 3)
            yaw = math.nan if k % 4 == 0 else float(rng.uniform(-math.pi, math.pi))
            link.send_velocity(vel, yaw)
            mask = PX4.velocity_type_mask | (0x400 if math.isnan(yaw) else 0)
            ref.seq = k % 256
            want = MAV.MAVLink_set_position_target_local_ned_message(
                link.telemetry.time_boot_ms & 0xFFFFFFFF, 3, 1, MAV.MAV_FRAME_LOCAL_NED, mask,
                0.0, 0.0, 0.0, *vel, 0.0, 0.0, 0.0, 0.0 if math.isnan(yaw) else yaw,
                0.0).pack(ref)
            assert taps[-1] == want, k
            if k % 50 == 49:  # drain before the socket buffer fills
                got += [m for m in peer.recv_all()
                        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        # a loaded machine may deliver late, not lose
        got += [m for m in peer.recv_until(lambda m: len(got) + len(m) >= 300, "300 setpoints")
                if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert len(got) == 300 and got[-1].target_system == 3
    finally:
        link.close()
        peer.close()


class ChunkStream:
    """A byte-stream transport (as TCP or serial) that hands out scripted chunks."""

    stream = True

    def __init__(self, chunks: list[bytes]) -> None:
        self.chunks = list(chunks)
        self.sent: list[bytes] = []

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def fileno(self) -> None:
        return None

    def recv(self) -> tuple[bytes, tuple[str, int]] | None:
        return (self.chunks.pop(0), ("127.0.0.1", 5760)) if self.chunks else None

    def send(self, data: bytes, addr: tuple[str, int]) -> bool:
        self.sent.append(data)
        return True


def test_a_stream_link_reassembles_frames_split_across_reads_and_skips_garbage() -> None:
    mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = MAV.MAVLink_heartbeat_message(2, 3, 0x81, 4, 4, 3).pack(mav)
    mav.seq += 1
    lpn = MAV.MAVLink_local_position_ned_message(1234, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(mav)
    data = b"\x00garbage" + hb + lpn
    # cut in the middle of the header of one frame and of the payload of the other
    chunks = [data[:5], data[5:14], data[14:len(data) - 20], data[len(data) - 20:]]
    recorded: list[bytes] = []
    link = MavlinkLink("v", 1, "tcp:127.0.0.1:5760", ARDUPILOT, ORIGIN,
                       tap=lambda name, d, frame, t: recorded.append(frame) if d == "rx" else None,
                       transport=ChunkStream(chunks))  # type: ignore[arg-type]
    link.open()
    for _ in range(4):
        link.poll(0.0)
    tel = link.telemetry
    assert tel.armed and link.wrong_autopilot() is None and tel.mode == Mode.OFFBOARD  # GUIDED
    np.testing.assert_allclose(tel.pos_local_ned_m, [1.0, 2.0, -3.0], rtol=1e-6)
    assert tel.time_boot_ms == 1234
    assert link.bad_frames >= 1 and hb in recorded and lpn in recorded
    link.arm(True)  # commands go out on the stream
    assert link._transport.sent  # type: ignore[attr-defined]


def test_streams_are_asked_for_and_refused_ones_asked_again_by_data_stream(ardupilot) -> None:  # type: ignore[no-untyped-def]
    """An (older) ArduPilot that refuses SET_MESSAGE_INTERVAL gets REQUEST_DATA_STREAM
    for the groups that carry what it refused, at the highest rate asked in each."""
    peer, link, _clock = ardupilot
    pcs = link.request_streams()
    asked = []
    for pc in pcs:  # one at a time: an ACK names only the command
        link.poll(link._clock.monotonic_s())
        sent = [m for m in peer.recv_until(len, "a command") if m.get_type() == "COMMAND_LONG"]
        assert len(sent) == 1, sent
        asked += sent
        peer.send(MAV.MAVLink_command_ack_message(MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                  MAV.MAV_RESULT_UNSUPPORTED, 0, 0, 255, 191))
        pump_until(link, lambda pc=pc: pc.done, "the COMMAND_ACK")
    assert [(int(m.param1), pytest.approx(m.param2, rel=1e-6)) for m in asked] == [
        (st.msg_id, 1e6 / st.rate_hz) for st in ARDUPILOT.streams]  # float32 on the wire
    assert all(m.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL for m in asked)
    assert all(pc.done and not pc.ok for pc in pcs)
    assert "refused: UNSUPPORTED" in (pcs[0].error or "")
    assert link.fall_back_streams(pcs) == []
    reqs = [m for m in peer.recv_until(lambda m: len(m) >= 5, "five requests")
            if m.get_type() == "REQUEST_DATA_STREAM"]
    assert {(m.req_stream_id, m.req_message_rate) for m in reqs} == {
        (2, 5), (6, 30), (10, 50), (11, 4), (12, 2)}  # EXTENDED_STATUS, POSITION,
    # EXTRA1, EXTRA2 (VFR_HUD), EXTRA3
    assert all(m.start_stop == 1 and m.target_system == 1 for m in reqs)
    # what has not come yet is named; once it comes, nothing is missing
    assert "LOCAL_POSITION_NED (asked at 30 Hz)" in link.missing_streams()
    for msg in (MAV.MAVLink_sys_status_message(0x2F, 0x2F, 0x2F, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0),
                MAV.MAVLink_attitude_message(10, 0, 0, 0, 0, 0, 0),
                MAV.MAVLink_local_position_ned_message(10, 0, 0, 0, 0, 0, 0),
                MAV.MAVLink_global_position_int_message(10, 0, 0, 0, 0, 0, 0, 0, 0),
                MAV.MAVLink_ekf_status_report_message(0x33F, 0, 0, 0, 0, 0)):
        peer.send(msg)
    pump_until(link, lambda: link.missing_streams() == [], "every stream")
    assert link.missing_streams() == []
    assert link.readiness() is None  # healthy, no prearm bit reported, EKF position ok
