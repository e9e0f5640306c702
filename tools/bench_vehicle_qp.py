"""One vehicle's QP, sparse on OSQP against condensed on DAQP and on OSQP, from one run.

    python tools/bench_vehicle_qp.py [--repeat 3] [--vehicles 7] [--no-osqp-condensed]

1. **Per decision, one vehicle against six neighbours** at seed 000's horizon (N = 40,
   dt = 0.5 s, its limits and its hard terminal rows): seven vehicles on a 150 m circle
   swap to the opposite points in 20 s, flown by the distributed MPC with the sparse
   QPs (the baseline). Every QP call of that flight (each vehicle's state, terminal
   rows and neighbours' plans, in order) is recorded and replayed on a fresh QP of
   each kind, which warm-starts from its own last solution as in flight. Printed: the
   time of a QP call (Python included) with the six neighbours' rows on, median and
   p99, and of a vehicle's whole decision (its QP calls of one decision, summed), and
   the largest difference of each kind's inputs from the baseline's.
2. **Seed 000's whole flight** (``tools/reproduce_seed000.py``) with each kind: the
   total time (median of ``--repeat``) and ``J_nash`` against the baseline's. The
   condensed QP on OSQP takes minutes (its dense rows are ill-conditioned for ADMM),
   so it is flown once; ``--no-osqp-condensed`` leaves it out of both parts.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from offboard.planning.dmpc import seed000  # noqa: E402
from offboard.planning.dmpc.model import NX, POS, linear_model, simulate  # noqa: E402
from offboard.planning.dmpc.nash import DistributedMPC, NashSettings  # noqa: E402
from tools.benchlib import machine_line  # noqa: E402

KINDS = {"sparse OSQP": {"formulation": "sparse", "qp_solver": "osqp"},
         "condensed DAQP": {"formulation": "condensed", "qp_solver": "daqp"},
         "condensed OSQP": {"formulation": "condensed", "qp_solver": "osqp"}}
BASELINE = "sparse OSQP"
RADIUS_M, ALT_M = 150.0, 50.0
# Nash iterations a decision, at most: the live planner derives 5 for 7 vehicles (params.py)
MAX_ITERATIONS = 5


class Recorder:
    """A QP's calls, in order, with copies of their arguments."""

    def __init__(self, qp: Any, log: list[tuple[str, tuple[Any, ...]]]) -> None:
        self.qp, self.log = qp, log
        self.max_neighbours = qp.max_neighbours

    def __getattr__(self, name: str) -> Any:
        fn = getattr(self.qp, name)

        def call(*args: Any, **kw: Any) -> Any:
            self.log.append((name, _copy(args), _copy(tuple(kw.items()))))
            return fn(*args, **kw)

        return call


def _copy(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.copy()
    if isinstance(x, (list, tuple)):
        return type(x)(_copy(v) for v in x)
    return x


def swap_flight(vehicles: int) -> tuple[list[list[Any]], NashSettings, int]:
    """The swap flight on the sparse QPs; each vehicle's QP calls."""
    model = linear_model(seed000.DT_S, seed000.G)
    n = int(round(seed000.HORIZON_S / seed000.DT_S))
    per = int(round(seed000.DECISION_S / seed000.DT_S))
    ang = 2.0 * math.pi * np.arange(vehicles) / vehicles
    start = np.column_stack([RADIUS_M * np.cos(ang), RADIUS_M * np.sin(ang),
                             np.full(vehicles, ALT_M)])
    states = np.zeros((vehicles, NX))
    states[:, POS] = start
    goal = -start
    goal[:, 2] = ALT_M
    st = seed000.settings(max_neighbours=vehicles - 1, max_iterations=MAX_ITERATIONS,
                          **KINDS[BASELINE])
    mpc = DistributedMPC(model, n, vehicles, seed000.limits(), st)
    logs: list[list[Any]] = [[] for _ in range(vehicles)]
    mpc.qps = [Recorder(q, logs[i]) for i, q in enumerate(mpc.qps)]
    for d in range(int(round(seed000.HORIZON_S / seed000.DECISION_S))):
        for log in logs:
            log.append(("decision", (), ()))
        dec = mpc.decide(states, n - per * d, goal, np.zeros((vehicles, 3)), t_shift_steps=per)
        states = np.array([simulate(model, states[i], dec.inputs[i][:per])[-1]
                           for i in range(vehicles)])
    return logs, st, n


def replay(logs: list[list[Any]], st: NashSettings, n: int, kind: str
           ) -> tuple[list[float], list[float], list[np.ndarray]]:
    """Each vehicle's calls on a fresh QP of ``kind``: the calls' times with every
    neighbour's rows on (s), the decisions' (s), and every solve's inputs."""
    model = linear_model(seed000.DT_S, seed000.G)
    mpc = DistributedMPC(model, n, len(logs), seed000.limits(),
                         seed000.settings(max_neighbours=len(logs) - 1,
                                          max_iterations=MAX_ITERATIONS, **KINDS[kind]))
    calls, decisions, inputs = [], [], []
    for qp, log in zip(mpc.qps, logs):
        busy = 0.0
        crowded = False
        for name, args, kw in log:
            if name == "decision":
                if busy:
                    decisions.append(busy)
                busy = 0.0
                continue
            w0 = time.perf_counter()
            out = getattr(qp, name)(*args, **dict(kw))
            dt = time.perf_counter() - w0
            if name == "set_separation":
                crowded = len(args[1]) == len(logs) - 1
            busy += dt
            if name == "solve":
                inputs.append(out.inputs)
                if crowded:
                    calls.append(dt)
        if busy:
            decisions.append(busy)
    return calls, decisions, inputs


def per_decision(vehicles: int, kinds: list[str]) -> None:
    logs, st, n = swap_flight(vehicles)
    print(f"one vehicle against {vehicles - 1} neighbours, N = {n} (seed 000's horizon): "
          f"{vehicles} vehicles swap across a {RADIUS_M:g} m circle, "
          f"{sum(1 for x in logs[0] if x[0] == 'solve')} QPs a vehicle")
    rows = {}
    for kind in kinds:
        calls, decisions, inputs = replay(logs, st, n, kind)
        rows[kind] = (np.array(calls) * 1e3, np.array(decisions) * 1e3, inputs)
    base = rows[BASELINE]
    for kind in kinds:
        calls, decisions, inputs = rows[kind]
        # over the solves both kinds solved (a failed solve's inputs are NaN)
        gaps = [np.abs(a - b) for a, b in zip(inputs, base[2])]
        both = [g[np.isfinite(g)] for g in gaps]
        diff = max((float(g.max()) for g in both if g.size), default=math.nan)
        unsolved = sum(1 for a in inputs if not np.isfinite(a).all())  # this kind's
        print(f"  {kind:15} a QP with {vehicles - 1} neighbours: median "
              f"{np.median(calls):6.2f} ms, p99 {np.percentile(calls, 99):6.2f} ms "
              f"({len(calls)} QPs); a vehicle's decision: median {np.median(decisions):6.2f} "
              f"ms, p99 {np.percentile(decisions, 99):6.2f} ms; inputs from the "
              f"baseline's: {diff:.2e} at most where both solved ({unsolved} of "
              f"{len(inputs)} solves failed); median against the baseline "
              f"{np.median(calls) / np.median(base[0]):.2f}x")
    print(f"  target: at most 5 ms median; condensed DAQP "
          f"{'PASS' if np.median(rows['condensed DAQP'][0]) <= 5.0 else 'FAIL'}")


def seed_flight(repeat: int, kinds: list[str], once: set[str]) -> None:
    print("seed 000's whole flight (tools/reproduce_seed000.py), median of "
          f"{repeat} (once for {', '.join(sorted(once)) or 'none'}):")
    figures = {}
    for kind in kinds:
        totals, solver = [], []
        for _ in range(1 if kind in once else repeat):
            r = seed000.fly(seed000.settings(**KINDS[kind]))
            totals.append(r["timing"]["total_s"])
            solver.append(r["timing"]["osqp_solve_s"])
        figures[kind] = (statistics.median(totals), statistics.median(solver), r["J_nash"],
                         r["timing"]["qp_solves"], r["fallbacks"], r["min_separation_m"])
    t0, _s0, j0 = figures[BASELINE][:3]
    for kind in kinds:
        tot, own, j, solves, fb, sep = figures[kind]
        print(f"  {kind:15} {tot:7.3f} s total ({t0 / tot:5.2f}x the baseline's speed), "
              f"the solver's own {own:.3f} s, {solves} QPs, {fb} fallbacks; J_nash "
              f"{j:.3f} ({100 * (j - j0) / j0:+.4f} %), least separation {sep:.2f} m")
    tot, j = figures["condensed DAQP"][0], figures["condensed DAQP"][2]
    print(f"  target: under 0.3 s with J_nash within 0.1 %: condensed DAQP "
          f"{'PASS' if tot < 0.3 and abs(j - j0) <= 1e-3 * j0 else 'FAIL'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--vehicles", type=int, default=7)
    ap.add_argument("--no-osqp-condensed", action="store_true",
                    help="leave the condensed QP on OSQP out (it takes minutes)")
    args = ap.parse_args()
    print(machine_line(("numpy", "scipy", "osqp")) + f", daqp {version('daqp')}", flush=True)
    kinds = [k for k in KINDS if not (args.no_osqp_condensed and k == "condensed OSQP")]
    per_decision(args.vehicles, kinds)
    seed_flight(args.repeat, kinds, {"condensed OSQP"})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
