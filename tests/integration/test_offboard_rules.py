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
        last_att_ms = 0
        t_end = time.monotonic() + 1.6 / speed  # more than one period of the 1 Hz heartbeat
        seen_offboard = False
        t_last_sp_ms = 0
        while time.monotonic() < t_end:
            conn.mav.set_position_target_local_ned_send(0, 1, 1, MAV.MAV_FRAME_LOCAL_NED,
                                                         VEL_ONLY, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            # vehicle time of this setpoint: at least the newest telemetry stamp seen
            t_last_sp_ms = last_att_ms
            deadline = time.monotonic() + period
            while time.monotonic() < deadline:
                m = conn.recv_match(type=["ATTITUDE", "HEARTBEAT"], blocking=True,
                                    timeout=max(deadline - time.monotonic(), 0.001))
                if m is not None and m.get_type() == "ATTITUDE":
                    last_att_ms = m.time_boot_ms
                elif m is not None and m.custom_mode == OFFBOARD:
                    seen_offboard = True
        assert seen_offboard

        # 3. setpoints stop: "Failsafe activated" within COM_OF_LOSS_T + 0.2 s of vehicle
        # time (the STATUSTEXT goes out at once; the 1 Hz heartbeat then shows POSCTL)
        t_hold_ms = None
        deadline = time.monotonic() + 5.0 / speed + 2.0
        while time.monotonic() < deadline and t_hold_ms is None:
            m = conn.recv_match(type=["ATTITUDE", "STATUSTEXT"], blocking=True, timeout=0.1)
            if m is None:
                continue
            if m.get_type() == "ATTITUDE":
                last_att_ms = m.time_boot_ms
            elif m.text == "Failsafe activated":
                t_hold_ms = last_att_ms
        assert t_hold_ms is not None, "no failsafe after setpoint loss"
        hb = wait_for(conn, "HEARTBEAT", lambda m: m.custom_mode == POSCTL,
                      timeout_s=2.0 / speed + 2)
        assert hb.system_status == MAV.MAV_STATE_CRITICAL  # a failsafe
        delay_s = (t_hold_ms - t_last_sp_ms) / 1000.0
        assert COM_OF_LOSS_T - 0.05 <= delay_s <= COM_OF_LOSS_T + 0.2, delay_s

        # 4. it descends at once, in POSCTL (never LAND), and auto-disarms on the ground
        modes = set()

        def disarmed(m) -> bool:  # type: ignore[no-untyped-def]
            modes.add(m.custom_mode)
            return not (m.base_mode & 128)
        hb = wait_for(conn, "HEARTBEAT", disarmed, timeout_s=20 / speed + 3)
        assert hb is not None and LAND not in modes
        pos = wait_for(conn, "GLOBAL_POSITION_INT")
        assert abs(pos.relative_alt) < 100  # on the ground, within 0.1 m
