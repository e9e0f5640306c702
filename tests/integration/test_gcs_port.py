"""pymavlink on the GCS port (14550 by default) sees every vehicle and can command one."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.integration.sitl import command_long, mavutil, sitl

MAV = mavutil.mavlink


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_gcs_port_sees_every_vehicle_and_arms_one(tmp_path: Path) -> None:
    with sitl(base_port=26580, speed=2.0, vehicles=4, tmp_path=tmp_path) as sim:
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
