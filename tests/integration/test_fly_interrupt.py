"""Ctrl-C during a real flight: every vehicle is landed and disarmed, the log is complete."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from offboard.recording.reader import read_flight
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
MISSION = REPO / "config" / "missions" / "demo_triangle.toml"


@pytest.mark.realtime  # over UDP at --speed 4 or more: 50 ms of wall time is 0.5 s
@pytest.mark.slow
@pytest.mark.timeout(180)
def test_ctrl_c_mid_mission_lands_and_disarms_every_vehicle(tmp_path: Path) -> None:
    mission = tmp_path / "demo.toml"
    mission.write_text(MISSION.read_text().replace("[mission]\n",
                                                   f"[mission]\nclient_base_port = {next_ports().client_base}\n", 1))
    log = tmp_path / "flight.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "offboard", "fly", str(mission), "--sitl",
                             "--speed", "4", "--log", str(log), "--no-live"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            start_new_session=True)
    try:
        # the log is flushed every second: wait until it shows the mission phase
        deadline = time.monotonic() + 90
        in_mission = False
        while time.monotonic() < deadline and not in_mission:
            time.sleep(0.5)
            if log.exists():
                try:
                    in_mission = any(p.phase == "mission" for p in read_flight(log).phases)
                except Exception:  # the very first bytes may not hold a whole record yet
                    continue
        assert in_mission, "the flight never reached the mission phase"
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole group
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, out + err
    assert "FAILED: stop requested (Ctrl-C)" in out
    assert "STILL ARMED" not in out
    flight = read_flight(log)
    assert flight.complete
    phases = [p.phase for p in flight.phases]
    assert phases[-2:] == ["abort", "aborted"] and "mission" in phases
    with open(tmp_path / "flight.truth.mcap", "rb") as f:
        last = None
        for _s, _c, msg in make_reader(f).iter_messages(topics=["/truth/vehicles"]):
            last = json.loads(msg.data)
    assert last is not None
    for v in last["vehicles"]:
        assert not v["armed"] and v["on_ground"], v
