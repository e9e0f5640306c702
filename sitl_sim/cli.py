"""``sitl-sim``: N PX4-like quadrotors in one process, each with a MAVLink endpoint on UDP."""

from __future__ import annotations

import argparse
import math
import os
import select
import signal
import socket
import stat
import sys
from dataclasses import replace
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from offboard.common.cliargs import (
    EXIT_FAILURE,
    MAX_VEHICLES,
    CliError,
    OneLineParser,
    check_output_file,
    check_port,
    check_port_range,
    ensure_fd_budget,
    fail,
    finite,
    make_parent,
    natural,
)
from offboard.common.config import ConfigError
from offboard.common.signing import load_key
from sitl_sim.scenario import Scenario, default_scenario, load_scenario

if TYPE_CHECKING:
    from sitl_sim.core import Simulation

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
    p = OneLineParser(
        prog="sitl-sim",
        description="Simulate N quadrotors that MAVLink clients fly like PX4 SITL. Vehicle i "
        "(from 0) is system i+1; it binds BASE_PORT+i and sends to CLIENT_BASE_PORT+i. "
        "Exit codes: 0 stopped as asked; 1 a runtime failure (a port in use); 2 bad input "
        "(nothing was started).",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--vehicles", type=int, default=None, metavar="N",
                     help=f"number of vehicles on a line 3 m apart, 1..{MAX_VEHICLES} "
                          "(default 1)")
    src.add_argument("--mission", type=Path, default=None, metavar="FILE.toml",
                     help="mission file: spawn points, obstacles, sensor, airframe (checked "
                          "as offboard checks it)")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="S",
                   help="vehicle time per wall time, or 'max' (default 1)")
    p.add_argument("--airframe", default=None,
                   help="airframe name or file (default: the mission's, else seed002_1p4kg)")
    p.add_argument("--host", default="127.0.0.1", help="IPv4 address to bind and send to")
    p.add_argument("--base-port", type=int, default=14580)
    p.add_argument("--client-base-port", type=int, default=14540)
    p.add_argument("--gcs-port", type=int, default=14550,
                   help="GCS port that receives every vehicle (0 disables)")
    p.add_argument("--gcs-bind-port", type=int, default=18570)
    p.add_argument("--loss", type=finite(0.0, 1.0), default=None,
                   help="packet loss probability on every vehicle link (overrides the mission)")
    p.add_argument("--latency-ms", type=finite(0.0, 1e4), default=None,
                   help="one-way latency on every vehicle link, vehicle time")
    p.add_argument("--truth-log", type=Path, default=None, metavar="PATH.mcap",
                   help="write ground truth (vehicles, obstacles, collisions) to an MCAP file")
    p.add_argument("--duration", type=finite(0.0, lo_open=True), default=None, metavar="S",
                   help="stop after S seconds of vehicle time")
    p.add_argument("--seed", type=natural, default=0, help="seed of the link-fault generator")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing for every vehicle with the 32-byte key in FILE (64 "
                        "hex digits or 32 raw bytes), instead of the mission's")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="standard input is a pipe from the process that started this one: "
                        "once it closes (that process ended, however it ended), keep "
                        "simulating until every vehicle has landed and disarmed, then stop")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(build_parser().parse_args(argv))
    except CliError as exc:
        return fail("sitl-sim", exc, exc.code)


def _scenario(args: argparse.Namespace) -> tuple[Scenario, str | None]:
    """The simulated world, and the mission text for the truth log."""
    try:
        if args.mission is not None:
            # the service's checks first: every key and type as offboard checks them (a
            # world without a goal, for the simulator alone, passes too)
            from offboard.mission import load_mission

            mission_text = load_mission(args.mission, world_only=True).text
            scenario = load_scenario(args.mission)
        else:
            n = 1 if args.vehicles is None else args.vehicles
            if not 1 <= n <= MAX_VEHICLES:
                raise CliError("--vehicles", f"must be in 1..{MAX_VEHICLES} (MAVLink system "
                                             f"ids on one network), got {n}")
            scenario = default_scenario(n)
            mission_text = None
        if args.airframe is not None:
            from offboard.common.airframe import load_airframe

            scenario = replace(scenario, airframe=load_airframe(args.airframe))
    except ConfigError as exc:
        raise CliError("", str(exc)) from exc
    if args.signing_key is not None:
        try:
            key = load_key(args.signing_key, "--signing-key")
        except ConfigError as exc:
            raise CliError("--signing-key", f"{args.signing_key}: {exc.problem}") from exc
        scenario = replace(scenario, vehicles=tuple(replace(v, signing_key=key)
                                                    for v in scenario.vehicles))
    if args.loss is not None or args.latency_ms is not None:
        scenario = replace(scenario, vehicles=tuple(
            replace(v, link=replace(
                v.link, loss=v.link.loss if args.loss is None else args.loss,
                latency_ms=v.link.latency_ms if args.latency_ms is None else args.latency_ms))
            for v in scenario.vehicles))
    return scenario, mission_text


def _check_ports(args: argparse.Namespace, n: int) -> None:
    """Every port exists, and no two of the simulator's uses of them collide."""
    try:
        socket.inet_aton(args.host)
    except OSError:
        raise CliError("--host", f"not an IPv4 address: {args.host!r}") from None
    check_port_range(args.base_port, n, "--base-port")
    check_port_range(args.client_base_port, n, "--client-base-port")
    vehicles = range(args.base_port, args.base_port + n)
    clients = range(args.client_base_port, args.client_base_port + n)
    if vehicles.start < clients.stop and clients.start < vehicles.stop:
        raise CliError("--base-port", f"the vehicles' ports {vehicles.start}..{vehicles.stop - 1} "
                                      f"overlap the clients' {clients.start}..{clients.stop - 1}"
                                      " (--client-base-port)")
    if args.gcs_port:
        check_port(args.gcs_port, "--gcs-port", allow_zero=True)
        check_port(args.gcs_bind_port, "--gcs-bind-port")
        for port, what in ((args.gcs_bind_port, "--gcs-bind-port"), (args.gcs_port, "--gcs-port")):
            if port in vehicles:
                raise CliError(what, f"{port} is vehicle {port - vehicles.start + 1}'s port "
                                     f"(--base-port {vehicles.start} .. {vehicles.stop - 1})")
            if port in clients:
                raise CliError(what, f"{port} is where vehicle {port - clients.start + 1} sends "
                                     f"(--client-base-port {clients.start} .. {clients.stop - 1})")
        if args.gcs_port == args.gcs_bind_port:
            raise CliError("--gcs-port", f"{args.gcs_port} is also --gcs-bind-port")


class ParentWatch:
    """The process that started this one ended once its end of our standard input (a
    pipe) closes, however it ended: SIGKILL included. From then on the vehicles are on
    their own, as real ones would be: each flies its failsafe (offboard lost: descend,
    land, auto-disarm). :meth:`done` is True once every vehicle is disarmed, so that the
    simulator always ends:

    * a vehicle still armed ``ORPHAN_LAND_AFTER_S`` of vehicle time later (one in a hold
      mode, which PX4 keeps until its battery fails) is landed, with a message;
    * one still armed on the ground twice as long after (auto-disarm turned off) is
      disarmed; and three times as long after, the simulator stops whatever the state.

    Standard input must be a pipe or a socket (checked by :meth:`check`): a terminal or
    /dev/null has no other end to close. The watch polls for the hang-up and reads
    nothing."""

    ORPHAN_LAND_AFTER_S = 60.0

    def __init__(self, sim: Simulation, fd: int = 0) -> None:
        self.sim, self.fd = sim, fd
        self.orphaned_at: float | None = None
        self._stage = 0
        self._poll = select.poll()
        self._poll.register(fd, select.POLLHUP | select.POLLERR)

    @staticmethod
    def check(fd: int = 0) -> None:
        try:
            mode = os.fstat(fd).st_mode
        except OSError:
            raise CliError("--exit-with-parent", "standard input is closed; it must be a pipe "
                           "from the process to outlive") from None
        if not (stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode)):
            raise CliError("--exit-with-parent", "standard input must be a pipe from the "
                           "process to outlive (it is a terminal or a file)")

    def _parent_gone(self) -> bool:
        return any(ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL)
                   for _fd, ev in self._poll.poll(0))

    def _say(self, text: str) -> None:
        print(f"sitl-sim: t={self.sim.t_s:.2f}s: {text}", file=sys.stderr, flush=True)

    def done(self) -> bool:
        sim = self.sim
        if self.orphaned_at is None:
            if not self._parent_gone():
                return False
            self.orphaned_at = sim.t_s
            self._say("the process that started the simulator ended; the vehicles fly "
                      "their failsafes until every one has landed and disarmed")
        if not any(ap.armed for ap in sim.autopilots):
            self._say("every vehicle landed and disarmed; stopping")
            return True
        alone = sim.t_s - self.orphaned_at
        if self._stage == 0 and alone >= self.ORPHAN_LAND_AFTER_S:
            self._stage = 1
            for ap, spawn in zip(sim.autopilots, sim.scenario.vehicles):
                if ap.armed:
                    self._say(f"{spawn.name} still armed {alone:.0f} s after the simulator "
                              "was left alone: landing it")
                    ap.land()
        elif self._stage == 1 and alone >= 2 * self.ORPHAN_LAND_AFTER_S:
            self._stage = 2
            for ap, spawn in zip(sim.autopilots, sim.scenario.vehicles):
                if ap.armed and ap.landed:
                    self._say(f"{spawn.name} still armed on the ground: disarming it")
                    ap.arm(False, force=True)
        elif self._stage == 2 and alone >= 3 * self.ORPHAN_LAND_AFTER_S:
            self._say("vehicles still armed " + ", ".join(
                sp.name for ap, sp in zip(sim.autopilots, sim.scenario.vehicles) if ap.armed)
                + f" {alone:.0f} s after the simulator was left alone; stopping anyway")
            return True
        return False


def _main(args: argparse.Namespace) -> int:
    scenario, mission_text = _scenario(args)
    n = len(scenario.vehicles)
    _check_ports(args, n)
    if args.truth_log is not None:
        check_output_file(args.truth_log, "--truth-log")
    ensure_fd_budget(n + 1, f"{n} vehicles")
    if args.exit_with_parent:
        ParentWatch.check()
    if args.truth_log is not None:
        make_parent(args.truth_log, "--truth-log")

    # the simulator itself (numba-compiled dynamics), once the arguments are known good:
    # a mistyped argument is answered at once
    from sitl_sim.core import Simulation
    from sitl_sim.endpoint import MavlinkEndpoint, PortConfig, run
    from sitl_sim.truth import TruthRecorder

    sim = Simulation(scenario)
    ports = PortConfig(host=args.host, base_port=args.base_port,
                       client_base_port=args.client_base_port,
                       gcs_port=args.gcs_port or None, gcs_bind_port=args.gcs_bind_port)
    endpoint = MavlinkEndpoint(sim, ports, seed=args.seed)
    try:
        endpoint.open()
    except OSError as exc:
        raise CliError("", str(exc), EXIT_FAILURE) from exc

    stop = {"flag": False}

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)

    recorder = None
    if args.truth_log is not None:
        recorder = TruthRecorder(args.truth_log, sim, mission_text=mission_text)
        try:
            recorder.open()
        except OSError as exc:
            endpoint.close()
            raise CliError("--truth-log", f"{args.truth_log}: {exc.strerror or exc}",
                           EXIT_FAILURE) from exc
    reported = 0
    parent = ParentWatch(sim) if args.exit_with_parent else None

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
    signed = sum(v.signing_key is not None for v in scenario.vehicles)
    signing = f", signing on ({signed} of {n} vehicles)" if signed else ""
    gcs = f", GCS -> {args.host}:{args.gcs_port}" if args.gcs_port else ""
    print(f"sitl-sim ready: {n} vehicle{'s' if n != 1 else ''}, sysid 1..{n}, "
          f"bind {args.host}:{args.base_port}..{args.base_port + n - 1}, "
          f"send {args.client_base_port}..{args.client_base_port + n - 1}{gcs}, "
          f"speed {'max' if args.speed is None else args.speed}"
          f"{signing}", flush=True)
    rtf = math.nan
    try:
        rtf = run(endpoint, args.speed, args.duration,
                  should_stop=lambda: stop["flag"] or (parent is not None and parent.done()),
                  on_tick=on_tick)
    finally:
        if recorder is not None:
            recorder.close()
        st = endpoint.stats()
        endpoint.close()
        print(f"sitl-sim: stopped at t={sim.t_s:.2f}s, real-time factor {rtf:.2f}, "
              f"rx {st.rx_datagrams} datagrams, {st.rx_messages} msgs accepted, "
              f"tx {st.tx_frames} frames, bad frames {st.bad_frames}, "
              f"unknown msgs {st.unknown_messages}, collisions {len(sim.collisions)}"
              + (f", refused (signing): {st.refused.summary()}" if signed else ""),
              file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
