"""The agents' message schema (offboard/agents/messages.py): bytes laid out as its text
documents them, built here by hand with struct, and every malformed message refused with
its cause."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from offboard.agents.messages import (
    PHASES,
    AutopilotLost,
    Kind,
    MessageError,
    Phase,
    State,
    Trajectory,
    decode,
    encode,
)

STAMP = 1_767_225_600_123_456_789


def _header(kind: int, seq: int, name: bytes, version: int = 1, magic: bytes = b"OFAG") -> bytes:
    return magic + struct.pack("<HBBIqB", version, kind, 0, seq, STAMP, len(name)) + name


def test_a_state_is_the_documented_bytes() -> None:
    s = State((1.0, -2.0, -10.5), (0.5, 0.0, -0.25), 0.3, armed=True, in_air=True)
    by_hand = _header(1, 7, b"uav2") + struct.pack("<7dB", 1.0, -2.0, -10.5, 0.5, 0.0, -0.25,
                                                   0.3, 0b011)
    assert encode("uav2", 7, STAMP, s) == by_hand
    m = decode(by_hand)
    assert (m.header.kind, m.header.seq, m.header.stamp_ns, m.header.vehicle) == (
        Kind.STATE, 7, STAMP, "uav2")
    assert m.body == s


@pytest.mark.parametrize("plan", [False, True])
def test_a_trajectory_is_the_documented_bytes(plan: bool) -> None:
    rng = np.random.default_rng(3)
    pos, vel = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    t = Trajectory(0.1, pos, vel)
    by_hand = (_header(3 if plan else 2, 1, b"a") + struct.pack("<dH", 0.1, 20)
               + struct.pack("<60d", *pos.ravel()) + struct.pack("<60d", *vel.ravel()))
    assert encode("a", 1, STAMP, t, plan=plan) == by_hand
    m = decode(by_hand)
    assert m.header.kind == (Kind.PLAN if plan else Kind.PREDICTION)
    assert m.body == t and t.horizon_s == pytest.approx(1.9)


def test_phase_and_autopilot_lost_round_trip() -> None:
    for phase in PHASES:
        assert decode(encode("v", 2, STAMP, Phase(phase, STAMP + 5))).body == Phase(phase,
                                                                                    STAMP + 5)
    by_hand = _header(5, 3, b"v") + struct.pack("<H", 9) + b"link lost"
    assert encode("v", 3, STAMP, AutopilotLost("link lost")) == by_hand
    assert decode(by_hand).body == AutopilotLost("link lost")


def _state_bytes() -> bytes:
    return encode("uav1", 1, STAMP, State((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))


@pytest.mark.parametrize("data, cause", [
    (b"OFAG", "shorter than a header"),
    (_header(1, 1, b"x", magic=b"MAVL") + bytes(57), "not an agent message"),
    (_header(1, 1, b"x", version=2) + bytes(57), "schema version 2"),
    (_header(9, 1, b"x"), "unknown message kind 9"),
    (_state_bytes()[:-3], "cut short"),
    (_state_bytes() + b"\0", "1 bytes after the end"),
    (_header(1, 1, b"x") + struct.pack("<7dB", float("nan"), 0, 0, 0, 0, 0, 0, 0),
     "not finite"),
    (_header(2, 1, b"x") + struct.pack("<dH", 0.1, 5) + bytes(40), "needs 240 bytes"),
    (_header(2, 1, b"x") + struct.pack("<dH", -0.1, 1) + bytes(48), "must be positive"),
    (_header(4, 1, b"x") + bytes([4]) + b"nope" + struct.pack("<q", 0), "unknown phase"),
    (_header(1, 1, b"\xff\xfe"), "not UTF-8"),
])
def test_a_malformed_message_is_refused_with_its_cause(data: bytes, cause: str) -> None:
    with pytest.raises(MessageError, match=cause):
        decode(data)


def test_what_cannot_be_sent_is_refused() -> None:
    with pytest.raises(MessageError, match="unknown phase"):
        encode("v", 1, STAMP, Phase("cruising"))
    with pytest.raises(MessageError, match="vehicle name of 0 bytes"):
        encode("", 1, STAMP, Phase("ready"))
    with pytest.raises(MessageError, match="3 positions and 2 velocities"):
        Trajectory(0.1, np.zeros((3, 3)), np.zeros((2, 3)))
