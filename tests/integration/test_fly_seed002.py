"""Seed 002's mission flown end to end, in lockstep and over UDP, judged on the truth log.

The lockstep flight (in-process, no network) and ``offboard fly --sitl`` (UDP against
the simulator as a child process) must each reproduce the seed's result, and reach the
same outcome within stated tolerances.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from offboard.common.geometry import obstacle_clearance_m
from offboard.fleet.metrics import AVOIDANCE_HYSTERESIS_M
from offboard.harness.lockstep import fly_lockstep, load_sim_scenario
from offboard.mission import Mission, load_mission
from offboard.service import build_planner
from sitl_sim.core import Simulation
from tests.integration.truthlog import read_truth
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
MISSION = REPO / "config" / "missions" / "seed002_tetrahedron.toml"


@dataclass(frozen=True)
class Figures:
    """What a seed 002 flight achieved, from the simulator's truth alone."""

    offboard_s: float  # time all vehicles spent in OFFBOARD
    min_separation_m: float
    min_clearance_m: float
    settled_formation_error_m: float


def judge_seed002(truth_path: Path, mission: Mission) -> Figures:
    """Seed 002's result, checked on the truth log: goal, bounds, the obstacles' effect."""
    truth = read_truth(truth_path)
    t, pos, modes = truth.t_s, truth.pos_ned_m, truth.modes
    n = len(mission.vehicles)
    slots = mission.final_slots_ned_m()

    # 1. every vehicle reached its goal slot, then landed and disarmed; nothing touched
    dist_goal = np.linalg.norm(pos - slots[None], axis=2).min(axis=0)
    assert np.all(dist_goal <= mission.goal.radius_m), dist_goal
    assert truth.landed_and_disarmed()
    assert truth.collisions == []

    # 2. the safety distances held throughout, from ground truth
    clear = obstacle_clearance_m(pos.reshape(-1, 3), mission.world.obstacles, 0.0)
    min_clear = float(clear.min())
    assert min_clear >= mission.safety.min_obstacle_clearance_m, min_clear
    min_sep = truth.min_separation_m()
    assert min_sep >= mission.safety.min_separation_m, min_sep
    # the obstacles really were in the way: the avoidance task had to act
    assert min_clear < mission.safety.d_safe_obstacle_m

    # 3. after the obstacles the formation error falls back below the mission's bound
    # (the formation bound's own rule: a vehicle within d_safe_obstacle_m is avoiding until
    # it is AVOIDANCE_HYSTERESIS_M farther out; the fleet rides that edge for half a
    # minute, where a bare "< d_safe" flips with centimetres)
    offboard = np.array([all(m == "OFFBOARD" for m in row) for row in modes])
    closest = clear.reshape(len(t), n, -1).min(axis=(1, 2))
    near = np.zeros(len(t), dtype=bool)
    state = False
    for k, c in enumerate(closest):
        state = bool(c < mission.safety.d_safe_obstacle_m
                     + (AVOIDANCE_HYSTERESIS_M if state else 0.0))
        near[k] = state
    last_near = t[near].max()
    window = offboard & (t >= last_near + mission.safety.settle_s)
    assert window.sum() > 25, "the mission must continue after the obstacles"
    offsets = mission.offsets_array
    assert offsets is not None
    rel = pos - pos.mean(axis=1, keepdims=True)
    want = offsets - offsets.mean(axis=0)
    err = np.linalg.norm(rel - want[None], axis=2).max(axis=1)
    assert err[window].max() <= mission.safety.max_formation_error_m, err[window].max()
    assert err[offboard & near].max() > err[window].max()  # the obstacles did disturb it
    dt = float(np.median(np.diff(t)))
    return Figures(float(offboard.sum() * dt), min_sep, min_clear, float(err[window].max()))


@pytest.fixture(scope="module")
def lockstep_figures(tmp_path_factory: pytest.TempPathFactory) -> Figures:
    """Seed 002 flown in lockstep (in-process, no UDP), judged on its truth log."""
    tmp = tmp_path_factory.mktemp("seed002_lockstep")
    mission = load_mission(MISSION)
    # the simulator's and the planner's compiled kernels are loaded (or compiled, on a
    # fresh install) before the clock starts: they are not the flight
    Simulation(load_sim_scenario(mission))
    planner = build_planner(mission)
    flight = fly_lockstep(mission, None, planner=planner, truth_path=tmp / "truth.mcap")
    assert flight.result.success, flight.result.reason
    # its speed is tools/bench_lockstep.py's to measure, not a test's: the same flight's
    # CPU time ranged over 3.8-5.4 s on the shared machine
    return judge_seed002(tmp / "truth.mcap", mission)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_seed002_flies_in_lockstep(lockstep_figures: Figures) -> None:
    assert lockstep_figures.offboard_s > 30.0


@pytest.mark.realtime  # over UDP at --speed 4 or more: 50 ms of wall time is 0.5 s
# in the real autopilots' group, one at a time (tests/conftest.py): beside PX4's
# instances, whose threads run SCHED_FIFO ahead of this test's niceness, three
# clean-clone runs in a row stalled a tick of this or the other speed-5 flight past a
# vehicle's offboard timeout or the planner's budget
@pytest.mark.alone
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_seed002_flies_over_udp_and_reaches_the_lockstep_outcome(
        tmp_path: Path, lockstep_figures: Figures) -> None:
    text = MISSION.read_text().replace("[mission]\n", f"[mission]\nclient_base_port = {next_ports().client_base}\n", 1)
    mission_path = tmp_path / "seed002_tetrahedron.toml"
    mission_path.write_text(text)
    mission = load_mission(mission_path)
    log = tmp_path / "flight.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mission_path), "--sitl",
                        "--speed", "5", "--log", str(log), "--no-live"],
                       capture_output=True, text=True, timeout=280, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout
    udp = judge_seed002(tmp_path / "flight.truth.mcap", mission)
    check_flight_log(log, mission)
    # the recorded frames through the pipeline again give every recorded setpoint
    rp = subprocess.run([sys.executable, "-m", "offboard", "replay", str(log), "--check"],
                        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert rp.returncode == 0, rp.stdout + rp.stderr
    # the same outcome within these tolerances: the network's timing (jitter, a loaded
    # machine) moves the fleet by centimetres and the mission by a few ticks
    ls = lockstep_figures
    assert udp.offboard_s == pytest.approx(ls.offboard_s, rel=0.05), (udp, ls)
    assert udp.min_separation_m == pytest.approx(ls.min_separation_m, abs=0.3), (udp, ls)
    assert udp.min_clearance_m == pytest.approx(ls.min_clearance_m, abs=0.5), (udp, ls)
    assert udp.settled_formation_error_m == pytest.approx(ls.settled_formation_error_m,
                                                          abs=0.3), (udp, ls)


def check_flight_log(log: Path, mission) -> None:  # type: ignore[no-untyped-def]
    """The raw frames decode with plain pymavlink into what was sent and received."""
    from pymavlink.dialects.v20 import ardupilotmega as plain

    frames: dict[str, list[tuple[int, object]]] = {}
    setpoint_ticks = 0
    with open(log, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages():
            if channel.topic == "/planner/setpoints":
                setpoint_ticks += 1
            if channel.message_encoding != "mavlink":
                continue
            assert channel.topic.endswith("/" + channel.metadata["direction"])
            assert int(channel.metadata["sysid"]) >= 1
            parser = plain.MAVLink(None)
            msgs = parser.parse_buffer(message.data)
            assert msgs is not None and len(msgs) == 1, message.data
            frames.setdefault(channel.topic, []).append((message.log_time, msgs[0]))
        attachments = [a.name for a in reader.iter_attachments()]
    assert attachments == ["mission.toml"]
    for v in mission.vehicles:
        rx = [m for _, m in frames[f"/mavlink/{v.name}/rx"]]
        tx = [m for _, m in frames[f"/mavlink/{v.name}/tx"]]
        # received: the vehicle's own telemetry, PX4 heartbeats from its system id
        hb = [m for m in rx if m.get_type() == "HEARTBEAT"]
        assert hb and all(m.get_srcSystem() == v.sysid and m.autopilot == 12 for m in hb)
        assert {"ATTITUDE", "LOCAL_POSITION_NED", "COMMAND_ACK", "HOME_POSITION"} <= {
            m.get_type() for m in rx}
        # sent: velocity setpoints in LOCAL_NED to this vehicle, one per planner tick
        sp = [m for m in tx if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert all(m.target_system == v.sysid and m.coordinate_frame == 1 for m in sp)
        assert abs(len(sp) - setpoint_ticks) <= 2
        cmds = [m.command for m in tx if m.get_type() == "COMMAND_LONG"]
        assert {400, 22, 176, 21} <= set(cmds)  # arm, takeoff, set mode, land
        acks = [m for m in rx if m.get_type() == "COMMAND_ACK"]
        assert all(a.result == 0 for a in acks)
        # sequence numbers of each direction run on without gaps on loopback
        seqs = [m.get_seq() for m in tx]
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))
        times = [t for t, _ in frames[f"/mavlink/{v.name}/rx"]]
        assert times == sorted(times)
