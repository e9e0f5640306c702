"""``offboard fly MISSION.toml [--sitl | --lockstep] [--speed S] [--log PATH] [--no-live]
[--seed K] [--loss P] [--latency-ms L] [--agents [--net-delay-ms D] [--net-jitter-ms J]
[--net-loss P] [--agent-base-port PORT]]``.

Checks every input first (the mission, the log paths, the ports, the file descriptors),
then flies: over the vehicles' own links, against the bundled simulator started as a
child process with ``--sitl`` (:mod:`offboard.harness.sitl_child`), or in lockstep in
this process with ``--lockstep`` (:mod:`offboard.harness.lockstep`). The harness is
loaded only for those two: a machine without the simulator flies real vehicles. SIGINT
and SIGTERM ask for a safe stop. Exit codes: 0 the mission succeeded; 1 it failed or was
stopped (every vehicle was landed and disarmed) or could not start; 2 bad input (no
vehicle was touched).

With ``--agents`` each vehicle is flown by an agent of its own (:mod:`offboard.agents`):
with ``--sitl`` one ``offboard agent`` process per vehicle, over Zenoh on 127.0.0.1
(:mod:`offboard.harness.agent_procs`); with ``--lockstep`` every agent in this process,
over an in-memory network that delays and loses messages as ``--net-*`` say
(:mod:`offboard.harness.agents`). Their logs go in ``<log>.agents/<vehicle>.mcap``.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from offboard.common.cliargs import (
    EXIT_FAILURE,
    CliError,
    check_output_file,
    check_ports_free,
    check_tcp_port_free,
    ensure_fd_budget,
    finite,
    make_parent,
    natural,
)
from offboard.mission import Mission, MissionError, load_mission, parse_mission

if TYPE_CHECKING:  # loaded when they run: --sitl and --lockstep bring the simulator
    from offboard.fleet import Fleet, FlightResult
    from offboard.report.jsonlines import JsonLines
    from offboard.report.live import LiveView

__all__ = ["add_parser", "fly_command", "without_safety_filter"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    fly = sub.add_parser("fly", help="fly a mission")
    fly.add_argument("mission", type=Path, help="mission file (TOML)")
    sim = fly.add_mutually_exclusive_group()
    sim.add_argument("--sitl", action="store_true",
                     help="start the bundled simulator on the same mission (UDP, a child "
                          "process) and stop it after")
    sim.add_argument("--lockstep", action="store_true",
                     help="fly the bundled simulator in this process, in lockstep, as fast "
                          "as the CPU allows (no network)")
    fly.add_argument("--speed", type=finite(0.0, lo_open=True), default=1.0,
                     help="simulation speed (with --sitl; or the speed of an external sim)")
    fly.add_argument("--log", type=Path, default=None,
                     help="flight log path (default: the mission's log_path, relative to the "
                          "working directory)")
    fly.add_argument("--no-live", action="store_true", help="no live terminal view")
    fly.add_argument("--live", action="store_true",
                     help="serve the flight's Foxglove views (scene, transforms, map) live "
                          "over Foxglove's WebSocket protocol on 127.0.0.1:--live-port")
    fly.add_argument("--live-port", type=natural, default=8765,
                     help="--live's TCP port (default 8765, Foxglove's)")
    fly.add_argument("--json", action="store_true",
                     help="JSON lines on stdout instead of the live view and the summary: the "
                          "fleet's state 4 times a second, then the result")
    fly.add_argument("--seed", type=natural, default=0,
                     help="seed of the simulator's link faults (--sitl, --lockstep)")
    fly.add_argument("--loss", type=finite(0.0, 1.0), default=None,
                     help="packet loss probability on every simulated link (--sitl, --lockstep)")
    fly.add_argument("--no-safety-filter", action="store_true",
                     help="fly the planner's commands as the guard passes them, without the "
                          "safety filter (to reproduce a seed as published; the log records it)")
    fly.add_argument("--latency-ms", type=finite(0.0, 1e4), default=None,
                     help="one-way latency on every simulated link (--sitl, --lockstep)")
    fly.add_argument("--agents", action="store_true",
                     help="one agent per vehicle, exchanging states over the agents' network "
                          "(--sitl: a process each, over Zenoh; --lockstep: in this process)")
    fly.add_argument("--net-delay-ms", type=finite(0.0, 5000.0), default=0.0,
                     help="--agents --lockstep: the agents' network's delay")
    fly.add_argument("--net-jitter-ms", type=finite(0.0, 5000.0), default=0.0,
                     help="--agents --lockstep: a uniform 0..J ms more on each message")
    fly.add_argument("--net-loss", type=finite(0.0, 0.99), default=0.0,
                     help="--agents --lockstep: the share of messages lost")
    fly.add_argument("--agent-base-port", type=natural, default=None,
                     help="--agents --sitl: agent i's Zenoh port is this + i (default 17447)")


def _fmt(x: float, unit: str = " m") -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.2f}{unit}"


def _p99_ms(result: FlightResult) -> float:
    ticks = sorted(result.tick_compute_s)
    return ticks[min(len(ticks) - 1, int(0.99 * len(ticks)))] * 1e3 if ticks else math.nan


def _filter_line(safety: dict[str, Any]) -> str:
    """The safety layer's activity, as the summary gives it."""
    if not safety or not safety.get("vehicle_ticks"):
        return "n/a"
    if safety.get("enabled") is False:
        return "off"
    share = 100.0 * float(safety.get("active_share", 0.0))
    text = (f"acted in {share:.1f} % of vehicle-ticks"
            f" (largest change {float(safety.get('max_change_m_s', 0.0)):.2f} m/s")
    held = safety.get("binding") or {}
    if held:
        text += "; held by " + ", ".join(f"{k} {v}" for k, v in sorted(held.items()))
    if safety.get("soft_vehicle_ticks"):
        text += f"; {safety['soft_vehicle_ticks']} relaxed"
    if safety.get("evading_vehicle_ticks"):
        text += f"; evading {safety['evading_vehicle_ticks']}"
    if safety.get("detours"):
        text += (f"; {safety['detours']} detour(s), "
                 f"{safety.get('detour_vehicle_ticks', 0)} vehicle-ticks")
    return text + ")"


def _summary(result: FlightResult, log_path: Path | None, truth_path: Path | None,
             extra: list[str]) -> None:
    p99 = _p99_ms(result)
    print(f"offboard: {'SUCCESS' if result.success else 'FAILED'}: {result.reason}")
    print(f"  mission time            {_fmt(result.mission_time_s, ' s')}")
    print(f"  min separation          {_fmt(result.min_separation_m)}")
    print(f"  min obstacle clearance  {_fmt(result.min_obstacle_clearance_m)}")
    print(f"  worst formation error   {_fmt(result.worst_formation_error_after_settling_m)}"
          f" (once settled, at t = {_fmt(result.worst_formation_error_at_s, ' s')} after mission"
          f" start; the bound last came into force at t = {_fmt(result.settled_from_s, ' s')})")
    print(f"  planner tick p99        {_fmt(p99, ' ms')}")
    print(f"  guard fallbacks         {result.fallbacks}"
          + (f" (first: {result.first_fallback})" if result.fallbacks else ""))
    if result.ticks_over_budget:  # lockstep: used, the budget being in vehicle time there
        print(f"  ticks over budget       {result.ticks_over_budget} (on this machine's clock; "
              f"used in lockstep, fallbacks in real time)")
    print(f"  safety filter           {_filter_line(result.safety)}")
    for line in extra:
        print(f"  {line}")
    for line in result.truth_collisions:
        print(f"  COLLISION (truth)       {line}")
    if result.lost_vehicles:
        print(f"  lost links              {', '.join(result.lost_vehicles)}")
    if result.planner_left_running:
        print(f"  PLANNER STILL RUNNING   {result.planner_left_running}")
    for line in result.stop_errors:
        print(f"  SAFE STOP FAILED        {line}")
    for a in result.left_armed:
        print(f"  STILL ARMED             {a.name}: {a.detail}")
    if log_path is not None:
        print(f"  flight log              {log_path}")
    if truth_path is not None:
        print(f"  truth log               {truth_path}")


def without_safety_filter(text: str) -> str:
    """A mission's text with ``[safety.filter] enabled = false`` (the rest as it was read;
    the comments are not kept), so that the flight log records what was flown."""
    import tomllib

    from offboard.replay.tomlw import dumps

    data = tomllib.loads(text)
    data.setdefault("safety", {}).setdefault("filter", {})["enabled"] = False
    return dumps(data)


def fly_command(args: argparse.Namespace) -> int:
    """Check every input, then fly; a fault before the flight raises :class:`CliError`."""
    try:
        mission = load_mission(args.mission)
        if args.no_safety_filter:
            import tomllib

            text = without_safety_filter(mission.text)
            mission = parse_mission(tomllib.loads(text), mission.source, text,
                                    Path(args.mission).parent)
    except MissionError as exc:
        raise CliError("", str(exc)) from exc
    for name, value in (("--loss", args.loss), ("--latency-ms", args.latency_ms)):
        if value is not None and not (args.sitl or args.lockstep):
            raise CliError(name, "needs --sitl or --lockstep (it sets the simulator's links)")
    if args.agents and not (args.sitl or args.lockstep):
        raise CliError("--agents", "needs --sitl or --lockstep (on real vehicles, start "
                                   "'offboard agent' on each companion computer)")
    for name, value, zero in (("--net-delay-ms", args.net_delay_ms, 0.0),
                              ("--net-jitter-ms", args.net_jitter_ms, 0.0),
                              ("--net-loss", args.net_loss, 0.0)):
        if value != zero and not (args.agents and args.lockstep):
            raise CliError(name, "needs --agents --lockstep (it sets the in-memory network "
                                 "between the agents)")
    if args.agent_base_port is not None and not (args.agents and args.sitl):
        raise CliError("--agent-base-port", "needs --agents --sitl")
    if args.agents and args.live:
        raise CliError("--live", "not with --agents: each agent has a log of its own, which "
                                 "offboard replay LOG --live serves")
    if args.sitl:
        from offboard.harness.sitl_child import sitl_problem

        if (problem := sitl_problem(mission)) is not None:
            raise CliError("", problem)
    simulated = args.sitl or args.lockstep
    scenario: Any = None  # the simulator's reading of the mission (offboard.harness)
    if simulated:
        # the simulator's own tables, checked before anything starts
        from offboard.harness.lockstep import load_sim_scenario

        try:
            scenario = load_sim_scenario(mission, args.loss, args.latency_ms)
        except MissionError as exc:
            raise CliError("", str(exc)) from exc
    log_path = args.log or Path(mission.log_path)
    what = "--log" if args.log else f"{mission.source}: mission.log_path"
    check_output_file(log_path, what)
    truth_path = log_path.with_name(log_path.stem + ".truth.mcap") if simulated else None
    if truth_path is not None:
        check_output_file(truth_path, f"{what} (its truth log)")
    n = len(mission.vehicles)
    ensure_fd_budget(2 * n + 1 if args.sitl else n, f"{n} vehicles")
    if not args.lockstep:
        check_ports_free(_bound_ports(mission, args.sitl))
    if args.live:
        check_tcp_port_free(args.live_port, "--live-port")
    make_parent(log_path, what)

    from offboard.service import tune_for_latency

    tune_for_latency()
    _note_first_compile(mission)
    live: LiveView | JsonLines | None = None
    if args.json:
        from offboard.report.jsonlines import JsonLines

        live = live_json = JsonLines()
    elif not args.no_live and not args.agents and sys.stdout.isatty():
        # (with --agents no one process sees the fleet: the summary comes at the end)
        from offboard.report.live import LiveView

        live = LiveView(mission)
    stopper = _Stopper()
    try:
        with _stop_on_signals(stopper):
            if live is not None:
                live.start()
            try:
                if args.agents:
                    from offboard.harness.agents import agents_log_dir

                    log_dir = agents_log_dir(log_path)
                    make_parent(log_dir / "x.mcap", "--log (the agents' logs)")
                    result, extra = _fly_agents(args, mission, scenario, log_dir,
                                                truth_path, stopper)
                elif args.lockstep:
                    result, extra = _fly_lockstep(args, mission, scenario, log_path,
                                                  truth_path, live, stopper)
                else:
                    result, extra = _fly_links(args, mission, log_path, truth_path, live,
                                               stopper)
            finally:
                if live is not None:
                    live.stop()
    except RuntimeError as exc:
        raise CliError("", str(exc), EXIT_FAILURE) from exc
    flight_log = None if args.agents else log_path  # (the agents': in extra)
    if args.json:
        live_json.result(result, flight_log, truth_path, _p99_ms(result))
    else:
        _summary(result, flight_log, truth_path, extra)
    return 0 if result.success else EXIT_FAILURE


def _bound_ports(mission: Mission, sitl: bool) -> list[tuple[str, int, str]]:
    """The UDP ports this flight binds: each ``udpin`` link's, and with ``--sitl`` the
    simulator's, each named by whose it is."""
    from offboard.link.mavlink_link import parse_connection

    ports = []
    for v in mission.vehicles:
        kind, (host, port) = parse_connection(v.connection)
        if kind == "udpin":
            ports.append((str(host), int(port),
                          f"{v.name}'s link, vehicles[{v.index}].connection"))
    if sitl:
        from offboard.harness.sitl_child import sitl_ports

        bind, _gcs, gcs_bind = sitl_ports(mission)
        ports += [("127.0.0.1", bind + v.index, f"the simulator's {v.name}")
                  for v in mission.vehicles]
        ports.append(("127.0.0.1", gcs_bind, "the simulator's GCS link"))
    return ports


class _Stopper:
    """Where a signal's stop request goes: the fleet once there is one (with --agents,
    every agent's fleet, or every agent process)."""

    def __init__(self) -> None:
        self.fleets: list[Any] = []  # anything with request_stop()
        self.requested = False

    def __call__(self) -> None:
        self.requested = True
        for fleet in self.fleets:
            fleet.request_stop()

    def attach(self, fleet: Fleet | Any) -> None:
        self.fleets.append(fleet)
        if self.requested:
            fleet.request_stop()


@contextmanager
def _stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """SIGINT and SIGTERM ask for a safe stop (hold, land, disarm) instead of killing."""

    def handler(signum: int, frame: FrameType | None) -> None:
        stop()

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _note_first_compile(mission: Mission) -> None:
    """Before the first flight after an install, numba compiles the NSB planner's and the
    safety filter's kernels (20-30 s on 2 cores) and nothing else shows: say so, rather
    than seem to hang."""
    params = mission.planner.params
    what = []
    if mission.planner.kind == "nsb" and getattr(params, "neighbour_rule", "") == "reciprocal":
        from offboard.planning.nsb import kernels_cached

        if kernels_cached() is False:
            what.append("the NSB planner's")
    if mission.safety.filter.enabled:
        from offboard.safety.filter import kernels_cached as filter_cached

        if filter_cached() is False:
            what.append("the safety filter's")
    if what:
        print(f"offboard: compiling {' and '.join(what)} kernels first (once after an "
              "install: numba keeps them in its cache); this takes 20-30 s", file=sys.stderr,
              flush=True)


def _fly_lockstep(args: argparse.Namespace, mission: Mission, scenario: Any,
                  log_path: Path, truth_path: Path | None, live: LiveView | JsonLines | None,
                  stopper: _Stopper) -> tuple[FlightResult, list[str]]:
    from offboard.harness.lockstep import fly_lockstep

    flight = fly_lockstep(mission, log_path, seed=args.seed, scenario=scenario,
                          live_port=args.live_port if args.live else None,
                          truth_path=truth_path,
                          on_update=live.update if live is not None else None,
                          fleet_hook=stopper.attach)
    return flight.result, [f"lockstep                {flight.vehicle_time_s:.1f} s of vehicle "
                           f"time in {flight.wall_s:.1f} s "
                           f"({flight.real_time_factor:.1f}x real time)"]


def _fly_agents(args: argparse.Namespace, mission: Mission, scenario: Any, log_dir: Path,
                truth_path: Path | None, stopper: _Stopper) -> tuple[FlightResult, list[str]]:
    """One agent per vehicle: in this process (--lockstep) or a process each (--sitl)."""
    from offboard.agents.bus import LinkModel
    from offboard.harness import agents as harness_agents

    if args.lockstep:
        model = LinkModel(args.net_delay_ms / 1000.0, args.net_jitter_ms / 1000.0,
                          args.net_loss, seed=args.seed)
        flight = harness_agents.fly_agents_lockstep(mission, log_dir, seed=args.seed,
                                                    network=model, scenario=scenario,
                                                    truth_path=truth_path,
                                                    fleet_hook=stopper.attach)
        extra = [f"agents                  {len(flight.results)}, logs in {log_dir}/",
                 f"lockstep                {flight.vehicle_time_s:.1f} s of vehicle time in "
                 f"{flight.wall_s:.1f} s"]
        return flight.result, extra
    from offboard.harness.agent_procs import DEFAULT_AGENT_BASE_PORT
    from offboard.harness.sitl_child import start_sitl, stop_sitl
    from offboard.harness.truth import judge, read_truth_collisions

    assert truth_path is not None
    base = args.agent_base_port or DEFAULT_AGENT_BASE_PORT
    sim = start_sitl(mission, truth_path, args.speed, args.seed, args.loss, args.latency_ms)
    try:
        result, procs = harness_agents.fly_agent_processes(mission, log_dir, args.speed, base,
                                                           on_start=stopper.attach)
    finally:
        stop_sitl(sim)
    judge(result, read_truth_collisions(truth_path), mission)
    return result, [f"agents                  {len(procs)} processes, logs in {log_dir}/"]


def _fly_links(args: argparse.Namespace, mission: Mission, log_path: Path,
               truth_path: Path | None, live: LiveView | JsonLines | None,
               stopper: _Stopper) -> tuple[FlightResult, list[str]]:
    """Fly over the vehicles' own links (UDP), against the bundled simulator with --sitl."""
    from offboard.fleet import Fleet
    from offboard.service import build_links, build_planner, open_recorder

    sim = None
    if args.sitl:  # first: a simulator that cannot start leaves no flight log behind
        from offboard.harness.sitl_child import start_sitl, stop_sitl

        assert truth_path is not None
        sim = start_sitl(mission, truth_path, args.speed, args.seed, args.loss,
                         args.latency_ms)
    recorder = None
    try:
        recorder = open_recorder(mission, log_path,
                                 live_port=args.live_port if args.live else None)
        links = build_links(mission, recorder)
        fleet = Fleet(mission, links, build_planner(mission), recorder=recorder,
                      speed=args.speed, on_update=live.update if live is not None else None)
        stopper.attach(fleet)
        result = fleet.run()
    finally:
        if sim is not None:
            stop_sitl(sim)
        if recorder is not None:
            try:
                recorder.close()
            except RuntimeError as exc:
                print(f"offboard: error: {exc}; the flight log may be incomplete",
                      file=sys.stderr)
    if sim is not None:
        from offboard.harness.truth import judge, read_truth_collisions

        assert truth_path is not None
        judge(result, read_truth_collisions(truth_path), mission)
    return result, []
