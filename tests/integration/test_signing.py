"""MAVLink 2 signing on both ends: a signed fleet flies, strangers cannot arm a vehicle,
and a client with the key can. Judged on the truth log and on raw frames checked with
pymavlink's own signature code."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from offboard.common.signing import signing_timestamp
from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from tests.integration.sitl import command_long, mavutil, sitl, wait_for
from tests.integration.truthlog import read_truth
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"
MAV = mavutil.mavlink
KEY = bytes.fromhex("8d1f3a6c" * 8)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_signed_fleet_flies_the_demo_and_every_frame_is_signed(tmp_path: Path) -> None:
    (tmp_path / "fleet.key").write_text(KEY.hex() + "\n")
    mission_path = tmp_path / "demo.toml"
    mission_path.write_text(DEMO.read_text().replace(
        "[mission]\n", '[mission]\nsigning_key_file = "fleet.key"\n', 1))
    mission = load_mission(mission_path)
    assert all(v.signing_key == KEY for v in mission.vehicles)
    assert KEY.hex() not in mission.text and "8d1f3a6c" not in repr(mission)
    log, truth_path = tmp_path / "f.mcap", tmp_path / "f.truth.mcap"
    flight = fly_lockstep(mission, log, truth_path=truth_path)
    assert flight.result.success, flight.result.reason
    truth = read_truth(truth_path)
    assert truth.collisions == [] and truth.landed_and_disarmed()
    # every vehicle climbed to its takeoff height and flew north to the goal
    assert float((-truth.pos_ned_m[:, :, 2]).max(axis=0).min()) > mission.takeoff_alt_m - 0.5
    assert float(np.abs(truth.pos_ned_m[:, :, 0]).max()) > 30.0

    # every frame each way carries a signature that pymavlink accepts with the key,
    # each stream's timestamps rising; the log says signing was on and holds no key
    checkers: dict[str, object] = {}
    counts = {"rx": 0, "tx": 0}
    raw = log.read_bytes()
    assert KEY not in raw and KEY.hex().encode() not in raw
    with open(log, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages():
            if ch.message_encoding != "mavlink":
                continue
            assert ch.metadata["signing"] == "on"
            frame = bytearray(msg.data)
            assert frame[0] == 0xFD and frame[2] & 1, ch.topic
            rx = checkers.setdefault(ch.topic, MAV.MAVLink(None))
            rx.signing.secret_key = KEY  # type: ignore[attr-defined]
            assert rx.check_signature(frame, frame[5], frame[6]), ch.topic  # type: ignore[attr-defined]
            counts[ch.metadata["direction"]] += 1
    assert counts["rx"] > 1000 and counts["tx"] > 500, counts
    # the signed log replays without the key: every tick the same as flown
    r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(log), "--check"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical to the recording" in r.stdout
    # with another key in the mission's key file, every recorded frame is refused: the
    # replay diverges at its first tick and says why
    (tmp_path / "fleet.key").write_text(os.urandom(32).hex() + "\n")
    r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(log), "--check"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "(tick 0)" in r.stdout and "for a bad signature" in r.stdout, r.stdout
    assert "is the mission's signing key the flight's?" in r.stdout


def _arm_frame(mav, target: int) -> bytes:  # type: ignore[no-untyped-def]
    msg = MAV.MAVLink_command_long_message(target, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           1, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(mav))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_strangers_cannot_arm_a_signed_vehicle_and_the_key_holder_can(tmp_path: Path) -> None:
    key_file = tmp_path / "v.key"
    key_file.write_bytes(KEY)
    truth_path = tmp_path / "truth.mcap"
    with sitl("--signing-key", str(key_file), "--truth-log", str(truth_path),
              base_port=next_ports().sitl_base, vehicles=1, tmp_path=tmp_path) as sim:
        port = sim.base_port
        owner = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sim.client_base_port}",
                                           source_system=255, source_component=190,
                                           dialect="ardupilotmega")
        sim.conns.append(owner)
        # pymavlink refuses unsigned telemetry once it has the key: the vehicle signs
        owner.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=None)
        hb = owner.wait_heartbeat(timeout=10)
        assert hb is not None and hb.get_srcSystem() == 1
        assert owner.mav.signing.goodsig_count > 0

        # the stranger: 1,000 arm requests straight at the vehicle's port
        stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                              source_component=190, dialect="ardupilotmega")
        sim.conns.append(stranger)
        plain = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
        forger = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
        forger.signing.secret_key = os.urandom(32)
        forger.signing.sign_outgoing = True
        forger.signing.timestamp = signing_timestamp(time.time())
        # a signed arm request captured on the way and held back, while a newer frame of
        # the same stream went through: re-sent, it is a replay
        thief = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
        thief.signing.secret_key = KEY
        thief.signing.sign_outgoing = True
        thief.signing.link_id = 7
        thief.signing.timestamp = signing_timestamp(time.time())
        captured = _arm_frame(thief, 1)
        # the key holder's own pings, on a stream of their own: each is answered once the
        # simulator has read every frame sent before it (one socket, in order), so at most
        # one batch is ever queued at its port: well under the socket's buffer, none lost
        pinger = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
        pinger.signing.secret_key = KEY
        pinger.signing.sign_outgoing = True
        pinger.signing.link_id = 8
        pinger.signing.timestamp = signing_timestamp(time.time())
        answers: list[str] = []  # every message the stranger's port received, by type

        def answered(link: MAV.MAVLink, seq: int) -> None:
            msg = MAV.MAVLink_ping_message(0, seq, 0, 0)
            stranger.write(bytes(msg.pack(link)))
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                m = stranger.recv_match(blocking=True, timeout=0.1)
                if m is None:
                    continue
                answers.append(m.get_type())
                if m.get_type() == "PING" and m.seq == seq and m.get_srcSystem() == 1:
                    return
            raise AssertionError(f"no answer to the signed ping {seq} within 10 s\n"
                                 + sim.log()[-2000:])

        answered(thief, 0)  # the newer frame of the captured one's stream, accepted
        batches = 20
        for b in range(batches):
            for k in range(50 * b, 50 * b + 50):
                if k % 3 == 0:
                    stranger.write(_arm_frame(plain, 1))
                elif k % 3 == 1:
                    stranger.write(_arm_frame(forger, 1))
                else:
                    stranger.write(captured)
            answered(pinger, 1 + b)
        signed_sent = 1 + batches  # the thief's newer ping and the pinger's
        # an accepted arm request is always answered (accepted or denied): none was
        assert "COMMAND_ACK" not in answers
        hb = wait_for(owner, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        assert not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
        t_owner_ms = wait_for(owner, "ATTITUDE").time_boot_ms

        # the key holder arms and flies
        ack = command_long(owner, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        home = wait_for(owner, "GLOBAL_POSITION_INT")
        ack = command_long(owner, 1, MAV.MAV_CMD_NAV_TAKEOFF, math.nan, 0, 0, math.nan,
                           math.nan, math.nan, home.alt / 1000.0 + 3.0)
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        wait_for(owner, "LOCAL_POSITION_NED", lambda m: m.z < -2.5, timeout_s=20)
        assert owner.mav.signing.badsig_count == 0
    # the simulator's own books: what it accepted is the key holders' frames and nothing
    # else, and every other frame that reached it was refused, for its own reason (each
    # cause at most the frames of that kind sent: 334 unsigned, 333 forged, 333 replays;
    # paced, all of them arrive, but the count does not rely on it)
    log = sim.log()
    rx = re.search(r"rx (\d+) datagrams, (\d+) msgs accepted, .*bad frames (\d+), ", log)
    refused = re.search(r"refused \(signing\): unsigned (\d+), bad signature (\d+), "
                        r"replayed (\d+), stale (\d+)", log)
    assert rx and refused, log[-2000:]
    datagrams, accepted, bad = (int(x) for x in rx.groups())
    unsigned, forged, replayed, stale = (int(x) for x in refused.groups())
    good = owner.mav.total_packets_sent + signed_sent
    assert bad == 0 and accepted == good, (log[-2000:], good)
    assert unsigned + forged + replayed + stale == datagrams - good
    assert 0 < unsigned <= 334 and 0 < forged <= 333 and 0 < replayed <= 333, log[-2000:]
    assert stale == 0
    truth = read_truth(truth_path)
    before = truth.t_s < t_owner_ms / 1000.0
    assert before.sum() > 25 and not truth.armed[before].any()  # never armed by the stranger
    assert truth.armed[~before].any() and float(-truth.pos_ned_m[:, 0, 2].min()) > 2.5
