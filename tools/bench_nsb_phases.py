"""NsbPlanner.plan on the bench mission, timed by phase: the formation gathering after a
reset, and the flight after it.

``tools/bench_offboard.py --nsb N`` times ``plan()`` on one mission run: vehicles on the
border of a grid 4 m apart flying into a polygon formation 3 m apart, restarted every
``--nsb-episode`` ticks. Its p99 comes from the gathering: every neighbour pair closes
from 4 to 3 m under its closing-speed limit, so the pair rows that bind tie the whole
fleet (at 100 vehicles about 200 of the 1000 rows considered, some 50 of them changing
at each tick). This script flies the same states (the same mission, the same kinematic
vehicles, the same seeded noise) and reports, separately for the first ``--gather`` ticks
after each reset and for the ticks after them, the median and p99 of ``plan()`` and the
median and largest number of pair rows on; one JSON line per size.

Run from the repository root, pinned like the benchmark's child::

    python tools/bench_nsb_phases.py --sizes 4,20,100 --cpu 0
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_offboard  # noqa: E402
from benchlib import sizes_type  # noqa: E402


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * (len(ordered) - 1)))]


def measure(n: int, calls: int, episode: int, gather: int) -> dict[str, float | int]:
    import numpy as np

    from offboard.domain import FleetState
    from offboard.estimation import DeclaredWorld
    from offboard.fleet import mission_world
    from offboard.mission import parse_mission
    from offboard.service import build_planner

    text = bench_offboard.mission_toml(n, 40540, 20.0 if n >= bench_offboard.LARGE_N else 120.0,
                                       3.0)
    mission = parse_mission(tomllib.loads(text), f"<bench {n}>", text)
    planner = build_planner(mission)
    names = tuple(v.name for v in mission.vehicles)
    active = np.ones(n, dtype=bool)
    yaw = np.zeros(n)
    fleet0 = FleetState(0.0, names, np.zeros((n, 3)), np.zeros((n, 3)), yaw, active)
    world = DeclaredWorld(mission_world(mission), mission.known_obstacles).world(0.0, fleet0)
    spawn = np.array([v.spawn_ned_m for v in mission.vehicles], dtype=float)
    spawn[:, 2] = -mission.takeoff_alt_m
    rng = np.random.default_rng(0)
    dt = 1.0 / mission.planner.rate_hz
    gathering: list[tuple[float, int]] = []
    flying: list[tuple[float, int]] = []
    pos, vel, t = spawn.copy(), np.zeros((n, 3)), 0.0
    for k in range(calls + 10):
        if k % episode == 0:  # as the benchmark's child: a new mission phase from the grid
            pos = spawn + rng.normal(0.0, 0.05, spawn.shape)
            vel, t = np.zeros((n, 3)), 0.0
            planner.reset(FleetState(t, names, pos.copy(), vel.copy(), yaw, active), world)
        fleet = FleetState(t, names, pos + rng.normal(0.0, 0.02, pos.shape), vel.copy(), yaw,
                           active)
        t0 = time.perf_counter()
        sp = planner.plan(t, fleet, world)
        el_ms = (time.perf_counter() - t0) * 1e3
        if k >= 10:
            (gathering if k % episode < gather else flying).append(
                (el_ms, int(sp.diagnostics.get("pair_rows", 0))))
        vel = vel + (sp.vel_ned_m_s - vel) * min(1.0, dt / 0.3)
        pos = pos + vel * dt
        t += dt
    out: dict[str, float | int] = {"n": n}
    for name, rows in (("gathering", gathering), ("flying", flying)):
        if not rows:
            continue
        ms = [r[0] for r in rows]
        on = [r[1] for r in rows]
        out.update({f"{name}_calls": len(rows), f"{name}_median_ms": statistics.median(ms),
                    f"{name}_p99_ms": _pct(ms, 0.99),
                    f"{name}_median_rows_on": statistics.median(on),
                    f"{name}_max_rows_on": max(on)})
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=sizes_type(1, "4,20,100"), default=[4, 20, 100])
    p.add_argument("--calls", type=int, default=500, help="timed calls (after 10 untimed)")
    p.add_argument("--episode", type=int, default=500, help="ticks between resets")
    p.add_argument("--gather", type=int, default=80,
                   help="ticks after a reset counted as the gathering")
    p.add_argument("--cpu", type=int, default=None, help="pin to this CPU")
    args = p.parse_args(argv)
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    for n in args.sizes:
        print(json.dumps(measure(n, args.calls, args.episode, args.gather)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
