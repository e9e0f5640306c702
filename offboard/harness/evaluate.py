"""``offboard evaluate``: every mission of a suite, flown with every planner, scored on truth.

A suite is a directory of mission files, with an optional ``suite.toml``::

    [suite]
    name = "seed004"
    planners = ["nsb", "geometric", "repulsion", "astar"]   # the default --planners
    rs_m = 3.0          # safety distance, vehicle to obstacle centre (seed 004: 3 m)
    collision_m = 1.0   # a collision: this close to an obstacle's centre (seed 004: 1 m)
    [fast]              # --fast (CI): these missions only, time limits capped
    missions = ["a_goal_in_obstacle", "b_head_on"]
    time_limit_s = 40.0

A job is one mission, one planner and one repeat. It runs on the lockstep harness through
the same sensor, tracker and planner code as a live flight, with the sensor-noise seed
``1000 * repeat + mission's own seed``, so a row is reproducible from its seed alone and
does not depend on where it ran: the job carries the mission's text, not a path, and the
planner's tick budget is measured, not enforced (an overrun would otherwise depend on the
machine's load; ``ticks_over_budget`` counts them).

Scores come from the simulator's ground truth, sampled at every 10 ms step:

* per obstacle encounter, as seed 004's Table II counts them: an obstacle whose centre
  the vehicle came closer to than ``rs_m`` is one r_s violation, closer than
  ``collision_m`` (or that the simulator saw it touch) one collision; static and moving
  obstacles apart;
* time to goal (the mission time until every vehicle had been in its goal region for
  the goal's ``hold_s``), or "unreachable" when the planner said so, or None;
* path length in the mission phase;
* tracking: RMSE of confirmed tracks against the true centres they are matched to
  (Hungarian assignment within 3 m, every 0.1 s), and swaps (a track matched to another
  obstacle than before).

``--workers N`` runs jobs in N processes; ``--dask ADDRESS`` on a Dask distributed
cluster (the scheduler's address). The rows are the same either way.
"""

from __future__ import annotations

import json
import math
import os
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from offboard.common.config import ConfigError
from offboard.estimation.world import TrackedWorld
from offboard.fleet import Fleet
from offboard.harness.lockstep import Lockstep
from offboard.harness.truth import judge
from offboard.mission import Mission, parse_mission
from offboard.service import build_planner
from sitl_sim.scenario import parse_scenario
from sitl_sim.world import obstacle_centres

__all__ = ["Suite", "Job", "load_suite", "run_job", "evaluate", "table_rows", "ROW_FIELDS"]

ROW_FIELDS = ("mission", "planner", "repeat", "seed", "static_rs_violations",
              "static_collisions", "moving_rs_violations", "moving_collisions",
              "time_to_goal_s", "path_length_m", "track_rmse_m", "track_swaps")


@dataclass(frozen=True)
class Suite:
    name: str
    missions: tuple[tuple[str, str, str], ...]  # (name, path, text)
    planners: tuple[str, ...]
    rs_m: float
    collision_m: float
    fast_missions: tuple[str, ...]
    fast_time_limit_s: float | None


@dataclass(frozen=True)
class Job:
    mission: str  # name
    text: str  # the mission file
    source: str  # its path, for messages
    planner: str
    repeat: int
    rs_m: float
    collision_m: float
    time_limit_s: float | None = None


def load_suite(path: str | Path) -> Suite:
    """The suite in directory ``path`` (its ``*.toml`` missions and ``suite.toml``)."""
    root = Path(path)
    if not root.is_dir():
        raise ConfigError(str(root), "<suite>", "not a directory of mission files")
    cfg: dict[str, Any] = {}
    if (root / "suite.toml").is_file():
        try:
            cfg = tomllib.loads((root / "suite.toml").read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(str(root / "suite.toml"), "<file>", f"not valid TOML: {exc}") from exc
    s = cfg.get("suite", {})
    missions = tuple((p.stem, str(p), p.read_text()) for p in sorted(root.glob("*.toml"))
                     if p.name != "suite.toml")
    if not missions:
        raise ConfigError(str(root), "<suite>", "has no mission files (*.toml)")
    fast = cfg.get("fast", {})
    names = {m[0] for m in missions}
    for m in fast.get("missions", []):
        if m not in names:
            raise ConfigError(str(root / "suite.toml"), "fast.missions", f"no mission {m!r}")
    return Suite(
        name=str(s.get("name", root.name)), missions=missions,
        planners=tuple(s.get("planners", ("nsb",))),
        rs_m=float(s.get("rs_m", 3.0)), collision_m=float(s.get("collision_m", 1.0)),
        fast_missions=tuple(fast.get("missions", ())),
        fast_time_limit_s=(None if fast.get("time_limit_s") is None
                           else float(fast["time_limit_s"])))


def check_mission(source: str, text: str) -> None:
    """Raise ConfigError if a suite's mission does not parse, for the service or the
    simulator."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<file>", f"not valid TOML: {exc}") from exc
    parse_mission(data, source, text, Path(source).parent)
    parse_scenario(tomllib.loads(text), source, Path(source).parent)


def jobs_for(suite: Suite, planners: Sequence[str], repeats: int, fast: bool) -> list[Job]:
    missions = [m for m in suite.missions if not fast or not suite.fast_missions
                or m[0] in suite.fast_missions]
    return [Job(name, text, src, planner, r, suite.rs_m, suite.collision_m,
                suite.fast_time_limit_s if fast else None)
            for name, src, text in missions for planner in planners for r in range(repeats)]


def _mission_for(job: Job) -> tuple[Mission, Any, float]:
    """(mission, scenario, the planner's nominal budget) of a job."""
    data = tomllib.loads(job.text)
    data.setdefault("planner", {})["kind"] = job.planner
    base = Path(job.source).parent
    mission = parse_mission(data, job.source, job.text, base)
    budget = mission.planner.budget_s
    # the budget is measured, not enforced: an overrun would depend on the machine
    mission = replace(mission, planner=replace(mission.planner, budget_s=3600.0))
    if job.time_limit_s is not None:
        mission = replace(mission, time_limit_s=min(mission.time_limit_s, job.time_limit_s))
    scenario = parse_scenario(tomllib.loads(job.text), job.source, base)
    seed = 1000 * job.repeat + scenario.sensor.seed
    scenario = replace(scenario, sensor=replace(scenario.sensor, seed=seed))
    return mission, scenario, budget


class _Sampler:
    """Truth, every step: closest approach to each obstacle, path length, tracking."""

    def __init__(self, harness: Lockstep, fleet: Fleet) -> None:
        self.h, self.fleet = harness, fleet
        obs = harness.sim.scenario.obstacles
        self.obstacles = obs
        self.min_d = np.full(len(obs), np.inf)
        self.path_m = 0.0
        self._last: np.ndarray | None = None
        self._next_track_t = 0.0
        self.track_sq: list[float] = []
        self.owner: dict[int, int] = {}
        self.swaps = 0
        tracked = fleet.tick.world_estimator
        self.tracker = tracked.tracker if isinstance(tracked, TrackedWorld) else None

    def __call__(self) -> None:
        sim = self.h.sim
        pos = sim.x[:, 0:3]
        airborne = ~sim.on_ground
        if len(self.obstacles) and airborne.any():
            c = obstacle_centres(self.obstacles, sim.t_s)
            d = np.linalg.norm(pos[airborne, None, :] - c[None, :, :], axis=2).min(axis=0)
            np.minimum(self.min_d, d, out=self.min_d)
        if self.fleet.phase == "mission":
            if self._last is not None:
                self.path_m += float(np.linalg.norm(pos - self._last, axis=1).sum())
            self._last = pos.copy()
            if self.tracker is not None and sim.t_s >= self._next_track_t:
                self._next_track_t = sim.t_s + 0.1
                self._tracks(sim.t_s)

    def _tracks(self, t_s: float) -> None:
        assert self.tracker is not None
        est = [tr for tr in self.tracker.tracks if tr.confirmed]
        if not est or not self.obstacles:
            return
        truth = obstacle_centres(self.obstacles, t_s)
        p = np.array([tr.position_at(t_s)[0] for tr in est])
        d = np.linalg.norm(p[:, None, :] - truth[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(np.where(d <= 3.0, d, 1e6))
        for r, c in zip(rows.tolist(), cols.tolist()):
            if d[r, c] > 3.0:
                continue
            self.track_sq.append(float(d[r, c]) ** 2)
            tid, oid = est[r].track_id, self.obstacles[c].obstacle_id
            if tid in self.owner and self.owner[tid] != oid:
                self.swaps += 1
            self.owner[tid] = oid


def run_job(job: Job) -> dict[str, Any]:
    """Fly one job and score it; a pure function of the job."""
    mission, scenario, budget_s = _mission_for(job)
    harness = Lockstep(mission, scenario, seed=scenario.sensor.seed)
    w0 = time.perf_counter()
    harness.open()
    try:
        fleet = Fleet(mission, harness.links(), build_planner(mission), clock=harness.clock)
        s = _Sampler(harness, fleet)
        harness.on_step = s
        result = fleet.run()
    finally:
        harness.close()
    judge(result, harness.collisions(), mission)
    touched = {c.other for c in harness.collisions() if c.kind == "obstacle"}
    counts = {"static_rs_violations": 0, "static_collisions": 0, "moving_rs_violations": 0,
              "moving_collisions": 0}
    encounters = []
    for o, d in zip(s.obstacles, s.min_d):
        kind = "moving" if o.moving else "static"
        hit = bool(d <= job.collision_m or o.obstacle_id in touched)
        violated = bool(d < job.rs_m)
        counts[f"{kind}_rs_violations"] += int(violated)
        counts[f"{kind}_collisions"] += int(hit)
        encounters.append({"obstacle": o.obstacle_id, "kind": kind,
                           "closest_m": None if not math.isfinite(d) else round(float(d), 3),
                           "rs_violation": violated, "collision": hit})
    unreachable = fleet.tick.unreachable is not None and not result.success
    plan = np.array(result.plan_compute_s) if result.plan_compute_s else np.zeros(1)
    row: dict[str, Any] = {
        "mission": job.mission, "planner": job.planner, "repeat": job.repeat,
        "seed": scenario.sensor.seed, **counts,
        "time_to_goal_s": (round(result.mission_time_s, 2) if result.success else
                           ("unreachable" if unreachable else None)),
        "path_length_m": round(s.path_m, 2),
        "track_rmse_m": (round(math.sqrt(float(np.mean(s.track_sq))), 3) if s.track_sq
                         else None),
        "track_swaps": s.swaps,
        "success": result.success, "reason": result.reason,
        "truth_collisions": list(result.truth_collisions),
        "vehicle_time_s": round(harness.sim.t_s, 2),
        "wall_s": round(time.perf_counter() - w0, 3),
        "plan_median_ms": round(float(np.median(plan)) * 1e3, 3),
        "plan_p99_ms": round(float(np.percentile(plan, 99)) * 1e3, 3),
        "ticks_over_budget": int(np.count_nonzero(plan > budget_s)),
        "encounters": encounters,
    }
    return row


def _run_local(jobs: Sequence[Job], workers: int) -> Iterator[dict[str, Any]]:
    if workers <= 1:
        for j in jobs:
            yield run_job(j)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run_job, j) for j in jobs]
        for f in as_completed(futures):
            yield f.result()


def _run_dask(jobs: Sequence[Job], address: str) -> Iterator[dict[str, Any]]:
    from dask.distributed import Client
    from dask.distributed import as_completed as dask_completed

    with Client(address, timeout="30s") as client:
        futures = client.map(run_job, list(jobs), pure=False)
        for f in dask_completed(futures):
            yield f.result()


def evaluate(suite: Suite, planners: Sequence[str], repeats: int = 1, workers: int = 1,
             dask: str | None = None, fast: bool = False,
             progress: Callable[[int, int, dict[str, Any]], None] | None = None
             ) -> list[dict[str, Any]]:
    """Every job's row, sorted by (mission, planner, repeat)."""
    jobs = jobs_for(suite, planners, repeats, fast)
    rows = []
    source = _run_dask(jobs, dask) if dask else _run_local(jobs, workers)
    for k, row in enumerate(source, 1):
        rows.append(row)
        if progress is not None:
            progress(k, len(jobs), row)
    order = {p: i for i, p in enumerate(planners)}
    rows.sort(key=lambda r: (r["mission"], order.get(r["planner"], 99), r["repeat"]))
    return rows


TABLE_CRITERIA = (
    ("r_s violations (static obstacles)", "static_rs_violations"),
    ("Collisions (static obstacles)", "static_collisions"),
    ("r_s violations (moving obstacles)", "moving_rs_violations"),
    ("Collisions (moving obstacles)", "moving_collisions"),
)


def table_rows(rows: Sequence[dict[str, Any]], planners: Sequence[str]
               ) -> list[tuple[str, list[str]]]:
    """Seed 004's Table II layout: one line per criterion, one column per planner
    (summed over missions, averaged over repeats), then the other scores."""
    out: list[tuple[str, list[str]]] = []
    by = {p: [r for r in rows if r["planner"] == p] for p in planners}
    reps = {p: max(1, len({r["repeat"] for r in by[p]})) for p in planners}
    for label, key in TABLE_CRITERIA:
        out.append((label, [_num(sum(r[key] for r in by[p]) / reps[p]) for p in planners]))
    out.append(("Goals: reached / unreachable / not", [
        "{} / {} / {}".format(
            sum(isinstance(r["time_to_goal_s"], float) for r in by[p]),
            sum(r["time_to_goal_s"] == "unreachable" for r in by[p]),
            sum(r["time_to_goal_s"] is None for r in by[p])) for p in planners]))
    out.append(("Mean time to goal (s)", [_mean([r["time_to_goal_s"] for r in by[p]
                                                  if isinstance(r["time_to_goal_s"], float)])
                                           for p in planners]))
    out.append(("Mean path length (m)", [_mean([r["path_length_m"] for r in by[p]])
                                          for p in planners]))
    out.append(("Track RMSE (m)", [_mean([r["track_rmse_m"] for r in by[p]
                                           if r["track_rmse_m"] is not None], 3)
                                    for p in planners]))
    out.append(("Track swaps", [str(sum(r["track_swaps"] for r in by[p])) for p in planners]))
    return out


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:.1f}"


def _mean(xs: Sequence[float], digits: int = 1) -> str:
    return "-" if not xs else f"{float(np.mean(xs)):.{digits}f}"


def write_results(rows: Sequence[dict[str, Any]], out_dir: Path, planners: Sequence[str],
                  meta: dict[str, Any]) -> tuple[Path, Path]:
    """``results.json`` (one row per mission x planner x repeat) and ``results.png``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    res = out_dir / "results.json"
    res.write_text(json.dumps({"meta": meta, "rows": list(rows)}, indent=1))
    png = out_dir / "results.png"
    _plot(rows, planners, png)
    return res, png


def _plot(rows: Sequence[dict[str, Any]], planners: Sequence[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    x = np.arange(len(TABLE_CRITERIA))
    w = 0.8 / max(1, len(planners))
    for k, p in enumerate(planners):
        mine = [r for r in rows if r["planner"] == p]
        reps = max(1, len({r["repeat"] for r in mine}))
        vals = [sum(r[key] for r in mine) / reps for _label, key in TABLE_CRITERIA]
        axes[0].bar(x + k * w, vals, w, label=p)
        missions = sorted({r["mission"] for r in rows})
        t = [np.mean([r["time_to_goal_s"] for r in mine if r["mission"] == m
                      and isinstance(r["time_to_goal_s"], float)] or [np.nan]) for m in missions]
        axes[1].plot(range(len(missions)), t, "o-", label=p)
    axes[0].set_xticks(x + 0.4 - w / 2, ["r_s static", "coll. static", "r_s moving",
                                         "coll. moving"])
    axes[0].set_ylabel("count (per obstacle encounter)")
    axes[0].legend()
    axes[1].set_xlabel("mission")
    axes[1].set_ylabel("time to goal (s); gaps: not reached")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))

