"""Benchmark of lockstep flights: the planner service and the simulator in one process.

For each fleet size (``--sizes``, default 4,20,100) it flies the generated mission of
``tools/bench_offboard.py`` (vehicles on a grid border, a polygon formation 40 m north
past two spheres; 20 s of mission time from 50 vehicles on, so the mission phase ends by
its time limit and the fleet lands everyone) with ``offboard.harness.lockstep.fly_lockstep``,
no flight log, and reports the throughput in vehicle-seconds of simulated flight per wall
second (N x vehicle time / wall time) and the real-time factor. It also flies seed 002's
mission (``config/missions/seed002_tetrahedron.toml``), whose target is 20x real time.

The baseline, from the same run and the same process kind: the simulator alone (physics,
autopilots and MAVLink endpoint on the in-memory network, no service), with the same
vehicles armed and hovering for the same vehicle time. The difference is what the service
(links, fleet, guard, planner) costs.

Each case runs in a fresh child process pinned to one CPU; the parent prints medians over
``--repeats`` (default 3) as markdown, with the machine line.

    python tools/bench_lockstep.py                 # ~2 minutes on a 2-CPU machine
    python tools/bench_lockstep.py --sizes 20 --repeats 5
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from bench_offboard import mission_toml
from benchlib import machine_line, service_env, sizes_type, two_cpus

REPO = Path(__file__).resolve().parents[1]
SEED002 = REPO / "config" / "missions" / "seed002_tetrahedron.toml"
TARGET_SEED002_RTF = 20.0
LARGE_N = 50


@dataclass
class Run:
    case: str  # "flight N", "seed002", "sim N"
    n: int
    vehicle_time_s: float
    wall_s: float
    cpu_s: float
    success: bool
    reason: str
    mission_time_s: float

    @property
    def rtf(self) -> float:
        return self.vehicle_time_s / self.wall_s

    @property
    def vehicle_s_per_s(self) -> float:
        return self.n * self.rtf


def _pin(cpu: int | None) -> None:
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})


def fly(path: Path, cpu: int | None) -> Run:
    """One lockstep flight of the mission at ``path`` (the child)."""
    _pin(cpu)
    from offboard.harness.lockstep import fly_lockstep
    from offboard.mission import load_mission
    from offboard.service import tune_for_latency

    mission = load_mission(path)
    tune_for_latency()
    c0 = time.process_time()
    flight = fly_lockstep(mission, None)
    cpu_s = time.process_time() - c0
    r = flight.result
    return Run("", len(mission.vehicles), flight.vehicle_time_s, flight.wall_s, cpu_s,
               r.success, r.reason, r.mission_phase_s)


def sim_alone(path: Path, vehicle_time_s: float, cpu: int | None) -> Run:
    """The simulator and its endpoint alone, vehicles hovering (the baseline child)."""
    _pin(cpu)
    from offboard.harness.lockstep import IO_PERIOD_S
    from offboard.harness.memory import MemoryNetwork
    from sitl_sim.core import Simulation
    from sitl_sim.endpoint import MavlinkEndpoint, PortConfig
    from sitl_sim.scenario import load_scenario

    sim = Simulation(load_scenario(path))
    net = MemoryNetwork()
    ep = MavlinkEndpoint(sim, PortConfig(gcs_port=None), port_factory=net.bind)
    ep.open()
    for ap in sim.autopilots:
        ap.arm(True)
        ap.takeoff(math.nan, sim.origin.alt_m)
    chunk = max(1, round(IO_PERIOD_S / sim.dt_s))
    steps = int(round(vehicle_time_s / (chunk * sim.dt_s)))
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        ep.poll(0.0)
        sim.step(chunk)
        ep.emit_due()
    wall, cpu_s = time.perf_counter() - w0, time.process_time() - c0
    ep.close()
    return Run("", sim.n, sim.t_s, wall, cpu_s, True, "", math.nan)


def _child(args: argparse.Namespace) -> dict[str, Any]:
    if args.seed002:
        run = fly(SEED002, args.cpu)
        run.case = "seed002"
        return asdict(run)
    n = args.n
    with tempfile.TemporaryDirectory(prefix="bench_lockstep_") as tmp:
        path = Path(tmp) / f"bench_{n}.toml"
        path.write_text(mission_toml(n, 40540, 60.0 if n < LARGE_N else 20.0, 3.0))
        if args.sim_alone is not None:
            run = sim_alone(path, args.sim_alone, args.cpu)
            run.case = f"sim {n}"
        else:
            run = fly(path, args.cpu)
            run.case = f"flight {n}"
    return asdict(run)


def _run(cmd: list[str]) -> Run:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, env=service_env())
    if r.returncode != 0:
        raise SystemExit(f"bench_lockstep: child failed: {' '.join(cmd)}\n{r.stderr[-3000:]}")
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("{")][-1]
    return Run(**json.loads(line))


def _med(vals: list[float]) -> float:
    return statistics.median(vals) if vals else math.nan


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    p.add_argument("--sizes", type=sizes_type(2, "4,20,100"), default=[4, 20, 100])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--n", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--seed002", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--sim-alone", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--cpu", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.n is not None or args.seed002:
        print(json.dumps(_child(args)), flush=True)
        return 0
    cpu, _ = two_cpus()
    me = [sys.executable, str(Path(__file__).resolve())]
    pin = ["--cpu", str(cpu)] if cpu is not None else []
    flights: dict[int, list[Run]] = {n: [] for n in args.sizes}
    sims: dict[int, list[Run]] = {n: [] for n in args.sizes}
    seed: list[Run] = []
    t0 = time.monotonic()
    for rep in range(args.repeats):
        seed.append(_run([*me, "--seed002", *pin]))
        print(f"bench_lockstep: seed002 run {rep + 1}: {seed[-1].rtf:.1f}x "
              f"[{time.monotonic() - t0:.0f} s]", file=sys.stderr, flush=True)
        for n in args.sizes:
            f = _run([*me, "--n", str(n), *pin])
            flights[n].append(f)
            s = _run([*me, "--n", str(n), "--sim-alone", f"{f.vehicle_time_s:.2f}", *pin])
            sims[n].append(s)
            print(f"bench_lockstep: n={n} run {rep + 1}: flight {f.rtf:.1f}x, simulator alone "
                  f"{s.rtf:.1f}x [{time.monotonic() - t0:.0f} s]", file=sys.stderr, flush=True)
    out = [f"### Lockstep flights: medians of {args.repeats} runs, one core", "",
           "| case | vehicles | vehicle time s | wall s | real-time factor | vehicle-s per s "
           "| CPU RTF | simulator alone, RTF | service share of wall | outcome |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    rtf = _med([r.rtf for r in seed])
    out.append(f"| seed 002 (target >= {TARGET_SEED002_RTF:g}x: "
               f"{'PASS' if rtf >= TARGET_SEED002_RTF else 'FAIL'}) | {seed[0].n} "
               f"| {_med([r.vehicle_time_s for r in seed]):.1f} "
               f"| {_med([r.wall_s for r in seed]):.2f} | **{rtf:.1f}x** "
               f"| {_med([r.vehicle_s_per_s for r in seed]):.0f} "
               f"| {_med([r.vehicle_time_s / r.cpu_s for r in seed]):.1f}x | | "
               f"| {'success' if all(r.success for r in seed) else seed[0].reason} |")
    for n in args.sizes:
        fs, ss = flights[n], sims[n]
        f_rtf, s_rtf = _med([r.rtf for r in fs]), _med([r.rtf for r in ss])
        share = 1.0 - f_rtf / s_rtf if s_rtf > 0 else math.nan
        outcome = ("success" if all(r.success for r in fs) else
                   "; ".join(sorted({r.reason.split(':')[0] for r in fs})))
        out.append(f"| generated mission | {n} | {_med([r.vehicle_time_s for r in fs]):.1f} "
                   f"| {_med([r.wall_s for r in fs]):.2f} | {f_rtf:.1f}x "
                   f"| **{_med([r.vehicle_s_per_s for r in fs]):.0f}** "
                   f"| {_med([r.vehicle_time_s / r.cpu_s for r in fs]):.1f}x | {s_rtf:.1f}x "
                   f"| {100 * share:.0f} % | {outcome} |")
    out += ["", "Vehicle-s per s = vehicles x vehicle time / wall time. CPU RTF = vehicle "
            "time / CPU time of the process (the planner's thread included). Simulator alone: "
            "the same vehicles hovering for the same vehicle time, no service. From "
            f"{LARGE_N} vehicles the mission phase ends at its 20 s time limit by design.",
            machine_line(("numpy", "numba", "pymavlink"))]
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
