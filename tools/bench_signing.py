"""The cost of MAVLink 2 signing, on and off in the same run, interleaved.

Two figures, each measured ``--repeats`` times with signing off and on alternately
(so that the slow phases of a shared machine fall on both):

1. **Planner service**: the tick p99 of a 20-vehicle flight against the simulator at
   2x, as ``tools/bench_offboard.py --flight 20`` flies it (``--signing``: every link
   signed both ways, every frame in checked). The tick includes the parse and
   signature check of every frame received, and the signing of every setpoint sent.
2. **Simulator**: the real-time factor with full telemetry at 10 vehicles, as
   ``tools/bench_sitl.py --one 10`` measures it (``--signing``: every frame signed).

Target: signing costs under 10 % on each (the ratio on / off of the medians).

Run from the repository root::

    python tools/bench_signing.py                 # 3 repeats, about 5 minutes
    python tools/bench_signing.py --repeats 5
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from benchlib import machine_line, service_env, two_cpus

HERE = Path(__file__).resolve().parent
TARGET = 0.10


def _child(cmd: list[str], timeout_s: float) -> dict:  # type: ignore[type-arg]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=service_env())
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode != 0 or not lines:
        raise SystemExit(f"bench_signing: child failed ({r.returncode}): {' '.join(cmd)}\n"
                         f"{r.stderr[-3000:]}")
    return dict(json.loads(lines[-1]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--vehicles-service", type=int, default=20)
    p.add_argument("--vehicles-sim", type=int, default=10)
    args = p.parse_args(argv)
    cpu, other = two_cpus()
    pin = [] if cpu is None else ["--cpu", str(cpu)]
    tick: dict[bool, list[float]] = {False: [], True: []}
    rtf: dict[bool, list[float]] = {False: [], True: []}
    for rep in range(args.repeats):
        for signing in (False, True):
            flag = ["--signing"] if signing else []
            f = _child([sys.executable, str(HERE / "bench_offboard.py"), "--flight",
                        str(args.vehicles_service), "--speed", "2", *pin,
                        *([] if other is None else ["--sim-cpu", str(other)]), *flag], 900)
            if not f["success"]:
                raise SystemExit(f"bench_signing: the flight failed: {f['reason']}")
            tick[signing].append(f["tick_p99_ms"])
            s = _child([sys.executable, str(HERE / "bench_sitl.py"), "--one",
                        str(args.vehicles_sim), "--tracemalloc-duration", "0", *pin,
                        *([] if other is None else ["--drain-cpu", str(other)]), *flag], 900)
            rtf[signing].append(s["telemetry_rtf"])
            print(f"run {rep + 1}/{args.repeats} signing {'on ' if signing else 'off'}: "
                  f"tick p99 {tick[signing][-1]:.2f} ms ({args.vehicles_service} vehicles), "
                  f"simulator {rtf[signing][-1]:.2f}x ({args.vehicles_sim} vehicles)",
                  file=sys.stderr, flush=True)
    med = statistics.median
    t_off, t_on = med(tick[False]), med(tick[True])
    r_off, r_on = med(rtf[False]), med(rtf[True])
    cost_tick = t_on / t_off - 1.0
    cost_rtf = 1.0 - r_on / r_off
    print(f"Signing cost, medians of {args.repeats}, off and on interleaved in one run\n")
    print("| figure | signing off | signing on | cost | target |")
    print("|---|---:|---:|---:|---|")
    print(f"| planner tick p99, {args.vehicles_service} vehicles, 2x | {t_off:.2f} ms | "
          f"{t_on:.2f} ms | {100 * cost_tick:+.1f} % | < 10 %: "
          f"{'PASS' if cost_tick < TARGET else 'FAIL'} |")
    print(f"| simulator real-time factor, {args.vehicles_sim} vehicles | {r_off:.2f}x | "
          f"{r_on:.2f}x | {100 * cost_rtf:+.1f} % | < 10 %: "
          f"{'PASS' if cost_rtf < TARGET else 'FAIL'} |")
    print(f"\n{machine_line(('numpy', 'pymavlink'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
