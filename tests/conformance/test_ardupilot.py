"""The service against real ArduPilot Copter SITL, stock parameters, no hand-made setup.

Each test starts its ArduPilot instances from a fresh eeprom at the same moment as the
service, so the first minute of an autopilot's life (no streams configured, STABILIZE,
an EKF without GPS that refuses to arm) is part of what is tested. Outcomes are judged
on the raw frames of the flight log, decoded with plain pymavlink.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest

from offboard.mission import load_mission
from offboard.recording.reader import read_flight
from tests.conformance.peers import (
    ORIGIN,
    REPO_ROOT,
    ardupilot_fleet,
    mission_toml,
)
from tests.conformance.rawlog import final_world_ned_m, of_type, raw_frames
from tests.integration.sitl import command_long, mavutil
from tests.integration.truthlog import json_messages

pytestmark = [pytest.mark.slow,
              pytest.mark.usefixtures("ardupilot_peer")]

# ArduPilot's --speedup; the service flies with --speed SPEEDUP. At 5 the three
# autopilots (a third of a core each) and the service filled both cores of a 2-core
# machine, and a slower one starved the planner past five ticks in a row (a planner
# fault, the safe outcome, but not what these tests look at)
SPEEDUP = 3.0
SPAWNS = [(0.0, -4.0, 0.0), (0.0, 0.0, 0.0), (0.0, 4.0, 0.0)]
GUIDED, LOITER, LAND_MODE, BRAKE = 4, 5, 9, 17
MAV = mavutil.mavlink


def _fly(tmp: Path, mission: Path, *extra: str, timeout_s: float = 240.0
         ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "offboard", "fly", str(mission), "--speed",
                           f"{SPEEDUP:g}", "--no-live", "--log", str(tmp / "flight.mcap"),
                           *extra], capture_output=True, text=True, timeout=timeout_s,
                          cwd=REPO_ROOT)


def _mission(tmp: Path, base_port: int, n: int = 3, autopilot: str = "ardupilot",
             extra: str = "") -> Path:
    conns = [f"udpin:127.0.0.1:{base_port + i}" for i in range(n)]
    path = tmp / "mission.toml"
    path.write_text(mission_toml("ardupilot_line", SPAWNS[:n], autopilot, conns, extra=extra))
    return path


def _fly_when(mpath: Path, log: Path, phase: str, then: Callable[[subprocess.Popen[str]], Any],
              delay_s: float = 1.0) -> tuple[int, str, str]:
    """``offboard fly`` in its own process group; once its log shows ``phase`` (the log is
    flushed every second) and ``delay_s`` more has passed, ``then(process)``; returns
    (exit code, stdout, stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "offboard", "fly", str(mpath), "--speed",
                             f"{SPEEDUP:g}", "--no-live", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO_ROOT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        reached = False
        while time.monotonic() < deadline and not reached and proc.poll() is None:
            time.sleep(0.5)
            try:
                reached = any(p.phase == phase for p in read_flight(log).phases)
            except Exception:  # the log's first bytes may not hold a whole record yet
                continue
        assert reached, f"the flight never reached the {phase} phase"
        time.sleep(delay_s)
        then(proc)
        out, err = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, out, err


@pytest.mark.timeout(300)
def test_three_copters_fly_the_formation_from_a_fresh_boot(tmp_path: Path) -> None:
    base = 14760
    mpath = _mission(tmp_path, base)
    mission = load_mission(mpath)
    log = tmp_path / "flight.mcap"
    # the service first (it may compile its kernels on a fresh install), the autopilots
    # once it waits for them: they boot while it watches
    with ExitStack() as stack:
        code, out, err = _fly_when(mpath, log, "connect", lambda p: stack.enter_context(
            ardupilot_fleet(tmp_path, SPAWNS, base, SPEEDUP)), delay_s=0.0)
    assert code == 0, out + err
    assert "SUCCESS" in out
    frames = raw_frames(log)
    slots = mission.final_slots_ned_m()
    for v in mission.vehicles:
        rx, tx = frames[f"/mavlink/{v.name}/rx"], frames[f"/mavlink/{v.name}/tx"]
        hb = of_type(rx, "HEARTBEAT")
        assert hb and all(m.autopilot == 3 and m.get_srcSystem() == v.sysid for m in hb)
        # stream negotiation: nothing streams on a fresh ArduPilot until asked
        cmds = of_type(tx, "COMMAND_LONG")
        asked = {int(c.param1) for c in cmds if c.command == 511}
        assert {1, 30, 32, 33, 193, 245} <= asked
        # it was not ready at first: the prearm bit clear, the EKF without a position
        status = of_type(rx, "SYS_STATUS")
        assert not status[0].onboard_control_sensors_health & 0x10000000
        first_arm = next(k for k, c in enumerate(cmds) if c.command == 400 and c.param1 == 1)
        # GUIDED before the arm, and the takeoff to a relative altitude
        modes = [k for k, c in enumerate(cmds) if c.command == 176 and int(c.param2) == GUIDED]
        assert modes and modes[0] < first_arm
        takeoff = [c for c in cmds if c.command == 22]
        assert takeoff and takeoff[0].param7 == pytest.approx(mission.takeoff_alt_m)
        assert any(c.command == 176 and int(c.param2) == LAND_MODE for c in cmds)
        sp = of_type(tx, "SET_POSITION_TARGET_LOCAL_NED")
        assert len(sp) > 50 and all(m.type_mask == 0xDC7 | 0x400 for m in sp)
        # the end: at its goal slot, on the ground, disarmed
        n_, e_, d_ = final_world_ned_m(rx, ORIGIN)
        assert math.hypot(n_ - slots[v.index][0], e_ - slots[v.index][1]) <= \
            mission.goal.radius_m, (v.name, n_, e_)
        assert abs(d_) < 0.5
        assert not hb[-1].base_mode & 0x80  # disarmed
        assert of_type(rx, "EXTENDED_SYS_STATE")[-1].landed_state == 1  # on the ground


@pytest.mark.timeout(300)
def test_ctrl_c_in_the_mission_lands_and_disarms_every_copter(tmp_path: Path) -> None:
    base = 14770
    # a goal far enough that the mission phase lasts
    mpath = _mission(tmp_path, base)
    mpath.write_text(mpath.read_text().replace("point_ned_m = [12.0", "point_ned_m = [60.0"))
    log = tmp_path / "flight.mcap"
    with ardupilot_fleet(tmp_path, SPAWNS, base, SPEEDUP) as aps:
        # what Ctrl-C in a terminal does: SIGINT to the whole group
        code, out, err = _fly_when(mpath, log, "mission",
                                   lambda p: os.killpg(p.pid, signal.SIGINT))
        assert all(ap.proc.poll() is None for ap in aps)  # the autopilots ran throughout
    assert code == 1, out + err
    assert "stop requested (Ctrl-C)" in out and "STILL ARMED" not in out
    frames = raw_frames(log)
    for i in range(3):
        rx, tx = frames[f"/mavlink/uav{i + 1}/rx"], frames[f"/mavlink/uav{i + 1}/tx"]
        cmds = of_type(tx, "COMMAND_LONG")
        assert any(c.command == 176 and int(c.param2) == LAND_MODE for c in cmds)
        assert not of_type(rx, "HEARTBEAT")[-1].base_mode & 0x80
        assert abs(final_world_ned_m(rx, ORIGIN)[2]) < 0.5


@pytest.mark.timeout(200)
def test_a_copter_that_can_never_arm_ends_the_run_with_its_own_reason(tmp_path: Path) -> None:
    """The battery arming check forced to fail (an arming voltage no battery has); the
    other vehicles stay disarmed."""
    base = 14780
    mpath = _mission(tmp_path, base, n=2, extra="ready_timeout_s = 60.0")
    with ardupilot_fleet(tmp_path, SPAWNS[:2], base, SPEEDUP,
                         params={1: {"BATT_ARM_VOLT": 30.0}}):
        r = _fly(tmp_path, mpath)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "uav2" in r.stdout and "ready to arm" in r.stdout
    assert "Battery" in r.stdout or "battery" in r.stdout, r.stdout  # its STATUSTEXT
    assert "STILL ARMED" not in r.stdout
    frames = raw_frames(tmp_path / "flight.mcap")
    for name in ("uav1", "uav2"):
        assert not any(c.command == 400 and c.param1 == 1
                       for c in of_type(frames[f"/mavlink/{name}/tx"], "COMMAND_LONG"))
    # its words are in the log's decoded channel too
    decoded = json_messages(tmp_path / "flight.mcap", ["/mavlink/uav2/decoded"])
    texts = [d["fields"]["text"] for _t, _lt, d in decoded if d["type"] == "STATUSTEXT"]
    assert any("Battery" in t for t in texts), texts


@pytest.mark.timeout(120)
def test_an_ardupilot_heartbeat_on_a_px4_vehicle_is_refused_before_any_command(
        tmp_path: Path) -> None:
    base = 14790
    mpath = _mission(tmp_path, base, n=1, autopilot="px4")
    with ardupilot_fleet(tmp_path, SPAWNS[:1], base, SPEEDUP):
        r = _fly(tmp_path, mpath)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "HEARTBEAT says autopilot ArduPilot (3), the mission says px4 (12)" in r.stdout
    tx = raw_frames(tmp_path / "flight.mcap").get("/mavlink/uav1/tx", [])
    assert not of_type(tx, "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED")


@pytest.mark.timeout(300)
def test_a_copter_whose_process_stops_is_declared_lost_and_the_others_land(
        tmp_path: Path) -> None:
    base = 14800
    mpath = _mission(tmp_path, base)
    mpath.write_text(mpath.read_text().replace("point_ned_m = [12.0", "point_ned_m = [60.0"))
    log = tmp_path / "flight.mcap"
    with ardupilot_fleet(tmp_path, SPAWNS, base, SPEEDUP) as aps:
        # uav2's autopilot freezes, armed, aloft
        code, out, err = _fly_when(
            mpath, log, "mission", lambda p: aps[1].proc.send_signal(signal.SIGSTOP))
    assert code == 1, out + err
    assert "uav2: link lost (no valid frame for" in out, out
    assert "last known: armed, in air" in out  # reported with its armed state
    frames = raw_frames(log)
    for name in ("uav1", "uav3"):
        rx, tx = frames[f"/mavlink/{name}/rx"], frames[f"/mavlink/{name}/tx"]
        assert any(c.command == 176 and int(c.param2) == LAND_MODE
                   for c in of_type(tx, "COMMAND_LONG"))
        assert not of_type(rx, "HEARTBEAT")[-1].base_mode & 0x80
        assert abs(final_world_ned_m(rx, ORIGIN)[2]) < 0.5
    # declared lost within the mission's link timeout (3 s of vehicle time, 1 s of wall
    # time at this speed) of its last frame, plus a margin for the loop and the recorder
    lost = [p for p in read_flight(log).phases if p.phase == "abort"]
    assert lost and "uav2: link lost" in lost[0].detail
    last_rx_ns = frames["/mavlink/uav2/rx"][-1][0]
    assert 0.0 < (lost[0].t_ns - last_rx_ns) * 1e-9 < 3.0 / SPEEDUP + 1.0


@pytest.mark.timeout(200)
def test_a_copter_flies_over_tcp(tmp_path: Path) -> None:
    """ArduPilot's own default: SERIAL0 a TCP server on 5760 + 10 I; the service dials."""
    instance = 3
    path = tmp_path / "mission.toml"
    path.write_text(mission_toml("ardupilot_tcp", SPAWNS[:1], "ardupilot",
                                 [f"tcp:127.0.0.1:{5760 + 10 * instance}"]))
    with ardupilot_fleet(tmp_path, SPAWNS[:1], None, SPEEDUP, first_instance=instance):
        time.sleep(1.0)  # its TCP server opens once the process is up
        r = _fly(tmp_path, path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout
    mission = load_mission(path)
    frames = raw_frames(tmp_path / "flight.mcap")
    rx = frames["/mavlink/uav1/rx"]
    assert of_type(rx, "HEARTBEAT") and of_type(rx, "GLOBAL_POSITION_INT")
    n_, e_, _ = final_world_ned_m(rx, ORIGIN)
    slot = mission.final_slots_ned_m()[0]
    assert math.hypot(n_ - slot[0], e_ - slot[1]) <= mission.goal.radius_m
    assert not of_type(rx, "HEARTBEAT")[-1].base_mode & 0x80


@pytest.mark.timeout(300)
def test_a_copter_a_ground_station_switches_to_loiter_is_left_to_it(tmp_path: Path) -> None:
    """A pilot's mode switch mid-mission: plain pymavlink on copter 2's SERIAL1 (ArduPilot's
    second TCP server, 5762 + 10 I, a ground station's port) asks for LOITER, with its
    sticks centred (RC_CHANNELS_OVERRIDE: SITL's own RC has the throttle at the bottom,
    and LOITER climbs or sinks at the throttle's command). Whoever switched it flies it
    now: the service sends it nothing more, lands the other two and reports it still
    armed."""
    base, first = 14810, 4
    mpath = _mission(tmp_path, base)
    mpath.write_text(mpath.read_text().replace("point_ned_m = [12.0", "point_ned_m = [60.0"))
    log = tmp_path / "flight.mcap"
    acks: list[Any] = []
    done = threading.Event()
    gcs: list[Any] = []

    def sticks_centred() -> None:  # RC_OVERRIDE_TIME is 3 s of its time: 1 s of ours
        while not done.wait(0.1):
            gcs[0].mav.rc_channels_override_send(2, 1, *([1500] * 8))

    def switch(_proc: subprocess.Popen[str]) -> None:
        gcs.append(mavutil.mavlink_connection(f"tcp:127.0.0.1:{5762 + 10 * (first + 1)}",
                                              source_system=255, source_component=190,
                                              dialect="ardupilotmega"))
        gcs[0].mav.rc_channels_override_send(2, 1, *([1500] * 8))
        threading.Thread(target=sticks_centred, daemon=True).start()
        acks.append(command_long(gcs[0], 2, MAV.MAV_CMD_DO_SET_MODE, 1, LOITER))

    try:
        with ardupilot_fleet(tmp_path, SPAWNS, base, SPEEDUP, first_instance=first):
            code, out, err = _fly_when(mpath, log, "mission", switch)
    finally:
        done.set()
        time.sleep(0.2)
        for conn in gcs:
            conn.close()
    assert acks and acks[0].result == MAV.MAV_RESULT_ACCEPTED, acks
    assert code == 1, out + err
    assert "uav2: left offboard for mode ardupilot:LOITER (armed, in air" in out, out
    assert "still armed: uav2" in out, out

    frames = raw_frames(log)
    rx2 = frames["/mavlink/uav2/rx"]
    hb2 = [(t, m) for t, m in rx2 if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    t_guided = next(t for t, m in hb2 if m.custom_mode == GUIDED)
    t_left = next(t for t, m in hb2 if t > t_guided and m.custom_mode != GUIDED)
    assert dict(hb2)[t_left].custom_mode == LOITER
    after = [m for t, m in frames["/mavlink/uav2/tx"] if t >= t_left]
    # nothing but the service's own heartbeat: no setpoint, no mode, no landing
    assert {m.get_type() for m in after} <= {"HEARTBEAT"}, {m.get_type() for m in after}
    # uav2 flies on in LOITER at its height, armed and in the air, to the end of the log
    assert hb2[-1][1].custom_mode == LOITER and hb2[-1][1].base_mode & 0x80
    assert of_type(rx2, "EXTENDED_SYS_STATE")[-1].landed_state == 2
    heights = [m.relative_alt * 1e-3 for t, m in rx2
               if t >= t_left and m.get_type() == "GLOBAL_POSITION_INT"]
    assert min(heights) > 2.0, (min(heights), heights[-1])
    for name in ("uav1", "uav3"):
        rx, tx = frames[f"/mavlink/{name}/rx"], frames[f"/mavlink/{name}/tx"]
        assert any(c.command == 176 and int(c.param2) == LAND_MODE
                   for c in of_type(tx, "COMMAND_LONG")), name
        assert not of_type(rx, "HEARTBEAT")[-1].base_mode & 0x80, name
        assert abs(final_world_ned_m(rx, ORIGIN)[2]) < 0.5, name
