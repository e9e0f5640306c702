"""Benchmark of the service against each autopilot: time to control, setpoint-to-motion.

For each autopilot (the bundled ``sitl-sim`` over UDP, ArduPilot Copter SITL, PX4 SITL
with SIH; the real ones from ``$OFFBOARD_PEERS_DIR``, as the conformance tests start
them, fresh) it flies a one-vehicle mission (take off to 3 m, 12 m north at 2 m/s, land)
with ``offboard fly`` and reads the flight log's raw frames with plain pymavlink:

* **time to control**: from the vehicle's first HEARTBEAT to the ACK of the command that
  gives the service velocity control (OFFBOARD on PX4, GUIDED on ArduPilot, the one
  after takeoff), in vehicle time (the vehicle's ``time_boot_ms`` around each frame). It
  includes the autopilot's own boot (ArduPilot's EKF needs about 30 s before it arms);
* **setpoint-to-motion latency**: from the first setpoint of the mission phase that
  asks for more than 0.5 m/s (its ``time_boot_ms``, the service's latest vehicle time)
  to the first LOCAL_POSITION_NED whose velocity moved 0.2 m/s towards it, in vehicle
  time; the median over ``--repeats`` flights.

ArduPilot runs at ``--speedup 5`` (the service with ``--speed 5``), PX4 SIH and the
bundled simulator at real time.

    python tools/bench_autopilots.py                 # about 2 minutes
    python tools/bench_autopilots.py --only ardupilot --repeats 3
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchlib import machine_line, service_env  # noqa: E402

from tests.conformance.peers import (  # noqa: E402
    ardupilot_fleet,
    ardupilot_missing,
    mission_toml,
    px4_fleet,
    px4_missing,
)
from tests.conformance.rawlog import raw_frames  # noqa: E402

SPAWN = [(0.0, 0.0, 0.0)]


def _tb_near(rx: list[tuple[int, Any]], t_ns: int) -> float:
    """The vehicle time (s) of the last rx frame with a time_boot_ms at or before t_ns."""
    best = math.nan
    for t, m in rx:
        if t > t_ns:
            break
        tb = getattr(m, "time_boot_ms", None)
        if isinstance(tb, int):
            best = tb * 1e-3
    return best


def measure(log: Path, control_mode: int, autopilot_id: int) -> tuple[float, float]:
    frames = raw_frames(log)
    rx, tx = frames["/mavlink/uav1/rx"], frames["/mavlink/uav1/tx"]
    hb = next(t for t, m in rx if m.get_type() == "HEARTBEAT" and m.autopilot == autopilot_id)
    # the set-mode to the control mode sent after the takeoff, and its ACK
    takeoff_t = next(t for t, m in tx if m.get_type() == "COMMAND_LONG" and m.command == 22)
    ack_t = next(t for t, m in rx if m.get_type() == "COMMAND_ACK" and m.command == 176
                 and m.result == 0 and t > takeoff_t
                 and any(tt < t and c.get_type() == "COMMAND_LONG" and c.command == 176
                         and int(c.param2) == control_mode and tt > takeoff_t for tt, c in tx))
    first_tb = next((m.time_boot_ms * 1e-3 for t, m in rx if t >= hb
                     and isinstance(getattr(m, "time_boot_ms", None), int)), math.nan)
    to_control = _tb_near(rx, ack_t) - first_tb
    # setpoint-to-motion
    sps = [(t, m) for t, m in tx if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
           and t > ack_t]
    sp_t, sp = next((t, m) for t, m in sps if math.hypot(m.vx, m.vy) > 0.5)
    want = (sp.vx, sp.vy)
    unit = (want[0] / math.hypot(*want), want[1] / math.hypot(*want))
    lpn = [(t, m) for t, m in rx if m.get_type() == "LOCAL_POSITION_NED"]
    v0 = next(m for t, m in reversed(lpn) if t <= sp_t)
    base = v0.vx * unit[0] + v0.vy * unit[1]
    moved = next(m for t, m in lpn if t > sp_t and m.time_boot_ms >= sp.time_boot_ms
                 and m.vx * unit[0] + m.vy * unit[1] - base >= 0.2)
    return to_control, (moved.time_boot_ms - sp.time_boot_ms) * 1e-3


def fly(tmp: Path, name: str) -> tuple[float, float]:
    mpath = tmp / "mission.toml"
    log = tmp / "flight.mcap"
    env = service_env()
    if name == "bundled":
        mpath.write_text(mission_toml("bench_bundled", SPAWN, "px4", ["udpin:127.0.0.1:34540"])
                         .replace("[mission]\n", "[mission]\nclient_base_port = 34540\n", 1))
        cmd = [sys.executable, "-m", "offboard", "fly", str(mpath), "--sitl", "--no-live",
               "--log", str(log)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO, env=env)
        ok = r.returncode == 0
        result = measure(log, 6, 12) if ok else None
    elif name == "ardupilot":
        mpath.write_text(mission_toml("bench_ap", SPAWN, "ardupilot", ["udpin:127.0.0.1:34640"]))
        with ardupilot_fleet(tmp, SPAWN, 34640, 5.0, first_instance=6):
            cmd = [sys.executable, "-m", "offboard", "fly", str(mpath), "--speed", "5",
                   "--no-live", "--log", str(log)]
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO,
                               env=env)
        ok = r.returncode == 0
        result = measure(log, 4, 3) if ok else None
    else:
        mpath.write_text(mission_toml("bench_px4", SPAWN, "px4", ["udpin:127.0.0.1:14549"])
                         .replace('[[vehicles]]\n', '[[vehicles]]\nsysid = 10\n', 1))
        with px4_fleet(tmp / "cache", tmp, SPAWN, 9):
            cmd = [sys.executable, "-m", "offboard", "fly", str(mpath), "--no-live",
                   "--log", str(log)]
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO,
                               env=env)
        ok = r.returncode == 0
        result = measure(log, 6, 12) if ok else None
    if result is None:
        raise SystemExit(f"bench_autopilots: {name}: the flight failed:\n{r.stdout}{r.stderr}")
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", choices=("bundled", "ardupilot", "px4"), action="append")
    p.add_argument("--repeats", type=int, default=1)
    args = p.parse_args(argv)
    names = args.only or ["bundled", "ardupilot", "px4"]
    print(machine_line(("pymavlink",)))
    print("| autopilot | time to control (vehicle s) | setpoint-to-motion (vehicle ms) | flights |")
    print("|---|---:|---:|---:|")
    for name in names:
        why = (ardupilot_missing() if name == "ardupilot"
               else px4_missing(Path(tempfile.gettempdir()) / "bench_px4_cache")
               if name == "px4" else None)
        if why is not None:
            print(f"| {name} | skipped: {why} | | |")
            continue
        runs = []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory(prefix=f"bench_{name}_") as d:
                runs.append(fly(Path(d), name))
        tc = statistics.median(r[0] for r in runs)
        lat = statistics.median(r[1] for r in runs)
        print(f"| {name} | {tc:.1f} | {lat * 1e3:.0f} | {len(runs)} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
