"""Start the real autopilots of ``../shared/peers`` for conformance tests, from a fresh state.

ArduPilot Copter SITL: one ``arducopter`` process per vehicle, each in its own scratch
directory (a fresh eeprom: stock parameters, ``copter.parm`` alone), sending MAVLink to
the service over UDP. Set ``OFFBOARD_PEERS_DIR`` to use autopilots elsewhere.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from offboard.common.geodesy import ned_to_geodetic

REPO_ROOT = Path(__file__).resolve().parents[2]
PEERS = Path(os.environ.get("OFFBOARD_PEERS_DIR", REPO_ROOT.parent / "shared" / "peers"))
ARDUCOPTER = PEERS / "ardupilot" / "arducopter"
COPTER_PARM = PEERS / "ardupilot" / "copter.parm"
ORIGIN = (47.397742, 8.545594, 488.0)


def ardupilot_missing() -> str | None:
    """Why ArduPilot SITL cannot run here, or None."""
    if not ARDUCOPTER.exists():
        return f"ArduPilot SITL not found at {ARDUCOPTER} (set OFFBOARD_PEERS_DIR)"
    if not os.access(ARDUCOPTER, os.X_OK):
        return f"{ARDUCOPTER} is not executable"
    try:
        r = subprocess.run([str(ARDUCOPTER), "--help"], capture_output=True, timeout=10)
    except OSError as exc:
        return f"{ARDUCOPTER} cannot run here: {exc}"
    if b"speedup" not in r.stdout + r.stderr:
        return f"{ARDUCOPTER} --help does not look like ArduPilot SITL"
    return None


@dataclass
class ArduPilot:
    instance: int
    sysid: int
    port: int  # it sends to 127.0.0.1:port (the service listens: udpin)
    proc: subprocess.Popen[bytes]
    workdir: Path

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)  # a stopped process cannot take SIGTERM
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)


def start_ardupilot(workdir: Path, instance: int, sysid: int, port: int,
                    spawn_ned_m: tuple[float, float, float], speedup: float,
                    params: dict[str, float] | None = None) -> ArduPilot:
    """One Copter SITL from a fresh eeprom, homed at ``spawn_ned_m`` from :data:`ORIGIN`,
    with ``params`` (if any) added after ``copter.parm``."""
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "eeprom.bin").unlink(missing_ok=True)
    defaults = str(COPTER_PARM)
    if params:
        extra = workdir / "extra.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
        defaults += f",{extra}"
    lat, lon, alt = ned_to_geodetic(*ORIGIN, *spawn_ned_m)
    cmd = [str(ARDUCOPTER), "--model", "+", "--speedup", f"{speedup:g}", "--defaults", defaults,
           "-I", str(instance), "--sysid", str(sysid), "--home", f"{lat:.8f},{lon:.8f},{alt:.3f},0",
           "--serial0", f"udpclient:127.0.0.1:{port}"]
    log = open(workdir / "arducopter.log", "wb")
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    return ArduPilot(instance, sysid, port, proc, workdir)


@contextmanager
def ardupilot_fleet(tmp: Path, spawns: list[tuple[float, float, float]], base_port: int,
                    speedup: float, first_instance: int = 0,
                    params: dict[int, dict[str, float]] | None = None) -> Iterator[list[ArduPilot]]:
    """One ArduPilot per spawn, vehicle i: instance ``first_instance + i``, system id i + 1,
    sending to ``base_port + i``; all stopped on exit."""
    aps: list[ArduPilot] = []
    try:
        for i, spawn in enumerate(spawns):
            aps.append(start_ardupilot(tmp / f"ap{i}", first_instance + i, i + 1, base_port + i,
                                       spawn, speedup, (params or {}).get(i)))
        yield aps
    finally:
        for ap in aps:
            ap.stop()


def mission_toml(name: str, spawns: list[tuple[float, float, float]], autopilot: str,
                 connections: list[str], goal_n_m: float = 12.0, extra: str = "") -> str:
    """A small formation mission: a line of vehicles to a goal ``goal_n_m`` north."""
    vehicles = "".join(
        f'[[vehicles]]\nname = "uav{i + 1}"\nspawn_ned_m = [{s[0]}, {s[1]}, {s[2]}]\n'
        f'autopilot = "{autopilot}"\nconnection = "{c}"\n'
        for i, (s, c) in enumerate(zip(spawns, connections)))
    return f"""
[mission]
name = "{name}"
origin = {{ lat_deg = {ORIGIN[0]}, lon_deg = {ORIGIN[1]}, alt_m = {ORIGIN[2]} }}
takeoff_alt_m = 3.0
time_limit_s = 60.0
log_path = "flight.mcap"
{extra}
{vehicles}
[formation]
shape = "line"
size_m = 4.0

[goal]
point_ned_m = [{goal_n_m}, 0.0, -3.0]
radius_m = 1.0
hold_s = 1.0

[planner]
kind = "nsb"
rate_hz = 20

[safety]
v_max_m_s = 2.0
d_safe_obstacle_m = 3.0
d_safe_vehicle_m = 2.0
min_separation_m = 1.0
min_obstacle_clearance_m = 0.5
max_formation_error_m = 2.0
settle_s = 5.0
"""
