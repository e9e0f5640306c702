"""``sitl-sim``: N PX4-like quadrotors in one process, each with a MAVLink endpoint on UDP."""

from __future__ import annotations

import argparse
import math
import signal
import sys
from dataclasses import replace
from pathlib import Path
from types import FrameType

from offboard.common.config import ConfigError
from sitl_sim.core import Simulation
from sitl_sim.endpoint import MavlinkEndpoint, PortConfig, run
from sitl_sim.scenario import default_scenario, load_scenario
from sitl_sim.truth import TruthRecorder

__all__ = ["main", "build_parser"]


def _speed(text: str) -> float | None:
    if text == "max":
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'max', got {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl-sim",
        description="Simulate N quadrotors that MAVLink clients fly like PX4 SITL. Vehicle i "
        "(from 0) is system i+1; it binds BASE_PORT+i and sends to CLIENT_BASE_PORT+i.",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--vehicles", type=int, default=None, metavar="N",
                     help="number of vehicles on a line 3 m apart (default 1)")
    src.add_argument("--mission", type=Path, default=None, metavar="FILE.toml",
                     help="mission file: spawn points, obstacles, sensor, airframe")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="S",
                   help="vehicle time per wall time, or 'max' (default 1)")
    p.add_argument("--airframe", default=None,
                   help="airframe name or file (default: the mission's, else seed002_1p4kg)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind and send to")
    p.add_argument("--base-port", type=int, default=14580)
    p.add_argument("--client-base-port", type=int, default=14540)
    p.add_argument("--gcs-port", type=int, default=14550,
                   help="GCS port that receives every vehicle (0 disables)")
    p.add_argument("--gcs-bind-port", type=int, default=18570)
    p.add_argument("--loss", type=float, default=None,
                   help="packet loss probability on every vehicle link (overrides the mission)")
    p.add_argument("--latency-ms", type=float, default=None,
                   help="one-way latency on every vehicle link, vehicle time")
    p.add_argument("--truth-log", type=Path, default=None, metavar="PATH.mcap",
                   help="write ground truth (vehicles, obstacles, collisions) to an MCAP file")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds of vehicle time")
    p.add_argument("--seed", type=int, default=0, help="seed of the link-fault generator")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.mission is not None:
            scenario = load_scenario(args.mission)
            mission_text = args.mission.read_text()
        else:
            n = 1 if args.vehicles is None else args.vehicles
            scenario = default_scenario(n)
            mission_text = None
        if args.airframe is not None:
            from offboard.common.airframe import load_airframe

            scenario = replace(scenario, airframe=load_airframe(args.airframe))
        if args.loss is not None or args.latency_ms is not None:
            for name, value, hi in (("--loss", args.loss, 1.0), ("--latency-ms", args.latency_ms, 1e4)):
                if value is not None and not (0.0 <= value <= hi):
                    raise ConfigError(name, name.lstrip("-"), f"must be in [0, {hi}], got {value}")
            scenario = replace(scenario, vehicles=tuple(
                replace(v, link=replace(
                    v.link, loss=v.link.loss if args.loss is None else args.loss,
                    latency_ms=v.link.latency_ms if args.latency_ms is None else args.latency_ms))
                for v in scenario.vehicles))
    except ConfigError as exc:
        print(f"sitl-sim: error: {exc}", file=sys.stderr)
        return 2

    sim = Simulation(scenario)
    ports = PortConfig(host=args.host, base_port=args.base_port,
                       client_base_port=args.client_base_port,
                       gcs_port=args.gcs_port or None, gcs_bind_port=args.gcs_bind_port)
    endpoint = MavlinkEndpoint(sim, ports, seed=args.seed)
    try:
        endpoint.open()
    except OSError as exc:
        print(f"sitl-sim: error: {exc}", file=sys.stderr)
        return 1

    stop = {"flag": False}

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)

    recorder = None
    if args.truth_log is not None:
        recorder = TruthRecorder(args.truth_log, sim, mission_text=mission_text)
        recorder.open()
    reported = 0

    def on_tick() -> None:
        nonlocal reported
        if recorder is not None:
            recorder.sample()
        while reported < len(sim.collisions):
            ev = sim.collisions[reported]
            reported += 1
            print(f"sitl-sim: collision t={ev.t_s:.2f}s {scenario.vehicles[ev.vehicle].name} "
                  f"with {ev.kind} {ev.other}", file=sys.stderr, flush=True)

    n = sim.n
    gcs = f", GCS -> {args.host}:{args.gcs_port}" if args.gcs_port else ""
    print(f"sitl-sim ready: {n} vehicle{'s' if n != 1 else ''}, sysid 1..{n}, "
          f"bind {args.host}:{args.base_port}..{args.base_port + n - 1}, "
          f"send {args.client_base_port}..{args.client_base_port + n - 1}{gcs}, "
          f"speed {'max' if args.speed is None else args.speed}", flush=True)
    rtf = math.nan
    try:
        rtf = run(endpoint, args.speed, args.duration, should_stop=lambda: stop["flag"],
                  on_tick=on_tick)
    finally:
        if recorder is not None:
            recorder.close()
        st = endpoint.stats()
        endpoint.close()
        print(f"sitl-sim: stopped at t={sim.t_s:.2f}s, real-time factor {rtf:.2f}, "
              f"rx {st.rx_messages} msgs, tx {st.tx_frames} frames, bad frames {st.bad_frames}, "
              f"unknown msgs {st.unknown_messages}, collisions {len(sim.collisions)}",
              file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
