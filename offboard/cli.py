"""``offboard``: the formation planner service.

    offboard fly MISSION.toml [--sitl] [--speed S] [--log PATH] [--no-live]

Exit codes: 0 the mission succeeded; 1 it failed or was stopped (the reason is
printed, every vehicle was landed and disarmed); 2 the mission file is malformed
(no vehicle was touched).
"""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType

from offboard import __version__
from offboard.mission import Mission, MissionError, load_mission

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="offboard", description="Offboard formation planner.")
    p.add_argument("--version", action="version", version=f"offboard {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    fly = sub.add_parser("fly", help="fly a mission")
    fly.add_argument("mission", type=Path, help="mission file (TOML)")
    fly.add_argument("--sitl", action="store_true",
                     help="start the bundled simulator on the same mission and stop it after")
    fly.add_argument("--speed", type=float, default=1.0,
                     help="simulation speed (with --sitl; or the speed of an external sim)")
    fly.add_argument("--log", type=Path, default=None,
                     help="flight log path (default: the mission's log_path)")
    fly.add_argument("--no-live", action="store_true", help="no live terminal view")
    return p


def sitl_ports(mission: Mission) -> tuple[int, int, int]:
    """(vehicle bind base, GCS port, GCS bind port) for the bundled simulator.

    Up to 10 vehicles this is PX4 SITL's layout about ``client_base_port`` (14580+i,
    14550, 18570). Larger fleets would overlap it, so the simulator's ports move past
    the links' range.
    """
    c, n = mission.client_base_port, len(mission.vehicles)
    if n <= 10:
        return c + 40, c + 10, c + 4030
    return c + n + 100, c + n + 50, c + 2 * n + 200


def _sitl_problem(mission: Mission) -> str | None:
    """Why ``--sitl`` cannot fly this mission (its connections must be the defaults)."""
    c = mission.client_base_port
    for v in mission.vehicles:
        want = f"udpin:127.0.0.1:{c + v.index}"
        if v.connection != want:
            return (f"{mission.source}: vehicles[{v.index}].connection: with --sitl it must be "
                    f"{want!r} (the simulator sends vehicle i to client_base_port + i)")
    if max(sitl_ports(mission)) + len(mission.vehicles) > 65535:
        return f"{mission.source}: mission.client_base_port: too high for {len(mission.vehicles)} vehicles"
    return None


def _start_sitl(mission: Mission, speed: float, truth_log: Path) -> subprocess.Popen[str]:
    base = mission.client_base_port
    bind, gcs, gcs_bind = sitl_ports(mission)
    cmd = [sys.executable, "-m", "sitl_sim", "--mission", mission.source, "--speed", str(speed),
           "--client-base-port", str(base), "--base-port", str(bind),
           "--gcs-port", str(gcs), "--gcs-bind-port", str(gcs_bind),
           "--truth-log", str(truth_log)]
    # its own session: a Ctrl-C in the terminal reaches only this service, which then
    # lands the fleet before it stops the simulator
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=None, text=True,
                            start_new_session=True)
    assert proc.stdout is not None
    deadline = time.monotonic() + 60.0
    line = proc.stdout.readline()
    while "sitl-sim ready" not in line:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"the simulator did not start ({line.strip() or 'no output'})")
        line = proc.stdout.readline()
    return proc


def _fmt(x: float, unit: str = " m") -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.2f}{unit}"


def fly(args: argparse.Namespace) -> int:
    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        print(f"offboard: error: {exc}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.speed) and args.speed > 0):
        print(f"offboard: error: --speed: must be > 0, got {args.speed}", file=sys.stderr)
        return 2
    if args.sitl and (problem := _sitl_problem(mission)) is not None:
        print(f"offboard: error: {problem}", file=sys.stderr)
        return 2

    from offboard.fleet import Fleet
    from offboard.planning import make_planner
    from offboard.service import build_links, open_recorder, stop_sitl, tune_for_latency

    log_path = args.log or Path(mission.log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    truth_path = log_path.with_name(log_path.stem + ".truth.mcap")
    recorder = open_recorder(mission, log_path)
    links = build_links(mission, recorder)
    tune_for_latency()
    planner = make_planner(mission)
    live = None
    on_update = None
    if not args.no_live and sys.stdout.isatty():
        from offboard.report.live import LiveView

        live = LiveView(mission)
        on_update = live.update
    fleet = Fleet(mission, links, planner, recorder=recorder, speed=args.speed,
                  on_update=on_update)

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        fleet.request_stop()

    old_int = signal.signal(signal.SIGINT, _on_signal)
    old_term = signal.signal(signal.SIGTERM, _on_signal)
    sim = None
    try:
        if args.sitl:
            sim = _start_sitl(mission, args.speed, truth_path)
        if live is not None:
            live.start()
        result = fleet.run()
    except RuntimeError as exc:
        print(f"offboard: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if live is not None:
            live.stop()
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
        if sim is not None:
            stop_sitl(sim)
        try:
            recorder.close()
        except RuntimeError as exc:
            print(f"offboard: error: {exc}; the flight log may be incomplete", file=sys.stderr)

    ticks = sorted(result.tick_compute_s)
    p99 = ticks[min(len(ticks) - 1, int(0.99 * len(ticks)))] * 1e3 if ticks else math.nan
    print(f"offboard: {'SUCCESS' if result.success else 'FAILED'}: {result.reason}")
    print(f"  mission time            {_fmt(result.mission_time_s, ' s')}")
    print(f"  min separation          {_fmt(result.min_separation_m)}")
    print(f"  min obstacle clearance  {_fmt(result.min_obstacle_clearance_m)}")
    print(f"  worst formation error   {_fmt(result.worst_formation_error_after_settling_m)}"
          f" (after settling, from t = {_fmt(result.settled_from_s, ' s')})")
    print(f"  planner tick p99        {_fmt(p99, ' ms')}")
    if result.lost_vehicles:
        print(f"  lost links              {', '.join(result.lost_vehicles)}")
    if result.left_armed:
        print(f"  STILL ARMED             {', '.join(result.left_armed)}")
    print(f"  flight log              {log_path}")
    if args.sitl:
        print(f"  truth log               {truth_path}")
    return 0 if result.success else 1


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "fly":
        return fly(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
