"""PX4 offboard rules over UDP with plain pymavlink: refusal without a stream, loss failsafe.

The failsafe is PX4 v1.16's with no RC (as the differential test finds it on PX4 SIH):
"Failsafe activated", POSCTL, a descent at once to the ground, then the auto-disarm.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from tests.integration.sitl import command_long, mavutil, sitl, wait_for
from tests.ports import next_ports

MAV = mavutil.mavlink
LOITER = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)
POSCTL = 3 << 16
OFFBOARD = 6 << 16
VEL_ONLY = 0x9C7
COM_OF_LOSS_T = 1.0


def set_param(conn, name: str, value: float) -> None:  # type: ignore[no-untyped-def]
    for _ in range(5):
        conn.mav.param_set_send(1, 1, name.encode(), value, MAV.MAV_PARAM_TYPE_REAL32)
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
        if m is not None and m.param_id == name:
            assert m.param_value == pytest.approx(value)
            return
    raise AssertionError(f"no PARAM_VALUE for {name}")


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("speed", [1.0, 10.0])
def test_offboard_is_refused_without_stream_and_setpoint_loss_descends_and_lands(
    speed: float, tmp_path: Path
) -> None:
    base = next_ports().sitl_base
    with sitl(base_port=base, speed=speed, tmp_path=tmp_path) as sim:
        conn = sim.connect(0)
        # the heartbeat stays at 1 Hz, as on PX4 (which refuses another rate)
        ack = command_long(conn, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 20_000)
        assert ack.result == MAV.MAV_RESULT_FAILED
        assert command_long(conn, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert command_long(conn, 1, MAV.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)).result == 0
        wait_for(conn, "HEARTBEAT", lambda m: m.custom_mode == LOITER, timeout_s=60 / speed + 5)
        pos = wait_for(conn, "GLOBAL_POSITION_INT")
        assert pos.relative_alt / 1000 == pytest.approx(2.5, abs=0.2)

        # 1. OFFBOARD without a setpoint stream is refused (armed, in the air)
        ack = command_long(conn, 1, MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert ack.result == MAV.MAV_RESULT_TEMPORARILY_REJECTED

        # 2. stream at 20 Hz of vehicle time, then OFFBOARD is accepted
        period = 0.05 / speed
        t_end = time.monotonic() + 1.0 / speed
        while time.monotonic() < t_end:
            conn.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED,
                                                         VEL_ONLY, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            time.sleep(period)
        conn.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, VEL_ONLY,
                                                     0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = command_long(conn, 1, MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert ack.result == MAV.MAV_RESULT_ACCEPTED
        # the heartbeat shows OFFBOARD within 1.6 s of vehicle time (more than one period
        # of the 1 Hz heartbeat), the setpoints streaming meanwhile; on the telemetry's
        # stamps, however slowly the machine runs the simulator (30 s of wall time at most)
        last_att_ms = 0
        t_first_ms: int | None = None
        seen_offboard = False
        wall_end = time.monotonic() + 30.0
        while t_first_ms is None or last_att_ms - t_first_ms < 1600:
            assert time.monotonic() < wall_end, "no telemetry for 1.6 s of vehicle time"
            conn.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED,
                                                         VEL_ONLY, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            deadline = time.monotonic() + period
            while time.monotonic() < deadline:
                m = conn.recv_match(type=["ATTITUDE", "HEARTBEAT"], blocking=True,
                                    timeout=max(deadline - time.monotonic(), 0.001))
                if m is not None and m.get_type() == "ATTITUDE":
                    last_att_ms = m.time_boot_ms
                    t_first_ms = last_att_ms if t_first_ms is None else t_first_ms
                elif m is not None and m.custom_mode == OFFBOARD:
                    seen_offboard = True
        assert seen_offboard

        # 3. setpoints stop: "Failsafe activated" within COM_OF_LOSS_T + 0.2 s of vehicle
        # time (the STATUSTEXT goes out at once; the 1 Hz heartbeat then shows POSCTL).
        # The last setpoint's vehicle time is bracketed: at least the newest telemetry
        # stamp seen before it, at most the stamp of the TIMESYNC answer to a request
        # sent right after it on the same socket (read in the same poll or a later one)
        conn.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, VEL_ONLY,
                                                     0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        t_sp_low_ms = last_att_ms
        conn.mav.timesync_send(0, 4242)
        t_sp_high_ms = None
        t_hold_ms = None
        deadline = time.monotonic() + 5.0 / speed + 10.0
        while time.monotonic() < deadline and t_hold_ms is None:
            m = conn.recv_match(type=["ATTITUDE", "STATUSTEXT", "TIMESYNC"], blocking=True,
                                timeout=0.1)
            if m is None:
                continue
            if m.get_type() == "ATTITUDE":
                last_att_ms = m.time_boot_ms
            elif m.get_type() == "TIMESYNC":
                if m.ts1 == 4242 and m.tc1 != 0:
                    t_sp_high_ms = m.tc1 / 1e6
            elif m.text == "Failsafe activated":
                t_hold_ms = last_att_ms  # at most the failsafe's time, by 20 ms at most less
        assert t_hold_ms is not None, "no failsafe after setpoint loss"
        assert t_sp_high_ms is not None, "no answer to the TIMESYNC request"
        hb = wait_for(conn, "HEARTBEAT", lambda m: m.custom_mode == POSCTL,
                      timeout_s=2.0 / speed + 10.0)
        assert hb.system_status == MAV.MAV_STATE_CRITICAL  # a failsafe
        assert COM_OF_LOSS_T - 0.05 <= (t_hold_ms - t_sp_low_ms) / 1000.0, (t_hold_ms, t_sp_low_ms)
        assert (t_hold_ms - t_sp_high_ms) / 1000.0 <= COM_OF_LOSS_T + 0.2, (t_hold_ms,
                                                                           t_sp_high_ms)

        # 4. it descends at once, in POSCTL (never LAND), and auto-disarms on the ground
        modes = set()

        def disarmed(m) -> bool:  # type: ignore[no-untyped-def]
            modes.add(m.custom_mode)
            return not (m.base_mode & 128)
        hb = wait_for(conn, "HEARTBEAT", disarmed, timeout_s=20 / speed + 3)
        assert hb is not None and LAND not in modes
        pos = wait_for(conn, "GLOBAL_POSITION_INT")
        assert abs(pos.relative_alt) < 100  # on the ground, within 0.1 m
