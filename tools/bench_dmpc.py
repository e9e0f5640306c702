"""Benchmark of the distributed MPC (seed 000) beside its baselines, from one run.

    python tools/bench_dmpc.py [--repeat 3] [--sizes 10,12,25,50]

1. Seed 000's flight in its linear model (``tools/reproduce_seed000.py``'s, with each
   vehicle's QP in the sparse form on OSQP, the live planner's), distributed,
   centralised and as NLPs: the total solve time of the whole flight, the seed's figure for it
   (Table 1: about 2.6 s per UAV distributed, 6.532 s centralised), the QP calls against
   OSQP's own solve time (the Python overhead of each QP), medians over ``--repeat``.
2. The scaling missions (``config/missions/swap_N.toml``: N vehicles exchange places
   through a common centre) flown in lockstep with dmpc and, as the baseline, with NSB
   (the same mission, ``[planner] kind = "nsb"``): the outcome from the simulator's
   truth (collisions, least separation against d_safe_vehicle_m, the goal), the mission
   time, and the planner's tick (plan() alone: median and p99); for dmpc, the compute of
   a decision (median and largest), which runs off the tick (in lockstep the harness
   waits for it when it is due), and OSQP's own share of it. Sizes with no committed
   mission (12) are the generator's.

Distributed, centralised (one QP over the fleet, ``offboard/planning/dmpc/central.py``)
and the circular-constraint NLP on IPOPT through CasADi (``nlp.py``, Table 2) side by
side, on the same flight.
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from offboard.harness.lockstep import fly_lockstep  # noqa: E402
from offboard.mission import load_mission  # noqa: E402
from offboard.planning.dmpc import seed000  # noqa: E402
from offboard.service import build_planner  # noqa: E402
from tests.integration.truthlog import read_truth  # noqa: E402
from tools.benchlib import machine_line  # noqa: E402

SEED_TABLE1_DISTRIBUTED_PER_UAV_S = 2.6
SEED_TABLE1_CENTRALISED_S = 6.532
SEED_TABLE2_QP_S, SEED_TABLE2_NLP_S = 2.608, 4.174


def seed_flight(repeat: int) -> None:
    med = statistics.median
    figures = {}
    variants = (("distributed", {}, False), ("centralised", {}, True),
                ("distributed NLP", {"solver": "nlp"}, False))
    for name, kw, central in variants:
        totals, solver, calls, per_qp, per_solver, solves = [], [], [], [], [], []
        for _ in range(repeat):
            r = seed000.fly(seed000.settings(**kw), centralised=central)
            t = r["timing"]
            totals.append(t["total_s"])
            solver.append(t["osqp_solve_s"])
            calls.append(t["qp_wall_s"])
            per_qp.append(t["qp_wall_s"] / t["qp_solves"])
            per_solver.append(t["osqp_solve_s"] / t["qp_solves"])
            solves.append(t["qp_solves"])
        figures[name] = (med(totals), med(solver), med(calls), med(per_qp), med(per_solver),
                         med(solves), r["min_separation_m"], r["J_nash"])
    print("seed 000, linear model, 3 UAVs, the whole 20 s flight (median of "
          f"{repeat}):")
    for name, _kw, _c in variants:
        tot, own, cal, pq, po, nq, sep, j = figures[name]
        print(f"  {name} (this): {tot:.3f} s total, the solver's own {own:.3f} s, the calls "
              f"{cal:.3f} s, {nq:.0f} solves of {pq * 1e3:.2f} ms a call against the "
              f"solver's own {po * 1e3:.2f} ms ({pq / po:.2f}x: the Python around each); "
              f"least separation {sep:.2f} m, J {j:.1f}")
    dist = figures["distributed"][0]
    print(f"  seed 000 Table 1:   ~{3 * SEED_TABLE1_DISTRIBUTED_PER_UAV_S:.1f} s distributed "
          f"(~{SEED_TABLE1_DISTRIBUTED_PER_UAV_S} s per UAV), {SEED_TABLE1_CENTRALISED_S} s "
          f"centralised; here distributed {3 * SEED_TABLE1_DISTRIBUTED_PER_UAV_S / dist:.1f}x "
          f"faster than the seed's, centralised / distributed "
          f"{figures['centralised'][0] / dist:.2f}; target < 0.3 s: "
          f"{'PASS' if dist < 0.3 else 'FAIL'}")
    ratio = figures["distributed NLP"][0] / dist
    print(f"  seed 000 Table 2:   QP {SEED_TABLE2_QP_S} s, NLP {SEED_TABLE2_NLP_S} s "
          f"({SEED_TABLE2_NLP_S / SEED_TABLE2_QP_S:.1f}x); here NLP / QP {ratio:.1f}x; "
          f"target >= 10x: {'PASS' if ratio >= 10.0 else 'FAIL'}")


def swap_flight(n: int, kind: str) -> dict[str, float | str | bool]:
    path = REPO / "config" / "missions" / f"swap_{n}.toml"
    if not path.exists():  # a size with no committed mission: the generator's
        path = Path(tempfile.mkdtemp()) / f"swap_{n}.toml"
        path.write_text(subprocess.run([sys.executable, str(REPO / "tools" / "swap_mission.py"),
                                        str(n)], capture_output=True, text=True, check=True,
                                       timeout=60).stdout)
    mission = load_mission(path)
    if kind != mission.planner.kind:
        text = path.read_text()
        head, _sep, _rest = text.partition("[planner]")
        tail = "[safety]" + text.split("[safety]", 1)[1]
        text = head + f'[planner]\nkind = "{kind}"\nrate_hz = 20\n\n' + tail
        tmp = Path(tempfile.mkdtemp()) / f"swap_{n}_{kind}.toml"
        tmp.write_text(text)
        mission = load_mission(tmp)
    planner = build_planner(mission)
    decisions: list[tuple[float, float]] = []  # each committed decision's (compute, OSQP's) ms
    if kind == "dmpc":
        plan = planner.plan

        def plan_and_note(t_s: float, fleet: Any, world: Any) -> Any:
            last = planner._last  # type: ignore[attr-defined]
            out = plan(t_s, fleet, world)
            now = planner._last  # type: ignore[attr-defined]
            if now is not None and now is not last:
                decisions.append((now.solve_ms, now.osqp_ms))
            return out

        planner.plan = plan_and_note  # type: ignore[method-assign]
    truth = Path(tempfile.mkdtemp()) / "truth.mcap"
    w0 = time.perf_counter()
    flight = fly_lockstep(mission, log_path=None, truth_path=truth, planner=planner)
    wall = time.perf_counter() - w0
    tr = read_truth(truth)
    slots = mission.final_slots_ned_m()
    reached = bool(np.all(np.linalg.norm(tr.pos_ned_m - slots[None], axis=2).min(axis=0)
                          <= mission.goal.radius_m))
    ms = np.asarray(flight.result.plan_compute_s) * 1e3
    return {"ok": flight.result.success and not tr.collisions and reached,
            "sep": tr.min_separation_m(), "R": mission.safety.d_safe_vehicle_m,
            "collisions": len(tr.collisions), "reached": reached,
            "time": flight.result.mission_time_s, "p50": float(np.median(ms)),
            "p99": float(np.percentile(ms, 99)),
            "osqp_share": (sum(o for _, o in decisions) / sum(c for c, _ in decisions)
                           if decisions else math.nan),
            "decision": float(np.median([c for c, _ in decisions])) if decisions else math.nan,
            "decision_max": max(c for c, _ in decisions) if decisions else math.nan,
            "wall": wall, "reason": flight.result.reason}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="10,12,25,50")
    args = ap.parse_args()
    print(machine_line(("numpy", "osqp", "scipy")))
    seed_flight(args.repeat)
    print("\nswap missions, lockstep (truth: collisions, least separation / R, goal; "
          "plan() per tick):")
    print(f"  {'N':>3} {'planner':8} {'outcome':8} {'sep / R (m)':>13} {'mission s':>9} "
          f"{'tick p50':>9} {'tick p99':>9} {'decision':>10} {'max':>8} {'OSQP share':>10}")
    for n in [int(x) for x in args.sizes.split(",")]:
        for kind in ("dmpc", "nsb"):
            r = swap_flight(n, kind)
            share = f"{100 * float(r['osqp_share']):.0f} %" if kind == "dmpc" else "-"
            whole = f"{float(r['decision']):.0f} ms" if kind == "dmpc" else "-"
            most = f"{float(r['decision_max']):.0f} ms" if kind == "dmpc" else "-"
            print(f"  {n:>3} {kind:8} {'ok' if r['ok'] else 'FAILED':8} "
                  f"{float(r['sep']):6.2f} / {float(r['R']):.1f} {float(r['time']):9.1f} "
                  f"{float(r['p50']):7.2f} ms {float(r['p99']):7.2f} ms {whole:>10} {most:>8} "
                  f"{share:>10}"
                  + ("" if r["ok"] else f"   ({r['reason']})"), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
