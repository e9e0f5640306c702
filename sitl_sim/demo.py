"""Example client: start ``sitl-sim`` with three vehicles and fly them with plain pymavlink.

    python -m sitl_sim.demo [--vehicles 3] [--speed 2]

Each vehicle is armed, takes off to MIS_TAKEOFF_ALT, enters OFFBOARD after a
pre-stream of setpoints, flies a 4 m square at 1 m/s with NED velocity setpoints,
lands and auto-disarms, as one would fly PX4 SITL. Exit code 0 when every vehicle
is back on the ground and disarmed.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

MAV = mavutil.mavlink
LOITER = (4 << 16) | (3 << 24)
OFFBOARD = 6 << 16
VEL_ONLY = 0x9C7  # velocity + yaw, as MAVSDK's set_velocity_ned


@dataclass
class Report:
    vehicle: int
    ok: bool = False
    steps: list[str] = field(default_factory=list)
    max_alt_m: float = 0.0
    error: str = ""


class Pilot:
    """Flies one vehicle through the PX4 offboard sequence over its own UDP port."""

    def __init__(self, vehicle: int, port: int, speed: float) -> None:
        self.vehicle = vehicle
        self.sysid = vehicle + 1
        self.speed = speed
        self.report = Report(vehicle)
        self.conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
            dialect="ardupilotmega")

    def _log(self, text: str) -> None:
        self.report.steps.append(text)
        print(f"  uav{self.sysid}: {text}", flush=True)

    def _wait(self, kind: str, pred: Any, timeout_vehicle_s: float) -> Any:
        deadline = time.monotonic() + timeout_vehicle_s / self.speed + 2.0
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=kind, blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == self.sysid and pred(m):
                return m
        raise TimeoutError(f"timed out waiting for {kind}")

    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(5):
            self.conn.mav.command_long_send(self.sysid, 1, command, 0, *p)
            try:
                ack = self._wait("COMMAND_ACK", lambda m: m.command == command, 0.5 * self.speed)
            except TimeoutError:
                continue
            if ack.result == MAV.MAV_RESULT_ACCEPTED:
                return
            raise RuntimeError(f"command {command} refused with result {ack.result}")
        raise TimeoutError(f"no COMMAND_ACK for command {command}")

    def _stream(self, vel_ned: tuple[float, float, float], seconds: float) -> None:
        """Velocity setpoints at 20 Hz of vehicle time for ``seconds`` of vehicle time."""
        for _ in range(int(round(seconds * 20))):
            self.conn.mav.set_position_target_local_ned_send(
                0, self.sysid, 1, MAV.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, *vel_ned,
                0, 0, 0, 0.0, 0.0)
            t_end = time.monotonic() + 0.05 / self.speed
            while time.monotonic() < t_end:
                m = self.conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True,
                                         timeout=max(t_end - time.monotonic(), 0.001))
                if m is not None:
                    self.report.max_alt_m = max(self.report.max_alt_m, m.relative_alt / 1000)

    def fly(self) -> None:
        try:
            self._wait("HEARTBEAT", lambda m: True, 10)
            self._log("connected")
            self._command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            self._log("armed")
            self._command(MAV.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
            self._wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, 30)
            alt = self._wait("GLOBAL_POSITION_INT", lambda m: True, 2).relative_alt / 1000
            self._log(f"took off to {alt:.2f} m")
            self._stream((0.0, 0.0, 0.0), 1.0)  # pre-stream: PX4 refuses OFFBOARD without it
            self._command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
            self._log("offboard")
            for leg in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0)):
                self._stream(leg, 4.0)
            self._stream((0.0, 0.0, 0.0), 1.0)
            self._log("flew a 4 m square")
            self._command(MAV.MAV_CMD_NAV_LAND, *([math.nan] * 7))
            self._log("landing")
            self._wait("HEARTBEAT", lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, 30)
            self._log("landed and disarmed")
            self.report.ok = True
        except Exception as exc:  # reported in the summary; the process exits non-zero
            self.report.error = str(exc)
            self._log(f"FAILED: {exc}")
        finally:
            self.conn.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl_sim.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=3)
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument("--base-port", type=int, default=14580)
    ap.add_argument("--client-base-port", type=int, default=14540)
    args = ap.parse_args(argv)
    cmd = [sys.executable, "-m", "sitl_sim", "--vehicles", str(args.vehicles), "--speed",
           str(args.speed), "--base-port", str(args.base_port), "--client-base-port",
           str(args.client_base_port)]
    print("starting:", " ".join(cmd[2:]), flush=True)
    sim = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert sim.stdout is not None
        line = sim.stdout.readline()
        if "sitl-sim ready" not in line:
            print("sitl-sim did not start", file=sys.stderr)
            return 1
        print(line.strip(), flush=True)
        pilots = [Pilot(i, args.client_base_port + i, args.speed) for i in range(args.vehicles)]
        threads = [threading.Thread(target=p.fly) for p in pilots]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sim.terminate()
        sim.wait(timeout=10)
        if sim.stdout is not None:
            sim.stdout.close()
    ok = all(p.report.ok for p in pilots)
    print("\nsummary:")
    for p in pilots:
        r = p.report
        status = "ok" if r.ok else f"FAILED ({r.error})"
        print(f"  uav{r.vehicle + 1}: {status}, max altitude {r.max_alt_m:.2f} m")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
