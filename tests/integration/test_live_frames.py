"""The live view over a whole flight: every phase in order, the last frame the final state."""

from __future__ import annotations

import io
import re
from pathlib import Path

import pytest
from rich.console import Console

from offboard.fleet import FleetSnapshot
from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from offboard.report.live import render

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"
PHASES = ["connect", "streams", "health", "arm", "takeoff", "prestream", "offboard",
          "mission", "hold", "land", "done"]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_live_view_shows_every_phase_in_order_and_ends_on_the_final_state(
        tmp_path: Path) -> None:
    mission = load_mission(DEMO)
    frames: list[str] = []

    def on_update(snap: FleetSnapshot) -> None:
        console = Console(record=True, width=160, file=io.StringIO())
        console.print(render(snap, mission.name))
        frames.append(console.export_text())

    flight = fly_lockstep(mission, tmp_path / "f.mcap", on_update=on_update)
    assert flight.result.success, flight.result.reason
    shown = []
    for text in frames:
        m = re.search(r"phase (\w+)", text)
        assert m, text
        if not shown or shown[-1] != m.group(1):
            shown.append(m.group(1))
    assert shown == PHASES, shown
    # a table in every phase: one row per vehicle, from the first frame on
    for text in frames:
        assert all(re.search(rf"^\W*{v.name}\b", text, re.M) for v in mission.vehicles), text
    mission_frames = [f for f in frames if "phase mission" in f]
    assert len(mission_frames) > 10  # it keeps updating through the mission
    last = frames[-1]
    assert "SUCCESS" in last
    for v in mission.vehicles:
        row = re.search(rf"^\W*{v.name}\b(.*)$", last, re.M)
        assert row and re.search(r"\bno\b", row.group(1)), last  # disarmed
        assert "on ground" in row.group(1), row.group(1)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_json_lines_give_every_phase_then_the_result(tmp_path: Path) -> None:
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(DEMO), "--lockstep", "--json",
                        "--log", str(tmp_path / "f.mcap")], capture_output=True, text=True,
                       timeout=100, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    events = [json.loads(line) for line in r.stdout.splitlines()]  # nothing else on stdout
    states, result = events[:-1], events[-1]
    assert {e["event"] for e in states} == {"state"}
    shown: list[str] = []
    for e in states:
        if not shown or shown[-1] != e["phase"]:
            shown.append(e["phase"])
    assert shown == PHASES, shown
    assert [v["armed"] for v in states[-1]["vehicles"]] == [False] * 3
    assert result["event"] == "result" and result["success"] is True
    assert result["truth_collisions"] == [] and result["left_armed"] == []
    assert result["flight_log"] == str(tmp_path / "f.mcap")
    assert (tmp_path / "f.truth.mcap").exists()


@pytest.mark.slow
@pytest.mark.fixed_ports  # the demo as typed: the default ports
@pytest.mark.timeout(120)
def test_sigterm_in_a_terminal_lands_the_fleet_and_gives_the_cursor_back(tmp_path: Path) -> None:
    """In a real terminal (a pty) the live view hides the cursor; a SIGTERM mid-flight
    ends the flight safely and the terminal gets its cursor back before the summary."""
    import os
    import pty
    import select
    import signal
    import subprocess
    import sys
    import time

    leader, follower = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "offboard", "fly", str(DEMO), "--sitl",
                             "--speed", "2", "--log", str(tmp_path / "f.mcap")],
                            stdin=follower, stdout=follower, stderr=follower, cwd=tmp_path,
                            env={**os.environ, "TERM": "xterm-256color", "COLUMNS": "160"},
                            start_new_session=True)
    os.close(follower)
    out = b""
    deadline = time.monotonic() + 90
    sent = False
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([leader], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(leader, 65536)
                except OSError:  # the other side closed: the process ended
                    break
                if not chunk:
                    break
                out += chunk
            if not sent and b"phase mission" in out:
                proc.send_signal(signal.SIGTERM)
                sent = True
            if proc.poll() is not None and not ready:
                break
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(leader)
    text = out.decode(errors="replace")
    assert sent, text[-2000:]
    assert proc.returncode == 1, text[-2000:]
    assert "FAILED: stop requested" in text and "STILL ARMED" not in text, text[-2000:]
    hide, show = "\x1b[?25l", "\x1b[?25h"
    assert hide in text  # the live view ran in the terminal
    assert text.rfind(show) > text.rfind(hide), "the cursor was left hidden"
    assert text.rfind(show) < text.find("offboard: FAILED")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_json_reader_that_goes_away_ends_the_output_not_the_flight(tmp_path: Path) -> None:
    """``offboard fly --json | head -1``: the pipe breaks after one line; the flight goes
    on, lands everyone and succeeds."""
    import subprocess
    import sys

    from tests.integration.truthlog import read_truth

    proc = subprocess.Popen([sys.executable, "-m", "offboard", "fly", str(DEMO), "--lockstep",
                             "--json", "--log", str(tmp_path / "f.mcap")], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()
    proc.stdout.close()  # the reader goes away
    err = proc.stderr.read().decode()
    proc.stderr.close()
    assert proc.wait(timeout=100) == 0, err
    assert first.startswith(b'{"event":"state"')
    assert "Traceback" not in err
    truth = read_truth(tmp_path / "f.truth.mcap")
    assert truth.landed_and_disarmed() and truth.collisions == []
