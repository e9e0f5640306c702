"""``offboard evaluate SUITE [--planners a,b] [--repeat K] [--out DIR] [--workers N]``.

Flies every mission of a suite with every planner in lockstep and scores the flights on
the simulator's truth (:mod:`offboard.harness.evaluate`, loaded only by this command),
with a progress bar on stderr, the table of the scores on stdout, and ``results.json``
and ``results.png`` written to ``--out``. Every input and every mission is checked
before the first flight. Exit codes: 0 evaluated (whatever the scores); 1 the jobs could
not be run (an OS error, or a Dask scheduler out of reach); 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from offboard.commands.fly import without_safety_filter
from offboard.common.cliargs import EXIT_FAILURE, CliError, check_output_file, natural

__all__ = ["add_parser", "evaluate_command"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser("evaluate", help="fly every mission of a suite with every planner "
                                         "(lockstep) and score them on the simulator's truth")
    ev.add_argument("suite", type=Path, help="a directory of mission files (and suite.toml)")
    ev.add_argument("--planners", default=None,
                    help="comma-separated planner kinds (default: the suite's, else nsb)")
    ev.add_argument("--repeat", type=natural, default=1,
                    help="repeats per mission and planner, each with another sensor-noise seed")
    ev.add_argument("--out", type=Path, default=Path("eval"),
                    help="where results.json and results.png go (default: eval/)")
    ev.add_argument("--workers", type=natural, default=1,
                    help="parallel processes on this machine (default 1)")
    ev.add_argument("--dask", default=None, metavar="ADDRESS",
                    help="run the jobs on this Dask distributed scheduler instead")
    ev.add_argument("--no-safety-filter", action="store_true",
                    help="every flight without the safety filter")
    ev.add_argument("--summary", action="store_true",
                    help="also print the per-planner table of the truth scores")
    ev.add_argument("--fast", action="store_true",
                    help="the suite's fast form (suite.toml [fast]), as CI runs it")
    ev.add_argument("--truth-logs", type=Path, default=None, metavar="DIR",
                    help="also write each flight's simulator truth log into DIR, as "
                         "MISSION.PLANNER.REPEAT.truth.mcap")


def evaluate_command(args: argparse.Namespace) -> int:
    from offboard.common.config import ConfigError
    from offboard.planning import registry

    if args.repeat < 1:
        raise CliError("--repeat", "must be >= 1")
    if args.workers < 1:
        raise CliError("--workers", "must be >= 1")
    if args.dask is not None and args.workers != 1:
        raise CliError("--workers", "goes with a local run, not with --dask")
    check_output_file(args.out / "results.json", "--out")
    from offboard.harness import evaluate as ev  # loads the simulator: only this command

    try:
        suite = ev.load_suite(args.suite)
    except ConfigError as exc:
        raise CliError("", str(exc)) from None
    if args.no_safety_filter:
        import dataclasses

        suite = dataclasses.replace(suite, missions=tuple(
            (name, src, without_safety_filter(text)) for name, src, text in suite.missions))
    planners = (tuple(p.strip() for p in args.planners.split(",") if p.strip())
                if args.planners else suite.planners)
    known = set(registry.kinds())
    for p in planners:
        if p not in known:
            raise CliError("--planners", f"unknown planner {p!r} (known: {', '.join(sorted(known))})")
    if not planners:
        raise CliError("--planners", "names no planner")
    n_jobs = len(ev.jobs_for(suite, planners, args.repeat, args.fast))
    for _name, src, text in suite.missions:  # every mission parses, before anything flies
        try:
            ev.check_mission(src, text)
        except ConfigError as exc:
            raise CliError("", str(exc)) from None
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    console = Console(stderr=True)
    t0 = time.monotonic()
    with Progress(TextColumn("[bold]evaluate[/] {task.description}"), BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), console=console,
                  transient=False) as bar:
        task = bar.add_task(f"{suite.name}: {n_jobs} flights", total=n_jobs)

        def progress(k: int, total: int, row: dict[str, object]) -> None:
            bar.update(task, completed=k,
                       description=f"{suite.name}: {row['mission']} / {row['planner']}")

        try:
            rows = ev.evaluate(suite, planners, args.repeat, args.workers, args.dask,
                               args.fast, progress, args.truth_logs)
        except OSError as exc:
            raise CliError("--dask" if args.dask else "", str(exc), EXIT_FAILURE) from None
    wall = time.monotonic() - t0
    table = Table(title=f"{suite.name}: {len({r['mission'] for r in rows})} missions, "
                        f"{args.repeat} repeat(s), {wall:.0f} s")
    table.add_column("criterion", no_wrap=True)
    for p in planners:
        table.add_column(p, justify="right")
    for label, cells in ev.table_rows(rows, planners):
        table.add_row(label, *cells)
    # wide enough for one column per planner when stdout is a file or a pipe
    Console(width=None if sys.stdout.isatty() else 48 + 13 * len(planners)).print(table)
    vehicle_s = sum(r["vehicle_time_s"] for r in rows)
    meta = {"suite": suite.name, "planners": list(planners), "repeats": args.repeat,
            "fast": args.fast, "workers": args.workers, "dask": args.dask,
            "wall_s": round(wall, 2), "vehicle_s": round(vehicle_s, 1)}
    if args.no_safety_filter:
        meta["safety_filter"] = False
    res, png = ev.write_results(rows, args.out, planners, meta)
    if args.summary:
        print(ev.summary_table(rows, planners), end="")
    print(f"offboard: {len(rows)} flights, {vehicle_s:.0f} vehicle-s in {wall:.0f} s "
          f"({vehicle_s / max(wall, 1e-9):.0f} vehicle-s per s); {res}, {png}")
    return 0
