"""Benchmark of one agent per vehicle (``fly --agents``) on random swaps, in lockstep.

    python tools/bench_agents.py [--swaps 100] [--sizes 6-25] [--delays-ms 0,50,100,300]
                                 [--losses 0,0.1,0.3] [--planners dmpc,nsb] [--workers 2]

Each swap is drawn from ``--seed``: N vehicles (uniform in ``--sizes``) on a circle whose
radius leaves 6 m between neighbours (10 m at least), turned by a random angle, each
start moved by up to 1 m, each flying to the point opposite its start. Every swap is
flown with every planner at every delay and loss (the in-memory network's seeded model;
the agents allow for the delay: ``delay_budget_s`` is the delay, 0.1 s at least) and
judged on the simulator's truth: collision-free (no contact, no pair closer than 0.9
``d_safe_vehicle_m``) and complete (every agent's mission succeeded: every vehicle at its
goal, landed). Printed as markdown: the rates per planner, delay and loss, with the
anchor (RMADER: 100 % collision-free at 300 ms, 10 agents, in simulation) and the
target (100 %, completion at least 95 %); the agents' decision time at six neighbours
(dmpc: one decision of one agent, its QP solves, median and p99 from the flights'
diagnostics); the messages and bytes each agent sends per second.
"""

from __future__ import annotations

import argparse
import math
import random
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tools.benchlib import machine_line  # noqa: E402

RMADER_ANCHOR = "RMADER: 100 % collision-free at 300 ms delay (10 agents, simulation)"
PLANNER_BLOCK = {"nsb": '[planner]\nkind = "nsb"\nrate_hz = 25\n',
                 "dmpc": '[planner]\nkind = "dmpc"\nrate_hz = 20\n'}


def swap_text(n: int, rng: random.Random, planner: str) -> str:
    """A random swap of ``n`` vehicles (see the module's text), as a mission file."""
    radius = max(10.0, 6.0 / (2.0 * math.sin(math.pi / n)))
    turn = rng.uniform(0.0, 2.0 * math.pi)
    lines = ["[mission]", f'name = "swap_{n}"',
             "origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }",
             "takeoff_alt_m = 5.0", f"time_limit_s = {60.0 + radius:.0f}.0",
             'log_path = "logs/bench_agents.mcap"', ""]
    for i in range(n):
        a = turn + 2.0 * math.pi * i / n
        x, y = radius * math.cos(a), radius * math.sin(a)
        r, b = rng.uniform(0.0, 1.0), rng.uniform(0.0, 2.0 * math.pi)
        sx, sy = x + r * math.cos(b), y + r * math.sin(b)
        lines += ["[[vehicles]]", f'name = "uav{i + 1}"',
                  f"spawn_ned_m = [{sx:.3f}, {sy:.3f}, 0.0]",
                  f"goal_ned_m = [{-x:.3f}, {-y:.3f}, -5.0]"]
    lines += ["", "[goal]", "radius_m = 1.0", "hold_s = 2.0", "", PLANNER_BLOCK[planner],
              "[safety]", "v_max_m_s = 5.0", "d_safe_obstacle_m = 3.0",
              "d_safe_vehicle_m = 2.5", "min_separation_m = 2.25", "", "[sim]",
              'airframe = "seed002_1p4kg"', ""]
    return "\n".join(lines)


def fly_one(job: tuple[int, int, str, float, float, int]) -> dict[str, Any]:
    """One swap flown by agents, judged on the truth."""
    from offboard.agents.bus import LinkModel
    from offboard.harness.agents import fly_agents_lockstep
    from offboard.mission import load_mission
    from tests.integration.truthlog import read_truth

    swap, n, planner, delay_s, loss, seed = job
    rng = random.Random(seed * 1_000_003 + swap)
    text = swap_text(n, rng, planner)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "swap.toml"
        path.write_text(text)
        mission = load_mission(path)
        truth_path = Path(tmp) / "truth.mcap"
        w0 = time.perf_counter()
        try:
            flight = fly_agents_lockstep(
                mission, None, seed=seed + swap,
                network=LinkModel(delay_s=delay_s, loss=loss, seed=seed + swap),
                truth_path=truth_path)
        except Exception as exc:  # a crash is a failed flight, said
            return {"swap": swap, "n": n, "planner": planner, "delay_s": delay_s,
                    "loss": loss, "safe": False, "complete": False,
                    "error": f"{type(exc).__name__}: {exc}"}
        wall = time.perf_counter() - w0
        truth = read_truth(truth_path)
        d_min = truth.min_separation_m()
        safe = not truth.collisions and d_min >= 0.9 * mission.safety.d_safe_vehicle_m
        solve_ms = [x * 1e3 for r in flight.results.values() for x in r.plan_compute_s
                    if math.isfinite(x)]
        return {"swap": swap, "n": n, "planner": planner, "delay_s": delay_s, "loss": loss,
                "safe": bool(safe), "complete": bool(flight.result.success),
                "min_sep_m": d_min, "wall_s": wall, "vehicle_s": flight.vehicle_time_s,
                "messages": flight.messages, "reason": flight.result.reason[:200],
                "decision_ms": flight.decision_ms, "tick_ms": solve_ms[:2000]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--swaps", type=int, default=100)
    ap.add_argument("--sizes", default="6-25", help="N range, inclusive: A-B")
    ap.add_argument("--delays-ms", default="0,50,100,300")
    ap.add_argument("--losses", default="0,0.1,0.3")
    ap.add_argument("--planners", default="dmpc,nsb")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    lo, hi = (int(x) for x in args.sizes.split("-"))
    delays = [float(x) / 1000.0 for x in args.delays_ms.split(",")]
    losses = [float(x) for x in args.losses.split(",")]
    planners = args.planners.split(",")
    size_rng = random.Random(args.seed)
    sizes = [size_rng.randint(lo, hi) for _ in range(args.swaps)]
    jobs = [(k, sizes[k], p, d, q, args.seed) for k in range(args.swaps)
            for p in planners for d in delays for q in losses]
    print(machine_line(("numpy", "osqp", "eclipse-zenoh")))
    print(f"\n{args.swaps} random swaps of {lo}-{hi} vehicles (seed {args.seed}), "
          f"{len(jobs)} flights, {args.workers} workers\n")
    w0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(fly_one, jobs))
    print(f"wall time {time.perf_counter() - w0:.0f} s\n")
    print("| planner | delay | loss | flights | collision-free | complete | least separation |")
    print("|---|---|---|---|---|---|---|")
    for p in planners:
        for d in delays:
            for q in losses:
                sel = [r for r in rows if r["planner"] == p and r["delay_s"] == d
                       and r["loss"] == q]
                safe = sum(r["safe"] for r in sel)
                done = sum(r["complete"] for r in sel)
                seps = [r["min_sep_m"] for r in sel if "min_sep_m" in r]
                print(f"| {p} | {d * 1e3:.0f} ms | {q * 100:.0f} % | {len(sel)} | "
                      f"{100.0 * safe / len(sel):.0f} % | {100.0 * done / len(sel):.0f} % | "
                      f"{min(seps):.2f} m |" if seps else "| - |")
    print(f"\nanchor: {RMADER_ANCHOR}; target: 100 % collision-free, complete >= 95 %")
    # messages per agent per second of vehicle time, per planner
    for p in planners:
        rates, byte_rates = [], []
        for r in rows:
            if r["planner"] == p and "messages" in r and r["vehicle_s"] > 0:
                for m in r["messages"].values():
                    rates.append(m["sent"] / r["vehicle_s"])
                    byte_rates.append(m["sent_bytes"] / r["vehicle_s"])
        if rates:
            print(f"\n{p}: sent per agent, median {statistics.median(rates):.0f} messages/s, "
                  f"{statistics.median(byte_rates) / 1e3:.1f} kB/s (over the flight, "
                  "take-off to landing)")
    for n in sorted({r["n"] for r in rows}):
        dec = [x for r in rows if r.get("planner") == "dmpc" and r["n"] == n
               for x in r.get("decision_ms", [])]
        if dec:
            print(f"dmpc agent decision, {n} vehicles ({min(n - 1, 8)} neighbours in its QP "
                  f"at most): median {statistics.median(dec):.2f} ms, "
                  f"p99 {float(np.percentile(dec, 99)):.2f} ms over {len(dec)} decisions "
                  "(target: median 5 ms at six neighbours)")
    failed = [r for r in rows if not (r["safe"] and r["complete"])]
    for r in failed[:20]:
        print(f"- swap {r['swap']} ({r['n']} vehicles), {r['planner']}, "
              f"{r['delay_s'] * 1e3:.0f} ms, {r['loss'] * 100:.0f} %: "
              f"{r.get('error') or r.get('reason')}"
              + (f" (least separation {r['min_sep_m']:.2f} m)" if "min_sep_m" in r else ""))


if __name__ == "__main__":
    main()
