"""Garbage and mutated frames on every port leave the simulator running and correct."""

from __future__ import annotations

import math
import re
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from tests.integration.sitl import command_long, mavutil, sitl, wait_for
from tests.ports import next_ports

MAV = mavutil.mavlink


def valid_frames(rng: np.random.Generator) -> list[bytes]:
    """Well-formed frames of the messages the simulator handles, with hostile field values."""
    mav = MAV.MAVLink(None, srcSystem=200, srcComponent=1)
    nasty = [math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -0.0]
    out = []
    for _ in range(40):
        f = [float(rng.choice(nasty)) if rng.random() < 0.5 else float(rng.normal(0, 1e4))
             for _ in range(12)]
        target = int(rng.integers(0, 256))
        msgs = [
            # never a valid "arm" (p1 = 1): the vehicles must stay disarmed through the fuzz
            MAV.MAVLink_command_long_message(target, 1, MAV.MAV_CMD_DO_SET_MODE, 0, *f[:7]),
            MAV.MAVLink_command_long_message(target, 1, int(rng.integers(0, 65536)), 0, *f[:7]),
            MAV.MAVLink_command_long_message(target, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                             float(rng.choice([math.nan, 0.0, -1.0])), *f[1:7]),
            MAV.MAVLink_command_int_message(target, 1, int(rng.integers(0, 30)),
                                            MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, f[0], f[1],
                                            f[2], f[3], int(rng.integers(-2**31, 2**31)),
                                            int(rng.integers(-2**31, 2**31)), f[4]),
            MAV.MAVLink_set_position_target_local_ned_message(
                0, target, 1, int(rng.integers(0, 256)), int(rng.integers(0, 65536)), *f[:11]),
            MAV.MAVLink_param_set_message(target, 1, bytes(rng.integers(0, 256, 16, dtype=np.uint8)),
                                          f[0], int(rng.integers(0, 256))),
            MAV.MAVLink_param_request_read_message(target, 1, b"MIS_TAKEOFF_ALT",
                                                   int(rng.integers(-32768, 32768))),
            MAV.MAVLink_param_request_list_message(target, 1),
            MAV.MAVLink_timesync_message(int(rng.integers(0, 2**62)), int(rng.integers(0, 2**62))),
            # a known message the simulator has no use for
            MAV.MAVLink_vfr_hud_message(f[0], f[1], int(rng.integers(-32768, 32768)), 0, f[2], f[3]),
        ]
        for m in msgs:
            out.append(bytes(m.pack(mav)))
    return out


def mutate(frame: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(frame)
    kind = rng.integers(0, 5)
    if kind == 0 and b:  # flip bytes
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
    elif kind == 1:  # truncate
        b = b[: int(rng.integers(0, len(b)))]
    elif kind == 2:  # duplicate and concatenate with noise
        b = b + bytes(rng.integers(0, 256, int(rng.integers(0, 20)), dtype=np.uint8)) + b
    elif kind == 3:  # a length field that lies
        if len(b) > 1:
            b[1] = int(rng.integers(0, 256))
    else:  # a MAVLink 1 start byte on a v2 frame
        if b:
            b[0] = 0xFE
    return bytes(b)


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_random_and_mutated_frames_on_every_port_leave_the_simulator_running_and_correct(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(20261212)
    n = 2
    with sitl(base_port=next_ports().sitl_base, speed=2.0, vehicles=n, tmp_path=tmp_path) as sim:
        conns = [sim.connect(i) for i in range(n)]
        ports = [sim.base_port + i for i in range(n)] + [sim.base_port + 200]
        frames = valid_frames(rng)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent = 0
        for _round in range(6):
            for port in ports:
                for _ in range(120):
                    r = rng.random()
                    if r < 0.3:
                        data = bytes(rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8))
                    elif r < 0.6:
                        data = mutate(frames[int(rng.integers(0, len(frames)))], rng)
                    elif r < 0.8:
                        data = frames[int(rng.integers(0, len(frames)))]
                    else:
                        # a valid header of an unknown message id with a random payload
                        payload = bytes(rng.integers(0, 256, int(rng.integers(0, 60)), dtype=np.uint8))
                        data = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 7, 200, 1,
                                           0xBEEF, 0x01) + payload + b"\x00\x00"
                    tx.sendto(data, ("127.0.0.1", port))
                    sent += 1
            time.sleep(0.05)
            assert sim.proc.poll() is None, "simulator died under fuzz\n" + sim.log()[-3000:]
        tx.close()

        # still alive and correct on every vehicle port
        for i, conn in enumerate(conns):
            while conn.recv_match(blocking=False) is not None:
                pass
            hb = wait_for(conn, "HEARTBEAT", timeout_s=5)
            assert hb.get_srcSystem() == i + 1
            assert not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, "fuzz must not arm"
            conn.mav.param_request_read_send(i + 1, 1, b"MIS_TAKEOFF_ALT", -1)
            pv = wait_for(conn, "PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
            assert pv.param_value == pytest.approx(2.5)
            lp = wait_for(conn, "LOCAL_POSITION_NED")
            assert all(math.isfinite(v) for v in (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz))
            assert abs(lp.x) < 0.01 and abs(lp.y) < 0.01 and abs(lp.z) < 0.01
            ack = command_long(conn, i + 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert ack.result == MAV.MAV_RESULT_ACCEPTED
            ack = command_long(conn, i + 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            assert ack.result == MAV.MAV_RESULT_ACCEPTED
        sim.proc.terminate()
        sim.proc.wait(timeout=10)
        log = sim.log()
        m = re.search(r"bad frames (\d+), unknown msgs (\d+)", log)
        rx = re.search(r"rx (\d+) datagrams", log)
        assert m is not None and rx is not None, log[-2000:]
        bad, unknown = int(m.group(1)), int(m.group(2))
        # garbage is counted, not silently eaten: against what reached the simulator, as
        # a simulator slowed by load may have lost some to its full socket buffers
        received = int(rx.group(1))
        assert received <= sent + 100, (received, sent)  # datagrams, not frames
        assert bad > 0.2 * received * 0.5, (bad, received, sent)
        assert unknown > 0
        assert "Traceback" not in log
