"""MAVLink 2 signing, checked against pymavlink's own signing code and the spec's rules."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.common.config import ConfigError
from offboard.common.mavwire import FrameSink, MessageEncoder, split_frames
from offboard.common.signing import EPOCH_2015_S as EPOCH
from offboard.common.signing import (
    NEW_STREAM_MAX_AGE,
    Verifier,
    attach,
    load_key,
    signing_timestamp,
)

KEY = bytes(range(32))
HEARTBEAT = (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)


def _pymavlink(key: bytes, sysid: int = 7, link_id: int = 2) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(FrameSink(), srcSystem=sysid, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp(time.time())
    return mav


def _signed_by_pymavlink(mav: mavlink.MAVLink) -> bytes:
    mav.send(mavlink.MAVLink_heartbeat_message(*HEARTBEAT))
    return mav.file.frame  # type: ignore[no-any-return]


def test_the_fast_encoder_signs_byte_for_byte_as_pymavlink() -> None:
    ours = mavlink.MAVLink(FrameSink(), srcSystem=7, srcComponent=1)
    attach(ours, KEY, 2, time.time())
    theirs = _pymavlink(KEY)
    # ahead of the wall clock, so both count one up per frame (ours never goes behind it)
    ours.signing.timestamp = theirs.signing.timestamp = signing_timestamp(time.time()) + 10**8
    for _ in range(3):
        frame = MessageEncoder(mavlink.MAVLink_heartbeat_message).encode(ours, *HEARTBEAT, now_s=time.time())
        assert frame == _signed_by_pymavlink(theirs)
        assert frame[2] & 1 and len(frame) == 12 + 9 + 13
        # pymavlink's own receiver, with the key, accepts it
        rx = mavlink.MAVLink(None)
        rx.signing.secret_key = KEY
        assert rx.check_signature(bytearray(frame), 7, 1)
        assert split_frames(frame + frame) == [(0, 7, 1, frame), (0, 7, 1, frame)]


def test_frames_signed_by_pymavlink_are_accepted_once_and_the_rest_refused() -> None:
    v = Verifier(KEY, time.time)
    mav = _pymavlink(KEY)
    good = [_signed_by_pymavlink(mav) for _ in range(5)]
    assert all(v.check(f) for f in good)
    assert not v.check(good[2])  # replayed: not newer than the stream's last
    unsigned = mavlink.MAVLink(FrameSink(), srcSystem=7, srcComponent=1)
    unsigned.send(mavlink.MAVLink_heartbeat_message(*HEARTBEAT))
    assert not v.check(unsigned.file.frame)
    assert not v.check(_signed_by_pymavlink(_pymavlink(os.urandom(32))))  # another key
    tampered = bytearray(_signed_by_pymavlink(mav))
    tampered[11] ^= 1  # one payload bit
    assert not v.check(bytes(tampered))
    assert v.accepted == 5
    assert (v.rejected.replayed, v.rejected.unsigned, v.rejected.bad_signature) == (1, 1, 2)


def test_a_new_stream_more_than_a_minute_behind_is_refused() -> None:
    v = Verifier(KEY, time.time)
    old = _pymavlink(KEY, sysid=9)
    old.signing.timestamp = signing_timestamp(time.time()) - NEW_STREAM_MAX_AGE - 100_000  # 61 s ago
    assert not v.check(_signed_by_pymavlink(old))
    assert v.rejected.stale == 1
    recent = _pymavlink(KEY, sysid=9)
    recent.signing.timestamp = signing_timestamp(time.time()) - 30 * 100_000  # 30 s ago: accepted
    assert v.check(_signed_by_pymavlink(recent))


def test_a_forged_far_future_frame_does_not_lock_out_the_true_sender() -> None:
    """pymavlink's own check moves a stream's timestamp before it checks the signature;
    this one only moves it for a frame whose signature holds."""
    forger = _pymavlink(os.urandom(32))
    forger.signing.timestamp = signing_timestamp(time.time()) + 10**12
    true_sender = _pymavlink(KEY)
    v = Verifier(KEY, time.time)
    assert not v.check(_signed_by_pymavlink(forger))
    assert v.check(_signed_by_pymavlink(true_sender))


def test_key_files(tmp_path: Path) -> None:
    hexfile = tmp_path / "k.hex"
    hexfile.write_text(KEY.hex() + "\n")
    assert load_key(hexfile, "signing_key_file") == KEY
    raw = tmp_path / "k.bin"
    raw.write_bytes(KEY)
    assert load_key(raw, "signing_key_file") == KEY
    short = tmp_path / "short"
    short.write_text("abcd")
    with pytest.raises(ConfigError, match="32 bytes"):
        load_key(short, "signing_key_file")
    with pytest.raises(ConfigError, match="cannot read"):
        load_key(tmp_path / "none", "signing_key_file")


def test_a_long_running_sender_is_not_stale_to_a_receiver_that_starts_later() -> None:
    """pymavlink adds one per frame: 100 frames a second fall behind the wall clock by
    about a second every second. Signed sends catch up with the wall clock."""
    from offboard.common.signing import catch_up, signing_timestamp

    mav = mavlink.MAVLink(FrameSink(), srcSystem=7, srcComponent=1)
    attach(mav, KEY, 2, time.time())
    mav.signing.timestamp = signing_timestamp(time.time()) - 90 * 100_000  # 90 s of frames ago
    fast = MessageEncoder(mavlink.MAVLink_heartbeat_message).encode(mav, *HEARTBEAT, now_s=time.time())
    assert Verifier(KEY, time.time).check(fast)
    mav.signing.timestamp = signing_timestamp(time.time()) - 90 * 100_000
    catch_up(mav, time.time())
    assert Verifier(KEY, time.time).check(_signed_by_pymavlink(mav))
    assert "key" not in repr(Verifier(KEY, time.time)).split("(", 1)[1].split(",")[0]
    assert KEY.hex() not in repr(Verifier(KEY, time.time)) and str(KEY) not in repr(Verifier(KEY, time.time))


def test_the_simulator_checks_each_frame_against_its_target_vehicles_key() -> None:
    """uav1's key does not command uav2 through the GCS port, and a frame accepted on one
    port is a replay on another."""
    from dataclasses import replace

    from offboard.harness.memory import MemoryNetwork
    from sitl_sim.core import Simulation
    from sitl_sim.endpoint import MavlinkEndpoint, PortConfig
    from sitl_sim.scenario import default_scenario

    k1, k2 = bytes(range(32)), bytes(range(1, 33))
    scenario = default_scenario(2)
    scenario = replace(scenario, vehicles=(replace(scenario.vehicles[0], signing_key=k1),
                                           replace(scenario.vehicles[1], signing_key=k2)))
    net = MemoryNetwork()
    ports = PortConfig(host="127.0.0.1", base_port=9000, client_base_port=9100, gcs_port=9200,
                       gcs_bind_port=9300)
    endpoint = MavlinkEndpoint(Simulation(scenario), ports, port_factory=net.bind)
    endpoint.open()
    client = net.port("127.0.0.1", 9500)
    client.open()

    def arm(key: bytes, target: int, dst: int) -> bytes:
        mav = _pymavlink(key, sysid=255, link_id=4)
        msg = mavlink.MAVLink_command_long_message(target, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        frame = bytes(msg.pack(mav))
        client.send(frame, ("127.0.0.1", dst))
        endpoint.poll(0.0)
        return frame

    aps = endpoint.sim.autopilots
    arm(k1, 2, 9300)  # uav1's key, uav2 as the target, through the GCS port
    assert not aps[1].armed
    frame = arm(k1, 1, 9000)  # uav1's key to uav1's own port: accepted
    assert aps[0].armed
    aps[0].arm(False)
    client.send(frame, ("127.0.0.1", 9300))  # the same frame again, on the GCS port
    endpoint.poll(0.0)
    assert not aps[0].armed
    arm(k2, 2, 9300)  # uav2's key for uav2 on the GCS port
    assert aps[1].armed
    refused = endpoint.stats().refused
    assert (refused.bad_signature, refused.replayed) == (1, 1)
    endpoint.close()


def test_a_link_judges_signed_frames_on_its_own_clock() -> None:
    """A replay's clock is the recorded receive time: frames signed a day ago, read at
    the time they arrived, are as fresh as they were then (a replay of yesterday's log
    sees every vehicle), and the stale rule still holds on that clock."""
    from offboard.link.fake import FakeClock
    from offboard.link.flavours import PX4
    from offboard.link.mavlink_link import MavlinkLink

    day_ago = signing_timestamp(time.time()) - 86_400 * 100_000
    recorded_at = FakeClock(t0=EPOCH + day_ago / 100_000 + 0.01)  # 10 ms after sending
    link = MavlinkLink("v", 7, "udpout:127.0.0.1:9", PX4, (47.4, 8.5, 488.0),
                       clock=recorded_at, signing_key=KEY)
    sender = _pymavlink(KEY, sysid=7)
    sender.signing.timestamp = day_ago
    link._handle(_signed_by_pymavlink(sender), recorded_at.monotonic_s())
    assert link.verifier is not None
    assert link.verifier.accepted == 1 and link.verifier.rejected.stale == 0
    assert link.telemetry.last_rx_wall_s == recorded_at.monotonic_s()
    late = _pymavlink(KEY, sysid=7, link_id=5)  # a new stream, 61 s older than that clock
    late.signing.timestamp = day_ago - NEW_STREAM_MAX_AGE - 100_000
    link._handle(_signed_by_pymavlink(late), recorded_at.monotonic_s())
    assert link.verifier.rejected.stale == 1


def test_a_link_signs_on_its_injected_clock_not_the_machines() -> None:
    """In lockstep the wall clock is the simulated one: what a link signs is stamped on
    it, so two runs sign the same bytes."""
    from offboard.link.fake import FakeClock
    from offboard.link.flavours import PX4
    from offboard.link.mavlink_link import MavlinkLink

    class Sink:
        def open(self) -> None: ...
        def close(self) -> None: ...
        def fileno(self) -> None: return None
        def send(self, frame: bytes, addr: object) -> bool: return True

    sent: list[bytes] = []
    clock = FakeClock(t0=EPOCH + 100.0)  # 100 s after the signing epoch
    link = MavlinkLink("v", 7, "udpout:127.0.0.1:9", PX4, (47.4, 8.5, 488.0), clock=clock,
                       signing_key=KEY, tap=lambda _n, _d, frame, _t: sent.append(frame),
                       transport=Sink())  # type: ignore[arg-type]
    link.open()
    link.send_heartbeat()
    clock.t += 50.0
    link.send_velocity((1.0, 0.0, 0.0), 0.0)
    stamps = [int.from_bytes(f[-12:-6], "little") for f in sent]
    assert stamps == [100 * 100_000, 150 * 100_000]  # 10 us units since 2015, the clock's
