"""SIGKILL to ``offboard fly --sitl`` mid-flight: the simulator outlives it only until the
vehicles have landed by their own failsafes, then exits and frees every port."""

from __future__ import annotations

import json
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.integration.sitl import port_free
from tests.integration.truthlog import read_truth
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
MISSION = REPO / "config" / "missions" / "demo_triangle.toml"
BASE = next_ports().client_base  # this worker's block (tests/ports.py)
COM_OF_LOSS_T = 1.0  # PX4's default, the simulator's too


@pytest.mark.realtime  # over UDP at --speed 4 or more: 50 ms of wall time is 0.5 s
@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.parametrize("action, failsafe_mode", [
    (0, "POSCTL"),  # PX4's default without RC: a descent in POSCTL, then auto-disarm
    (5, "AUTO.LOITER"),  # Hold where it is; the simulator, left alone, lands it later
])
def test_sigkill_of_the_service_leaves_no_simulator_and_every_vehicle_lands(
        tmp_path: Path, action: int, failsafe_mode: str) -> None:
    text = MISSION.read_text().replace("[mission]\n", f"[mission]\nclient_base_port = {BASE}\n", 1)
    start, end = text.index("[[world.obstacles]]"), text.index("[sim]")
    assert "[sim.params]" not in text
    mission = tmp_path / "demo.toml"
    mission.write_text(text[:start] + text[end:] + f"\n[sim.params]\nCOM_OBL_RC_ACT = {action}\n")
    log = tmp_path / "flight.mcap"
    # the phases as the service reaches them (--json lines on stdout), not from the log,
    # whose recorder runs at SCHED_IDLE and writes late on a busy machine
    proc = subprocess.Popen([sys.executable, "-m", "offboard", "fly", str(mission), "--sitl",
                             "--speed", "4", "--log", str(log), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO)
    assert proc.stderr is not None and proc.stdout is not None
    try:
        deadline = time.monotonic() + 90
        in_mission = False
        while time.monotonic() < deadline and not in_mission:
            ready, _, _ = select.select([proc.stdout], [], [], 1.0)
            if not ready:
                continue
            line = proc.stdout.readline()
            if not line:
                break
            in_mission = json.loads(line).get("phase") == "mission"
        assert in_mission, "the flight never reached the mission phase"
        time.sleep(1.0)
        proc.send_signal(signal.SIGKILL)  # no handler runs: the service just ends
        proc.wait(timeout=10)
        # the simulator holds the service's stderr: it reaches EOF when the simulator ends
        t_kill = time.monotonic()
        err = proc.stderr.read()
        exited_after_s = time.monotonic() - t_kill
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
        proc.stdout.close()
    gone = re.search(r"sitl-sim: t=([\d.]+)s: the process that started the simulator ended", err)
    assert gone, err
    t_orphan = float(gone.group(1))
    assert "every vehicle landed and disarmed; stopping" in err, err
    if action == 0:  # the failsafe landed them, not the simulator's last resort
        assert "landing it" not in err
        assert exited_after_s < 60.0
    else:  # Hold lasts until the simulator lands them, 60 s of vehicle time (15 s at 4x)
        assert err.count("landing it") == 3, err
        assert exited_after_s < 60.0
    for port in [BASE + i for i in range(3)] + [BASE + 40 + i for i in range(3)] + [BASE + 10]:
        assert port_free(port), port

    # the truth log reads to the end: every vehicle left OFFBOARD for its failsafe
    # within COM_OF_LOSS_T, then landed and disarmed
    truth = read_truth(tmp_path / "flight.truth.mcap")
    t = truth.t_s
    assert t[-1] >= t_orphan
    before = t <= t_orphan
    assert all(m == "OFFBOARD" for m in truth.modes[int(np.nonzero(before)[0][-1])])
    for i, name in enumerate(truth.names):
        left = [k for k in range(len(t)) if t[k] > t_orphan and truth.modes[k][i] != "OFFBOARD"]
        assert left, name
        assert t[left[0]] - t_orphan <= COM_OF_LOSS_T + 0.2, (name, t[left[0]] - t_orphan)
        assert truth.modes[left[0]][i] == failsafe_mode, truth.modes[left[0]][i]
        if action == 5:  # and held for 20 s: braked, then still, at the same height
            k0 = left[0]
            held = [k for k in range(k0, len(t)) if t[k] - t[k0] <= 20.0]
            assert all(truth.modes[k][i] == "AUTO.LOITER" for k in held), name
            still = [k for k in held if t[k] - t[k0] >= 5.0]
            p = truth.pos_ned_m[still, i]
            assert np.linalg.norm(p - p[0], axis=1).max() < 0.3, name
            assert np.abs(truth.pos_ned_m[held, i, 2] - truth.pos_ned_m[k0, i, 2]).max() < 0.5
    assert truth.landed_and_disarmed()
    assert truth.collisions == []
