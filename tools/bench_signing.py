"""The cost of MAVLink 2 signing, on and off in the same run, interleaved.

Two figures, each measured ``--repeats`` times with signing off and on alternately
(so that the slow phases of a shared machine fall on both):

1. **Planner service**: the tick p99 of a 20-vehicle flight against the simulator at
   2x, as ``tools/bench_offboard.py --flight 20`` flies it (``--signing``: every link
   signed both ways, every frame in checked). The tick includes the parse and
   signature check of every frame received, and the signing of every setpoint sent.
2. **Simulator**: the real-time factor with full telemetry at 10 vehicles, as
   ``tools/bench_sitl.py --one 10`` measures it (a drain process on the other core
   receives every frame), but off and on alternate inside one child process, in
   ``--sim-pairs`` pairs of 5 s of vehicle time each: the machine's load swings the RTF
   by up to 2x between runs, which separate processes per case would mistake for
   signing. The figure is the median of the pairs' ratios.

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


def sim_ab(n: int, pairs: int, cpu: int | None, drain_cpu: int | None) -> dict:  # type: ignore[type-arg]
    """The ``--sim-ab N`` child: RTF with signing off and on, alternating, in this process."""
    import os

    import bench_sitl as b

    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    args = b.build_parser().parse_args([])
    ports = b._ports_of(args)
    b._hovering_sim(2, 0.1, check=False)  # compile the kernels outside the timed runs
    off, on = [], []
    with b.Drain(ports, n, drain_cpu) as drain:
        for k in range(pairs):
            for signing in ((False, True) if k % 2 == 0 else (True, False)):
                b.SIGNING_KEY = bytes(range(32)) if signing else None
                vs, wall, _rtf, _tx = b._telemetry_run(n, ports, 1.0, 5.0)
                (on if signing else off).append(vs / wall)
                drain.counts()
    return {"off": off, "on": on}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--vehicles-service", type=int, default=20)
    p.add_argument("--vehicles-sim", type=int, default=10)
    p.add_argument("--sim-pairs", type=int, default=6)
    p.add_argument("--sim-ab", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--cpu", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--drain-cpu", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.sim_ab is not None:
        print(json.dumps(sim_ab(args.sim_ab, args.sim_pairs, args.cpu, args.drain_cpu)))
        return 0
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
            print(f"run {rep + 1}/{args.repeats} signing {'on ' if signing else 'off'}: "
                  f"tick p99 {tick[signing][-1]:.2f} ms ({args.vehicles_service} vehicles)",
                  file=sys.stderr, flush=True)
    s = _child([sys.executable, str(Path(__file__).resolve()), "--sim-ab",
                str(args.vehicles_sim), "--sim-pairs", str(args.sim_pairs), *pin,
                *([] if other is None else ["--drain-cpu", str(other)])], 1800)
    rtf[False], rtf[True] = s["off"], s["on"]
    print(f"simulator, {args.vehicles_sim} vehicles, off: "
          f"{' '.join(f'{x:.1f}' for x in rtf[False])}; on: "
          f"{' '.join(f'{x:.1f}' for x in rtf[True])}", file=sys.stderr, flush=True)
    med = statistics.median
    t_off, t_on = med(tick[False]), med(tick[True])
    r_off, r_on = med(rtf[False]), med(rtf[True])
    cost_tick = t_on / t_off - 1.0
    cost_rtf = 1.0 - med([b / a for a, b in zip(rtf[False], rtf[True])])
    print(f"Signing cost, off and on interleaved in one run: tick p99 medians of "
          f"{args.repeats} flights each; simulator RTF medians of {args.sim_pairs} pairs in one "
          "process, cost = the median of the pairs' ratios\n")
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
