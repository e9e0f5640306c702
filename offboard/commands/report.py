"""``offboard report LOG.mcap [--truth TRUTH.mcap] -o DIR``.

A recorded flight's figures (PNG), ``index.html`` and ``summary.json``
(:mod:`offboard.report.flight_report`), with the simulator's truth log beside it if
given. A flight of agents (``fly --agents``) is reported from its agents' logs: their
directory (``LOG.agents/``, every ``.mcap`` in it) or the logs themselves, one per
vehicle. Exit codes: 0 reported; 1 a log is damaged (reported up to the damage) or could
not be reported; 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from offboard.common.cliargs import EXIT_FAILURE, CliError

__all__ = ["add_parser", "report_command"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    rep = sub.add_parser("report", help="a recorded flight's figures (PNG), index.html and "
                                        "summary.json")
    rep.add_argument("log", type=Path, nargs="+",
                     help="flight log (MCAP), closed, cut or damaged; or a flight of agents' "
                          "logs: their directory (LOG.agents/), or one log per vehicle")
    rep.add_argument("--truth", type=Path, default=None,
                     help="the simulator's truth log: true collisions and clearances too")
    rep.add_argument("-o", "--out", type=Path, required=True, help="output directory")


def report_command(args: argparse.Namespace) -> int:
    from offboard.recording.reader import read_log
    from offboard.replay.check import ReplayError

    logs = _logs(args.log)
    if args.truth is not None and not args.truth.is_file():
        raise CliError("--truth", f"{args.truth}: no such file")
    if args.out.exists() and not args.out.is_dir():
        raise CliError("--out", f"{args.out} exists and is not a directory")
    try:
        for path in logs:
            read_log(path)
        if args.truth is not None:
            read_log(args.truth)
    except (ValueError, OSError) as exc:
        raise CliError("", str(exc)) from None
    from offboard.report.flight_report import AgentLogsError, make_report

    try:
        s = make_report(logs if len(logs) > 1 else logs[0], args.out, args.truth)
    except ReplayError as exc:
        raise CliError("", str(exc), EXIT_FAILURE) from None
    except AgentLogsError as exc:  # agents' logs that are not one flight's
        raise CliError("log", str(exc)) from None
    m = s["mission"]
    sep = s["min_separation_m"]
    print(f"report: {args.out}/index.html ({len(s['figures'])} figures, summary.json) in "
          f"{s['report_s']:.1f} s; {m['name']} ({m['planner']}): {m['result']}"
          + (f", least separation {sep['value']:.2f} m" if sep else ""))
    for d in s["damage"]:
        where = f"{logs[0]}: " if len(logs) == 1 else ""  # an agent's names its log
        print(f"offboard report: {where}damaged: {d}; reported up to it", file=sys.stderr)
    return EXIT_FAILURE if s["damage"] else 0


def _logs(given: list[Path]) -> list[Path]:
    """The logs ``given`` names: each a log, or a directory of agents' logs."""
    out: list[Path] = []
    for path in given:
        if path.is_dir():
            found = sorted(path.glob("*.mcap"))
            if not found:
                raise CliError("log", f"{path}: a directory with no .mcap log in it")
            out.extend(found)
        elif path.is_file():
            out.append(path)
        else:
            raise CliError("log", f"{path}: no such file")
    return out
