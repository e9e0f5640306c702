"""The NSB planner's least-distance problems, solved by each backend: agreement and time.

The reciprocal rule solves, at each tick whose pair rows the vehicles fused alone would
break, ``min 1/2 |x|^2`` subject to ``G x >= f`` (``offboard/planning/nsb/solver.py``).
This script records those problems as the planner meets them, then solves every one
with each backend and checks that they agree:

1. **Recording.** ``NsbPlanner`` (default parameters of the mission, default backend)
   plans ``--ticks`` ticks of each scenario at each size (``--sizes``, default 20,100),
   the vehicles moved kinematically by its setpoints as in ``tools/bench_nsb_phases.py``
   (first-order lag 0.3 s, 2 cm of seeded noise on the positions it is given), and
   every ``(G, f, start)`` it hands its solver is kept. Scenarios:

   * ``formation``: the benchmark mission of ``tools/bench_offboard.py`` (vehicles on
     the border of a 4 m grid gathering into a polygon 3 m apart, then flying north
     past two spheres): the gathering ties the whole fleet;
   * ``swap``: ``tools/swap_mission.py``'s circle, neighbours 3 m apart, each vehicle
     sent to the place of another in a seeded random order (``--seed``).

2. **Solving.** Each recorded problem (at most ``--max-problems`` per scenario and size,
   evenly spaced) is solved by every backend ``--repeats`` times, the backends taking
   turns; a problem's time is its fastest of those (the machine is shared), timed with
   ``time.perf_counter`` around the backend's call as the planner makes it (DAQP's
   includes building the dense G, whose time is also shown alone).
3. **Agreement.** ``x = G^T u`` of the backends must agree within ``--tol`` (1e-6 m/s)
   on every problem, and both must find the same problems infeasible; the script exits
   1 otherwise.

It prints, per size and scenario, the median and p90 per-solve time of each backend and
the ratio DAQP / dual active-set, the baseline measured in the same run. Needs the
``daqp`` package (``pip install daqp``, or the ``bench`` extra). Run from the repository
root, pinned::

    python tools/bench_nsb_solver.py --sizes 20,100 --cpu 0
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_offboard  # noqa: E402
import swap_mission  # noqa: E402
from benchlib import machine_line, sizes_type  # noqa: E402

SCENARIOS = ("formation", "swap")


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * (len(ordered) - 1)))]


@dataclass
class Recording:
    """A backend that keeps every problem it is given and hands it on."""

    inner: Any
    problems: list[tuple[Any, Any, Any]] = field(default_factory=list)
    name: str = "recording"

    def __call__(self, G: Any, f: Any, start: Any) -> Any:
        self.problems.append((G, f.copy(), start.copy()))
        return self.inner(G, f, start)


def mission_text(scenario: str, n: int, seed: int) -> str:
    import numpy as np

    if scenario == "formation":
        return bench_offboard.mission_toml(n, 40540, 120.0, 3.0)
    text = swap_mission.mission(n, 3.0, "nsb", 5.0)
    # each vehicle to another's place, in a seeded random order
    goals = re.findall(r"^goal_ned_m = .*$", text, flags=re.M)
    order = np.random.default_rng(seed).permutation(len(goals))
    it = iter([goals[k] for k in order])
    return re.sub(r"^goal_ned_m = .*$", lambda _m: next(it), text, flags=re.M)


def record(scenario: str, n: int, ticks: int, seed: int) -> list[tuple[Any, Any, Any]]:
    """The (G, f, start) the planner solves in ``ticks`` ticks of the scenario."""
    import numpy as np

    from offboard.domain import FleetState
    from offboard.estimation import DeclaredWorld
    from offboard.fleet import mission_world
    from offboard.mission import parse_mission
    from offboard.planning.nsb import DEFAULT_SOLVER, NsbPlanner

    text = mission_text(scenario, n, seed)
    mission = parse_mission(tomllib.loads(text), f"<{scenario} {n}>", text)
    recorder = Recording(DEFAULT_SOLVER)
    planner = NsbPlanner(mission.planner.params, recorder)
    names = tuple(v.name for v in mission.vehicles)
    active = np.ones(n, dtype=bool)
    yaw = np.zeros(n)
    fleet0 = FleetState(0.0, names, np.zeros((n, 3)), np.zeros((n, 3)), yaw, active)
    world = DeclaredWorld(mission_world(mission), mission.known_obstacles).world(0.0, fleet0)
    rng = np.random.default_rng(seed)
    pos = np.array([v.spawn_ned_m for v in mission.vehicles], dtype=float)
    pos[:, 2] = -mission.takeoff_alt_m
    pos += rng.normal(0.0, 0.05, pos.shape)
    vel = np.zeros((n, 3))
    dt = 1.0 / mission.planner.rate_hz
    planner.reset(FleetState(0.0, names, pos.copy(), vel.copy(), yaw, active), world)
    recorder.problems.clear()  # the reset's trial tick planned on a copy
    t = 0.0
    for _ in range(ticks):
        fleet = FleetState(t, names, pos + rng.normal(0.0, 0.02, pos.shape), vel.copy(), yaw,
                           active)
        sp = planner.plan(t, fleet, world)
        vel = vel + (sp.vel_ned_m_s - vel) * min(1.0, dt / 0.3)
        pos = pos + vel * dt
        t += dt
    return recorder.problems


@dataclass
class Figures:
    scenario: str
    n: int
    problems: int
    recorded: int
    rows_median: float
    binding_median: float
    times_ms: dict[str, list[float]]
    assembly_ms: list[float]
    worst_dx: float
    disagreements: int


def solve_all(scenario: str, n: int, problems: list[tuple[Any, Any, Any]], repeats: int,
              max_problems: int, tol: float) -> Figures:
    import numpy as np

    from offboard.planning.nsb import Daqp, DualActiveSet

    recorded = len(problems)
    if recorded > max_problems:
        keep = np.unique(np.linspace(0, recorded - 1, max_problems).round().astype(int))
        problems = [problems[k] for k in keep]
    backends = {"dual_active_set": DualActiveSet(), "daqp": Daqp()}
    times: dict[str, list[float]] = {k: [] for k in backends}
    assembly: list[float] = []
    rows: list[int] = []
    binding: list[int] = []
    worst, bad = 0.0, 0
    for G, f, start in problems:
        best = dict.fromkeys(backends, np.inf)
        sols: dict[str, Any] = {}
        for _ in range(repeats):
            for name, solver in backends.items():
                t0 = time.perf_counter()
                sols[name] = solver(G, f, start)
                best[name] = min(best[name], time.perf_counter() - t0)
        vehicles = np.unique(np.concatenate([G.first, G.second]))
        dense = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            G.matrix(vehicles)
            dense = min(dense, time.perf_counter() - t0)
        assembly.append(dense * 1e3)
        for name in backends:
            times[name].append(best[name] * 1e3)
        a, b = sols["dual_active_set"], sols["daqp"]
        rows.append(len(G))
        if (a is None) != (b is None):
            bad += 1
            continue
        if a is None:
            continue
        binding.append(len(a.rows))
        dx = float(np.abs(a.x(G) - b.x(G)).max(initial=0.0))
        worst = max(worst, dx)
        bad += dx > tol
    return Figures(scenario, n, len(problems), recorded, statistics.median(rows) if rows else 0,
                   statistics.median(binding) if binding else 0, times, assembly, worst, bad)


def render(figs: list[Figures], tol: float) -> str:
    head = ("| vehicles | scenario | problems (recorded) | rows median | binding median | "
            "dual active-set median / p90 | DAQP median / p90 | DAQP / dual active-set "
            "(median, p90) | dense G median | max abs(dx) |")
    lines = [head, "|" + "---|" * 10]
    for f in figs:
        das, dq = f.times_ms["dual_active_set"], f.times_ms["daqp"]
        if not das:
            lines.append(f"| {f.n} | {f.scenario} | 0 ({f.recorded}) | | | | | | | |")
            continue
        m0, p0, m1, p1 = (statistics.median(das), _pct(das, 0.9), statistics.median(dq),
                          _pct(dq, 0.9))
        lines.append(
            f"| {f.n} | {f.scenario} | {f.problems} ({f.recorded}) | {f.rows_median:.0f} | "
            f"{f.binding_median:.0f} | {m0:.3f} / {p0:.3f} ms | {m1:.3f} / {p1:.3f} ms | "
            f"{m1 / m0:.1f}x, {p1 / p0:.1f}x | {statistics.median(f.assembly_ms):.3f} ms | "
            f"{f.worst_dx:.1e} |")
    bad = sum(f.disagreements for f in figs)
    lines.append("")
    lines.append(f"Agreement: {'every problem' if bad == 0 else f'{bad} problems NOT'} "
                 f"within {tol:g} m/s (x = G^T u), the same problems infeasible.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=sizes_type(2, "20,100"), default=[20, 100])
    p.add_argument("--scenarios", default=",".join(SCENARIOS),
                   help=f"comma-separated, of {', '.join(SCENARIOS)}")
    p.add_argument("--ticks", type=int, default=300, help="planner ticks per scenario")
    p.add_argument("--max-problems", type=int, default=150,
                   help="problems solved per scenario and size (evenly spaced)")
    p.add_argument("--repeats", type=int, default=3, help="solves per problem and backend")
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--tol", type=float, default=1e-6, help="largest |dx| allowed (m/s)")
    p.add_argument("--cpu", type=int, default=None, help="pin to this CPU")
    args = p.parse_args(argv)
    scenarios = [s for s in args.scenarios.split(",") if s]
    if any(s not in SCENARIOS for s in scenarios) or not scenarios:
        p.error(f"--scenarios: of {', '.join(SCENARIOS)}")
    if min(args.ticks, args.max_problems, args.repeats) < 1:
        p.error("--ticks, --max-problems and --repeats must be >= 1")
    try:
        import daqp  # noqa: F401
    except ImportError:
        print("bench_nsb_solver: needs the daqp package, a dependency of the project: "
              "pip install daqp", file=sys.stderr)
        return 2
    from importlib.metadata import version

    machine = machine_line(("numpy", "scipy", "numba")) + f", daqp {version('daqp')}"
    if args.cpu is not None:
        import os

        os.sched_setaffinity(0, {args.cpu})
        machine += f"; pinned to CPU {args.cpu}"
    figs: list[Figures] = []
    for n in args.sizes:
        for scenario in scenarios:
            t0 = time.perf_counter()
            problems = record(scenario, n, args.ticks, args.seed)
            fig = solve_all(scenario, n, problems, args.repeats, args.max_problems, args.tol)
            figs.append(fig)
            print(f"# {n} vehicles, {scenario}: {fig.recorded} problems in {args.ticks} ticks, "
                  f"{fig.problems} solved, {time.perf_counter() - t0:.0f} s", file=sys.stderr,
                  flush=True)
    print(machine)
    print(f"{args.ticks} ticks per scenario, seed {args.seed}, fastest of {args.repeats} "
          f"solves per problem\n")
    print(render(figs, args.tol))
    return 0 if all(f.disagreements == 0 for f in figs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
