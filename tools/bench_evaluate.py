"""Evaluation throughput: simulated vehicle-seconds per wall second, with 1 worker and
with every core, and the time for the whole seed 004 suite x 4 planners.

    python tools/bench_evaluate.py [--suite config/suites/seed004] [--repeats 2]

Each measurement runs ``offboard evaluate``'s jobs in this process's pool (the same code
as the command), on the full suite with the suite's four planners, one repeat. The two
configurations are interleaved ``--repeats`` times and their medians printed, with the
speed-up of all cores over one: the baseline is the 1-worker run of the same session.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchlib import machine_line  # noqa: E402

from offboard.harness.evaluate import default_workers, evaluate, load_suite  # noqa: E402


def once(suite_dir: Path, workers: int) -> tuple[float, float, int]:
    suite = load_suite(suite_dir)
    t0 = time.perf_counter()
    rows = evaluate(suite, suite.planners, repeats=1, workers=workers)
    wall = time.perf_counter() - t0
    return wall, sum(r["vehicle_time_s"] for r in rows), len(rows)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", type=Path,
                   default=Path(__file__).resolve().parents[1] / "config" / "suites" / "seed004")
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    print(machine_line(("numpy", "scipy", "filterpy", "numba")))
    cores = default_workers()
    res: dict[int, list[tuple[float, float, int]]] = {1: [], cores: []}
    for _ in range(args.repeats):
        for w in (1, cores):
            res[w].append(once(args.suite, w))
    print("| workers | flights | wall (median) | vehicle-s per wall-s | speed-up |")
    print("|---:|---:|---:|---:|---:|")
    base = statistics.median(r[1] / r[0] for r in res[1])
    for w in (1, cores):
        wall = statistics.median(r[0] for r in res[w])
        rate = statistics.median(r[1] / r[0] for r in res[w])
        print(f"| {w} | {res[w][0][2]} | {wall:.1f} s | {rate:.0f} | {rate / base:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
