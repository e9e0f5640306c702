"""Start the real autopilots of ``../shared/peers`` for conformance tests, from a fresh state.

ArduPilot Copter SITL: one ``arducopter`` process per vehicle, each in its own scratch
directory (a fresh eeprom: stock parameters, ``copter.parm`` alone), sending MAVLink to
the service over UDP. Set ``OFFBOARD_PEERS_DIR`` to use autopilots elsewhere.
"""

from __future__ import annotations

import os
import shutil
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


PX4_DIR = PEERS / "px4"
PEER_CACHE = REPO_ROOT / ".pytest_cache" / "peers"  # px4_tree's runnable copy of PX4's bin


def px4_tree(cache: Path) -> Path:
    """A runnable copy of PX4's ``bin``: the ``px4-<module>`` entries must be links to
    ``px4`` (the shell startup script runs them), and a copy of the tree can hold files
    whose link-ness was lost (each then holds the text ``px4``). Returns the ``bin``."""
    out = cache / "px4-bin"
    if (out / "px4").exists():
        return out
    tmp = cache / "px4-bin.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for entry in (PX4_DIR / "bin").iterdir():
        if entry.name == "px4":
            shutil.copy2(entry, tmp / "px4")
        elif entry.is_symlink() or entry.read_bytes().strip() == b"px4":
            (tmp / entry.name).symlink_to("px4")
        else:
            shutil.copy2(entry, tmp / entry.name)
    tmp.rename(out)
    return out


def px4_missing(cache: Path) -> str | None:
    """Why PX4 SITL cannot run here, or None."""
    if not (PX4_DIR / "bin" / "px4").exists():
        return f"PX4 SITL not found at {PX4_DIR} (set OFFBOARD_PEERS_DIR)"
    try:
        binary = px4_tree(cache) / "px4"
        r = subprocess.run([str(binary), "-h"], capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"PX4 SITL cannot run here: {exc}"
    if b"px4" not in (r.stdout + r.stderr).lower():
        return "PX4 SITL binary does not answer -h"
    return None


@dataclass
class Px4:
    instance: int
    proc: subprocess.Popen[bytes]
    workdir: Path

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def port(self) -> int:  # it sends to 127.0.0.1:port
        return 14540 + self.instance

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)


def start_px4(cache: Path, workdir: Path, instance: int,
              spawn_ned_m: tuple[float, float, float]) -> Px4:
    """PX4 SITL with SIH (airframe 10040) as instance N from fresh parameters, homed at
    ``spawn_ned_m`` from :data:`ORIGIN`: system id N + 1, sending to 14540 + N."""
    shutil.rmtree(workdir, ignore_errors=True)
    workdir.mkdir(parents=True)
    lat, lon, alt = ned_to_geodetic(*ORIGIN, *spawn_ned_m)
    env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim",
               PX4_SIM_MODEL="sihsim_quadx", HEADLESS="1", PX4_HOME_LAT=f"{lat:.8f}",
               PX4_HOME_LON=f"{lon:.8f}", PX4_HOME_ALT=f"{alt:.3f}")
    log = open(workdir / "px4.log", "wb")
    proc = subprocess.Popen([str(px4_tree(cache) / "px4"), "-d", "-i", str(instance), "-w",
                             str(workdir / "run"), str(PX4_DIR / "etc")], env=env, stdout=log,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    log.close()
    return Px4(instance, proc, workdir)


@contextmanager
def px4_fleet(cache: Path, tmp: Path, spawns: list[tuple[float, float, float]],
              first_instance: int) -> Iterator[list[Px4]]:
    """One PX4 SIH per spawn, vehicle i as instance ``first_instance + i``; all stopped."""
    pxs: list[Px4] = []
    try:
        for i, spawn in enumerate(spawns):
            pxs.append(start_px4(cache, tmp / f"px4-{i}", first_instance + i, spawn))
        yield pxs
    finally:
        for p in pxs:
            p.stop()


def ardupilot_missing() -> str | None:
    """Why ArduPilot SITL cannot run here, or None."""
    if not ARDUCOPTER.exists():
        return f"ArduPilot SITL not found at {ARDUCOPTER} (set OFFBOARD_PEERS_DIR)"
    if not os.access(ARDUCOPTER, os.X_OK):
        return f"{ARDUCOPTER} is not executable"
    try:
        r = subprocess.run([str(ARDUCOPTER), "--help"], capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{ARDUCOPTER} cannot run here: {exc}"
    if b"speedup" not in r.stdout + r.stderr:
        return f"{ARDUCOPTER} --help does not look like ArduPilot SITL"
    return None


@dataclass
class ArduPilot:
    instance: int
    sysid: int
    port: int | None  # it sends to 127.0.0.1:port (udpin); None: a TCP server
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


def start_ardupilot(workdir: Path, instance: int, sysid: int, port: int | None,
                    spawn_ned_m: tuple[float, float, float], speedup: float,
                    params: dict[str, float] | None = None) -> ArduPilot:
    """One Copter SITL from a fresh eeprom, homed at ``spawn_ned_m`` from :data:`ORIGIN`,
    with ``params`` (if any) added after ``copter.parm``. It sends MAVLink over UDP to
    ``port``, or (``port`` None) serves it on TCP 5760 + 10 * instance, ArduPilot's own
    default, and waits there for a client before it boots."""
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "eeprom.bin").unlink(missing_ok=True)
    defaults = str(COPTER_PARM)
    if params:
        extra = workdir / "extra.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
        defaults += f",{extra}"
    lat, lon, alt = ned_to_geodetic(*ORIGIN, *spawn_ned_m)
    cmd = [str(ARDUCOPTER), "--model", "+", "--speedup", f"{speedup:g}", "--defaults", defaults,
           "-I", str(instance), "--sysid", str(sysid), "--home", f"{lat:.8f},{lon:.8f},{alt:.3f},0"]
    if port is not None:
        cmd += ["--serial0", f"udpclient:127.0.0.1:{port}"]
    log = open(workdir / "arducopter.log", "wb")
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    return ArduPilot(instance, sysid, port, proc, workdir)


@contextmanager
def ardupilot_fleet(tmp: Path, spawns: list[tuple[float, float, float]], base_port: int | None,
                    speedup: float, first_instance: int = 0,
                    params: dict[int, dict[str, float]] | None = None) -> Iterator[list[ArduPilot]]:
    """One ArduPilot per spawn, vehicle i: instance ``first_instance + i``, system id i + 1,
    sending to ``base_port + i`` (None: TCP servers); all stopped on exit."""
    aps: list[ArduPilot] = []
    try:
        for i, spawn in enumerate(spawns):
            aps.append(start_ardupilot(tmp / f"ap{i}", first_instance + i, i + 1,
                                       None if base_port is None else base_port + i,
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

# a GPS-grade goal: the autopilots' estimates (GPS, with the noise their simulators give
# it) wander by up to a metre between the goal and the touchdown
[goal]
point_ned_m = [{goal_n_m}, 0.0, -3.0]
radius_m = 2.0
hold_s = 3.0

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
