"""``offboard report LOG.mcap [--truth TRUTH.mcap] -o DIR``.

A recorded flight's figures (PNG), ``index.html`` and ``summary.json``
(:mod:`offboard.report.flight_report`), with the simulator's truth log beside it if
given. Exit codes: 0 reported; 1 the log is damaged (reported up to the damage) or could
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
    rep.add_argument("log", type=Path, help="flight log (MCAP), closed, cut or damaged")
    rep.add_argument("--truth", type=Path, default=None,
                     help="the simulator's truth log: true collisions and clearances too")
    rep.add_argument("-o", "--out", type=Path, required=True, help="output directory")


def report_command(args: argparse.Namespace) -> int:
    from offboard.recording.reader import read_log
    from offboard.replay.check import ReplayError

    for what, path in (("log", args.log), ("--truth", args.truth)):
        if path is not None and not path.is_file():
            raise CliError(what, f"{path}: no such file")
    if args.out.exists() and not args.out.is_dir():
        raise CliError("--out", f"{args.out} exists and is not a directory")
    try:
        read_log(args.log)
        if args.truth is not None:
            read_log(args.truth)
    except (ValueError, OSError) as exc:
        raise CliError("", str(exc)) from None
    from offboard.report.flight_report import make_report

    try:
        s = make_report(args.log, args.out, args.truth)
    except ReplayError as exc:
        raise CliError("", str(exc), EXIT_FAILURE) from None
    m = s["mission"]
    sep = s["min_separation_m"]
    print(f"report: {args.out}/index.html ({len(s['figures'])} figures, summary.json) in "
          f"{s['report_s']:.1f} s; {m['name']} ({m['planner']}): {m['result']}"
          + (f", least separation {sep['value']:.2f} m" if sep else ""))
    for d in s["damage"]:
        print(f"offboard report: {args.log}: damaged: {d}; reported up to it", file=sys.stderr)
    return EXIT_FAILURE if s["damage"] else 0
