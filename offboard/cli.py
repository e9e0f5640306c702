"""``offboard``: the formation planner service.

    offboard fly MISSION.toml [--sitl | --lockstep] [--speed S] [--log PATH] [--no-live]
                 [--seed K] [--loss P] [--latency-ms L]
                 [--agents [--net-delay-ms D] [--net-jitter-ms J] [--net-loss P]]
    offboard agent MISSION.toml --vehicle NAME [--log PATH] [--speed S]
                   [--zenoh-config FILE | --listen PORT --peer PORT ...] [--json]
    offboard evaluate SUITE [--planners a,b] [--repeat K] [--out DIR] [--workers N]
    offboard replay LOG.mcap [--json | --check | --planner KIND [-o OUT] | --to URL [--rate R]
                    | --live [--port P] [--rate R]] [--set K=V ...]
    offboard report LOG.mcap [--truth TRUTH.mcap] -o DIR
    offboard plan MISSION.toml [-o PLAN.npz] [--verify | --verify-only] [--quiet]

Exit codes: 0 the mission succeeded; 1 it failed or was stopped (the reason is
printed, every vehicle was landed and disarmed); 2 the mission file is malformed
(no vehicle was touched).

This module is the entry point only: it assembles the parser from the commands' modules
in :mod:`offboard.commands` (each adds its own subcommand) and runs the one asked for,
reporting a :class:`~offboard.common.cliargs.CliError` as one line with its exit code.
"""

from __future__ import annotations

import os

# The service's matrices are small (3 x 3 to a few hundred): one BLAS thread per process
# keeps a tick's linear algebra from contending for the cores with itself, the
# simulator and the recorder (NSB at 100 vehicles: 1.49 against 1.78 ms median, p99 5.6
# against 8.0 ms, unpinned on 2 cores). Set before numpy loads; a user's setting stands.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import sys
from collections.abc import Callable

from offboard import __version__
from offboard.commands import agent, evaluate, fly, plan, replay, report
from offboard.common.cliargs import EXIT_BAD_INPUT, CliError, OneLineParser, fail

__all__ = ["main", "build_parser"]

# each command's parser and what runs it, in the order of the help's list
_COMMANDS: dict[str, tuple[Callable[[argparse._SubParsersAction], None],
                           Callable[[argparse.Namespace], int]]] = {
    "fly": (fly.add_parser, fly.fly_command),
    "agent": (agent.add_parser, agent.agent_command),
    "evaluate": (evaluate.add_parser, evaluate.evaluate_command),
    "replay": (replay.add_parser, replay.replay_command),
    "report": (report.add_parser, report.report_command),
    "plan": (plan.add_parser, plan.plan_command),
}


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="offboard", description="Offboard formation planner. Exit codes: "
                      "0 the mission succeeded; 1 it failed or was stopped (every vehicle "
                      "was landed and disarmed) or could not start; 2 bad input (no vehicle "
                      "was touched).")
    p.add_argument("--version", action="version", version=f"offboard {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    for add_parser, _run in _COMMANDS.values():
        add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    command = _COMMANDS.get(args.command)
    if command is None:
        return EXIT_BAD_INPUT
    try:
        return command[1](args)
    except CliError as exc:
        return fail("offboard", exc, exc.code)


if __name__ == "__main__":
    sys.exit(main())
