"""``offboard agent MISSION.toml --vehicle NAME [--log PATH] [--speed S] [--zenoh-config FILE |
--listen PORT --peer PORT ...] [--delay-budget-ms D] [--json]``.

One vehicle's share of the service, on its companion computer (:mod:`offboard.agents`):
a MAVLink link to that vehicle's autopilot only (the mission's ``connection``), the
mission's planner for it against the neighbours' states heard over Zenoh, the safety
layer, and a log of its own. Exit codes as ``offboard fly``'s: 0 the mission succeeded;
1 it failed or was stopped (the vehicle was landed and disarmed); 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from offboard.common.cliargs import (
    EXIT_FAILURE,
    CliError,
    check_output_file,
    check_ports_free,
    finite,
    make_parent,
    natural,
)
from offboard.mission import Mission, MissionError, load_mission

__all__ = ["add_parser", "agent_command", "agent_log_path"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    ag = sub.add_parser("agent", help="fly one vehicle of a mission, its planner exchanging "
                                      "states with the other vehicles' agents over Zenoh")
    ag.add_argument("mission", type=Path, help="mission file (TOML)")
    ag.add_argument("--vehicle", required=True, help="the mission vehicle this agent flies")
    ag.add_argument("--log", type=Path, default=None,
                    help="flight log (default: the mission's log_path, named "
                         "<stem>.<vehicle>.mcap)")
    ag.add_argument("--speed", type=finite(0.0, lo_open=True), default=1.0,
                    help="how fast the vehicle's time runs (a simulator's --speed)")
    net = ag.add_mutually_exclusive_group()
    net.add_argument("--zenoh-config", type=Path, default=None,
                     help="Zenoh's own configuration (JSON5): a router, other endpoints "
                          "(default: a peer that finds the others by multicast scouting)")
    net.add_argument("--listen", type=natural, default=None, metavar="PORT",
                     help="a peer on tcp/127.0.0.1:PORT, connecting to each --peer (one "
                          "machine's agents, no scouting)")
    ag.add_argument("--peer", type=natural, action="append", default=[], metavar="PORT",
                    help="with --listen: another agent's port on 127.0.0.1 (repeat)")
    ag.add_argument("--delay-budget-ms", type=finite(0.0, 5000.0), default=100.0,
                    help="the network delay the agent allows for in its neighbours' states "
                         "(default 100 ms)")
    ag.add_argument("--json", action="store_true",
                    help="the result as one JSON line on stdout, no live view")


def agent_log_path(mission: Mission, vehicle: str) -> Path:
    p = Path(mission.log_path)
    return p.with_name(f"{p.stem}.{vehicle}.mcap")


def _result_json(r: Any, log: Path, messages: dict[str, Any]) -> dict[str, Any]:
    from offboard.recording.writer import json_safe

    return json_safe({
        "event": "result", "success": r.success, "reason": r.reason,
        "mission_time_s": r.mission_time_s, "min_separation_m": r.min_separation_m,
        "fallbacks": r.fallbacks, "first_fallback": r.first_fallback,
        "lost_vehicles": list(r.lost_vehicles),
        "left_armed": [{"name": a.name, "detail": a.detail} for a in r.left_armed],
        "stop_errors": list(r.stop_errors), "flight_log": str(log),
        "plan_compute_s": list(r.plan_compute_s), "messages": messages})


def agent_command(args: argparse.Namespace) -> int:
    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        raise CliError("", str(exc)) from exc
    names = [v.name for v in mission.vehicles]
    if args.vehicle not in names:
        raise CliError("--vehicle", f"no vehicle {args.vehicle!r} in {mission.source} (it "
                                    f"has {', '.join(names)})")
    if args.peer and args.listen is None:
        raise CliError("--peer", "needs --listen (a loopback mesh of agents)")
    v = mission.vehicles[names.index(args.vehicle)]
    log_path = args.log or agent_log_path(mission, v.name)
    check_output_file(log_path, "--log" if args.log else "the agent's log")
    from offboard.link.mavlink_link import parse_connection

    kind, (host, port) = parse_connection(v.connection)
    if kind == "udpin":
        check_ports_free([(str(host), int(port), f"{v.name}'s link, its connection")])
    make_parent(log_path, "--log")

    from offboard.agents.agent import Agent
    from offboard.agents.bus import mission_key
    from offboard.agents.network import AgentNetwork
    from offboard.agents.zenoh_bus import ZenohBus, loopback_config
    from offboard.clock import SystemClock
    from offboard.commands.fly import _stop_on_signals
    from offboard.link.flavours import flavour
    from offboard.link.mavlink_link import MavlinkLink
    from offboard.service import build_planner, open_recorder, tune_for_latency

    tune_for_latency()
    config: Any = args.zenoh_config
    if args.listen is not None:
        config = loopback_config(args.listen, args.peer)
    clock = SystemClock()
    try:
        bus = ZenohBus(mission_key(mission.name), v.name, config)
    except Exception as exc:  # Zenoh's own error: a bad configuration, a port taken
        raise CliError("--zenoh-config" if args.zenoh_config else "--listen",
                       f"the agents' network did not open: {exc}", EXIT_FAILURE) from exc
    recorder = None
    agent = None
    try:
        recorder = open_recorder(mission, log_path, clock=clock)
        link = MavlinkLink(v.name, v.sysid, v.connection, flavour(v.autopilot),
                           mission.origin.lat_lon_alt, tap=recorder.frame, clock=clock,
                           compid=v.compid, signing_key=v.signing_key,
                           signing_link_id=v.index)
        network = AgentNetwork(bus, clock.time_ns, expected=tuple(names), recorder=recorder)
        agent = Agent(mission, v.name, link, network, build_planner(mission),
                      recorder=recorder, clock=clock, speed=args.speed,
                      delay_budget_s=args.delay_budget_ms / 1000.0)
        with _stop_on_signals(agent.fleet.request_stop):
            result = agent.run()
    finally:
        bus.close()
        if recorder is not None:
            try:
                recorder.close()
            except RuntimeError as exc:
                print(f"offboard: error: {exc}; the agent's log may be incomplete",
                      file=sys.stderr)
    assert agent is not None
    net = agent.network
    messages = {"sent": dict(net.sent), "sent_bytes": net.sent_bytes,
                "received": dict(net.received), "received_bytes": net.received_bytes,
                "dropped": dict(net.dropped)}
    if args.json:
        print(json.dumps(_result_json(result, log_path, messages), separators=(",", ":")),
              flush=True)
    else:
        print(f"{'SUCCESS' if result.success else 'FAILED'}: {v.name}: {result.reason}")
        print(f"flight log              {log_path}")
    return 0 if result.success else EXIT_FAILURE
