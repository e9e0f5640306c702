"""MAVProxy, run headless on the simulator's GCS port, sees what it sees of a real PX4.

What real PX4 v1.16 SITL does with MAVProxy 1.8.75 (observed side by side): every
vehicle is detected; the parameter download over FTP (``@PARAM/param.pck``) is answered
at once with NAK FileNotFound, so MAVProxy falls back to PARAM_REQUEST_LIST without a
timeout or a warning; and
``takeoff 4`` (param7 = 4, read as AMSL) is accepted, answered "Already higher than
takeoff altitude", and the vehicle stays on the ground until the preflight auto-disarm.

One difference, on purpose: PX4 leaves SYS_STATUS's geofence health bit clear, which
MAVProxy's fence module (it starts out "healthy") announces as "fence breach" at
connect. The simulator has no fence and sets that health bit alone, as ArduPilot does
for a fence it does not enforce, so MAVProxy reports no fence breach.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl_sim.params import PARAM_DEFAULTS
from tests.integration.sitl import sitl
from tests.integration.truthlog import read_truth
from tests.ports import next_ports


class MavProxy:
    """mavproxy.py with its console on pipes: commands in, lines out, with times."""

    def __init__(self, master: str, state_dir: Path) -> None:
        exe = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
        self.t0 = time.monotonic()
        self.lines: list[tuple[float, str]] = []
        self.proc = subprocess.Popen(
            [sys.executable, exe, f"--master={master}", f"--state-basedir={state_dir}",
             "--source-system=255"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1, cwd=state_dir)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append((time.monotonic() - self.t0, line.rstrip()))

    def send(self, command: str) -> float:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return time.monotonic() - self.t0

    def wait_for(self, text: str, timeout_s: float) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, line in list(self.lines):
                if text in line:
                    return t
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed {text!r}:\n" + self.text())

    def text(self) -> str:
        return "\n".join(line for _t, line in self.lines)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_mavproxy_sees_two_vehicles_gets_parameters_at_once_and_takeoff_4_as_px4(
        tmp_path: Path) -> None:
    pytest.importorskip("MAVProxy")
    truth_path = tmp_path / "truth.mcap"
    with sitl("--truth-log", str(truth_path), base_port=next_ports().sitl_base, vehicles=2,
              tmp_path=tmp_path) as sim:
        mp = MavProxy(f"udpin:127.0.0.1:{sim.gcs_port}", tmp_path)
        try:
            mp.wait_for("Detected vehicle 1:1", 20)
            mp.wait_for("Detected vehicle 2:1", 10)
            mp.wait_for(f"Received {len(PARAM_DEFAULTS)} parameters", 15)
            # the bounds are wall time, with room for a loaded machine: the auto-disarm
            # comes 10 s of vehicle time after arming (COM_DISARM_PRFLT)
            mp.wait_for("Mode LOITER", 15)
            time.sleep(1.0)
            mp.send("arm throttle")
            mp.wait_for("ARMED", 15)
            mp.send("takeoff 4")
            mp.wait_for("NAV_TAKEOFF: ACCEPTED", 15)
            mp.wait_for("Already higher than takeoff altitude", 15)
            mp.wait_for("Disarmed by auto preflight disarming", 40)
            time.sleep(0.5)
        finally:
            mp.stop()
    out = mp.text()
    assert "ftp" not in out.lower() and "timeout" not in out.lower(), out
    # MAVProxy's own telemetry log: its FTP parameter download was answered (NAK
    # FileNotFound) and it fell back to PARAM_REQUEST_LIST without asking again, as a
    # timeout would have made it do
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"), dialect="ardupilotmega")
    seen: list[tuple[str, int]] = []
    while (m := tlog.recv_match(type=["FILE_TRANSFER_PROTOCOL", "PARAM_REQUEST_LIST"])):
        if m.get_type() == "PARAM_REQUEST_LIST":
            seen.append(("list", 0))
        else:
            p = bytes(m.payload)
            seen.append(("ftp", p[3] if m.get_srcSystem() != 255 else -p[3]))
    tlog.close()
    opens = [k for k, (kind, op) in enumerate(seen) if kind == "ftp" and op == -4]
    assert len(opens) == 1, seen  # one OpenFileRO, never repeated
    assert ("ftp", 129) in seen[opens[0]:], seen  # answered with a NAK
    assert ("list", 0) in seen[opens[0]:], seen  # then the parameter protocol
    assert "fence breach" not in out and "fence" not in out.lower(), out
    # the truth: vehicle 1 armed, never left the ground, and disarmed; vehicle 2 untouched
    truth = read_truth(truth_path)
    assert truth.armed[:, 0].any() and not truth.armed[-1, 0] and not truth.armed[:, 1].any()
    assert truth.on_ground[:, 0].all() and float(truth.pos_ned_m[:, 0, 2].min()) > -0.3
