"""MAVLink 2 signing, checked against pymavlink's own signing code and the spec's rules."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.common.config import ConfigError
from offboard.common.mavwire import FrameSink, MessageEncoder, split_frames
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
    mav.signing.timestamp = signing_timestamp()
    return mav


def _signed_by_pymavlink(mav: mavlink.MAVLink) -> bytes:
    mav.send(mavlink.MAVLink_heartbeat_message(*HEARTBEAT))
    return mav.file.frame  # type: ignore[no-any-return]


def test_the_fast_encoder_signs_byte_for_byte_as_pymavlink() -> None:
    ours = mavlink.MAVLink(FrameSink(), srcSystem=7, srcComponent=1)
    attach(ours, KEY, 2)
    theirs = _pymavlink(KEY)
    theirs.signing.timestamp = ours.signing.timestamp
    for _ in range(3):
        frame = MessageEncoder(mavlink.MAVLink_heartbeat_message).encode(ours, *HEARTBEAT)
        assert frame == _signed_by_pymavlink(theirs)
        assert frame[2] & 1 and len(frame) == 12 + 9 + 13
        # pymavlink's own receiver, with the key, accepts it
        rx = mavlink.MAVLink(None)
        rx.signing.secret_key = KEY
        assert rx.check_signature(bytearray(frame), 7, 1)
        assert split_frames(frame + frame) == [(0, 7, 1, frame), (0, 7, 1, frame)]


def test_frames_signed_by_pymavlink_are_accepted_once_and_the_rest_refused() -> None:
    v = Verifier(KEY)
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
    v = Verifier(KEY)
    old = _pymavlink(KEY, sysid=9)
    old.signing.timestamp = signing_timestamp() - NEW_STREAM_MAX_AGE - 100_000  # 61 s ago
    assert not v.check(_signed_by_pymavlink(old))
    assert v.rejected.stale == 1
    recent = _pymavlink(KEY, sysid=9)
    recent.signing.timestamp = signing_timestamp() - 30 * 100_000  # 30 s ago: accepted
    assert v.check(_signed_by_pymavlink(recent))


def test_a_forged_far_future_frame_does_not_lock_out_the_true_sender() -> None:
    """pymavlink's own check moves a stream's timestamp before it checks the signature;
    this one only moves it for a frame whose signature holds."""
    forger = _pymavlink(os.urandom(32))
    forger.signing.timestamp = signing_timestamp() + 10**12
    true_sender = _pymavlink(KEY)
    v = Verifier(KEY)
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
