"""``offboard replay LOG.mcap [--json | --check | --planner KIND [-o OUT] | --to URL [--rate R]
| --live [--port P] [--rate R]] [--set K=V ...]``.

What a recorded flight log holds (:mod:`offboard.replay.summary`); with ``--check`` its
frames through the tick pipeline again (:mod:`offboard.replay.check`), with ``--planner``
another planner open loop on its inputs (:mod:`offboard.replay.openloop`), with ``--to``
its vehicle traffic sent again (:mod:`offboard.replay.stream`), with ``--live`` served to
Foxglove (:mod:`offboard.replay.live`). Exit codes: 0 done (and, with ``--check``, every
setpoint identical); 1 a divergence, a damaged log (read up to the damage) or a run that
failed; 2 bad input.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from offboard.common.cliargs import (
    EXIT_FAILURE,
    CliError,
    check_output_file,
    check_tcp_port_free,
    finite,
    natural,
)

__all__ = ["add_parser", "replay_command"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    rp = sub.add_parser("replay", help="what a recorded flight log holds (per vehicle: "
                                       "frames, rates, gaps, bad frames; the phases, the "
                                       "mission)")
    rp.add_argument("log", type=Path, help="flight log (MCAP), closed, cut or damaged")
    rp.add_argument("--json", action="store_true", help="the summary as one JSON object")
    mode = rp.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true",
                      help="run the recorded frames through the tick pipeline again and "
                           "compare every setpoint with the recorded one (exit 0 only when "
                           "all are identical)")
    mode.add_argument("--planner", default=None, metavar="KIND",
                      help="run this planner open loop on the recorded inputs and write its "
                           "setpoints beside the recorded ones to a new MCAP (-o)")
    mode.add_argument("--to", default=None, metavar="URL",
                      help="send the recorded vehicle traffic again to a ground station or "
                           "MAVProxy: udpout:HOST:PORT or tcp:HOST:PORT")
    mode.add_argument("--live", action="store_true",
                      help="serve the recorded flight to Foxglove over its WebSocket "
                           "protocol on 127.0.0.1:--port, as offboard fly --live does")
    rp.add_argument("--port", type=natural, default=8765,
                    help="--live's TCP port (default 8765, Foxglove's; 0: any free one)")
    rp.add_argument("--wait", type=finite(0.0, 3600.0), default=0.0,
                    help="--live: seconds to wait for a viewer before the first message")
    rp.add_argument("--rate", type=finite(0.0, lo_open=True), default=1.0,
                    help="--to's and --live's speed, times real time (default 1)")
    rp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="change a planner parameter for --check or --planner (a TOML "
                         "value; a bare key is in [planner.<kind>], a dotted one a path "
                         "from the mission's root); repeatable")
    rp.add_argument("-o", "--out", type=Path, default=None,
                    help="--planner's output (default: LOG.<kind>.mcap beside the log)")


def replay_command(args: argparse.Namespace) -> int:
    from offboard.recording.reader import read_log
    from offboard.replay.summary import render, summarise

    if not args.log.is_file():
        raise CliError("", f"{args.log}: no such file")
    try:
        log = read_log(args.log)
    except (ValueError, OSError) as exc:
        raise CliError("", str(exc)) from None
    if args.json and (args.check or args.planner or args.to or args.live):
        raise CliError("--json", "goes with the summary only")
    if args.check:
        return _replay_check(args, log)
    if args.planner is not None:
        return _replay_planner(args, log)
    if args.to is not None:
        return _replay_to(args, log)
    if args.live:
        return _replay_live(args, log)
    if args.set:
        raise CliError("--set", "goes with --check or --planner")
    summary = summarise(log)
    if args.json:
        import json

        from offboard.recording.writer import json_safe
        print(json.dumps(json_safe(summary.to_json())))
    else:
        print(render(summary))
    for d in log.damage:  # on stderr too, so that a script sees it
        print(f"offboard replay: {args.log}: damaged: {d}", file=sys.stderr)
    return EXIT_FAILURE if log.damage else 0


def _replay_check(args: argparse.Namespace, log: Any) -> int:
    from offboard.replay.check import AgentLogError, ReplayError, check, mission_with

    try:
        mission = mission_with(log, None, args.set) if args.set else None
    except ReplayError as exc:
        raise CliError("", str(exc)) from None
    try:
        result = check(log, mission=mission)
    except AgentLogError as exc:
        raise CliError("--check", str(exc)) from None  # bad input: exit 2
    except ReplayError as exc:
        raise CliError("", str(exc), EXIT_FAILURE) from None
    for d in log.damage:
        print(f"offboard replay: {args.log}: damaged: {d}; checked up to it", file=sys.stderr)
    speed = result.flight_s / result.wall_s if result.wall_s > 0 else math.inf
    if result.divergence is not None:
        print(f"replay --check: {result.divergence.describe()}")
        return EXIT_FAILURE
    print(f"replay --check: {result.ticks} ticks ({result.planning_ticks} planning) "
          f"identical to the recording" + (" up to its damage" if log.damage else "")
          + f"; {result.flight_s:.1f} s of flight in {result.wall_s:.2f} s ({speed:.0f}x "
          f"real time)")
    return EXIT_FAILURE if log.damage else 0


def _replay_live(args: argparse.Namespace, log: Any) -> int:
    from offboard.replay.live import serve

    if args.set:
        raise CliError("--set", "goes with --check or --planner")
    if args.port:
        check_tcp_port_free(args.port, "--port")

    def ready(port: int) -> None:
        print(f"replay --live: serving {args.log} on ws://127.0.0.1:{port} (Foxglove: Open "
              f"connection) at {args.rate:g}x", flush=True)

    result = serve(log, args.port, args.rate, args.wait, on_ready=ready)
    print(f"replay --live: {result.messages} messages on {result.topics} topics in "
          f"{result.wall_s:.1f} s")
    for d in log.damage:
        print(f"offboard replay: {args.log}: damaged: {d}; served up to it", file=sys.stderr)
    return EXIT_FAILURE if log.damage else 0


def _replay_to(args: argparse.Namespace, log: Any) -> int:
    from offboard.replay.stream import restream

    if args.set:
        raise CliError("--set", "goes with --check or --planner")
    try:
        result = restream(log, args.to, args.rate)
    except ValueError as exc:
        raise CliError("--to", str(exc)) from None
    except OSError as exc:
        raise CliError("--to", str(exc), EXIT_FAILURE) from None
    print(f"replay --to {args.to}: {result.frames} frames, {result.log_span_s:.1f} s of "
          f"flight in {result.wall_s:.1f} s (rate {args.rate:g}; at most "
          f"{result.late_s * 1e3:.0f} ms behind)")
    for d in log.damage:
        print(f"offboard replay: {args.log}: damaged: {d}; sent up to it", file=sys.stderr)
    return EXIT_FAILURE if log.damage else 0


def _replay_planner(args: argparse.Namespace, log: Any) -> int:
    from offboard.planning import registry
    from offboard.replay.check import AgentLogError, ReplayError, mission_with
    from offboard.replay.openloop import TOPIC_RECORDED_SETPOINTS, open_loop

    if args.planner not in registry.kinds():
        raise CliError("--planner", f"unknown planner {args.planner!r} (known: "
                                    f"{', '.join(sorted(registry.kinds()))})")
    out = args.out if args.out is not None else args.log.with_suffix(
        f".{args.planner}.mcap")
    if out.resolve() == args.log.resolve():
        raise CliError("--out", "is the log itself")
    check_output_file(out, "--out")
    try:
        mission = mission_with(log, args.planner, args.set)
    except ReplayError as exc:
        raise CliError("", str(exc)) from None
    try:
        result = open_loop(log, mission, out)
    except AgentLogError as exc:
        raise CliError("--planner", str(exc)) from None  # bad input: exit 2
    except ReplayError as exc:
        raise CliError("", str(exc), EXIT_FAILURE) from None
    print(f"replay --planner {args.planner}: {result.ticks} ticks "
          f"({result.planning_ticks} planning) in {result.wall_s:.2f} s; wrote {out} "
          f"(its setpoints on /planner/setpoints, the recorded ones on "
          f"{TOPIC_RECORDED_SETPOINTS})")
    for d in log.damage:
        print(f"offboard replay: {args.log}: damaged: {d}; replayed up to it", file=sys.stderr)
    return EXIT_FAILURE if log.damage else 0
