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
  an airborne vehicle came closer to than ``rs_m``, at any time of the flight, is one
  r_s violation, within ``collision_m`` (or that the simulator saw it touch) one
  collision; static and moving obstacles apart;
* time to goal: ``truth_time_to_goal_s`` below when the flight ``completed``, else
  "unreachable" when the planner said so, else None (the fleet's own end of the
  mission is judged on its estimates, and is not used);
* path length: each vehicle's true path over the mission phase, summed over the
  vehicles;
* tracking, the one score of the service's estimates (against truth): RMSE of the
  tracker's confirmed tracks against the true centres they are matched to (Hungarian
  assignment within 3 m, every 0.1 s of the mission phase from its start), and swaps (a
  track matched to another obstacle than before).

and, for every flight, on the same truth samples (never the service's own figures):

* ``collisions``: distinct contacts, by the simulator's rules (vehicle-vehicle: centres
  closer than two vehicle radii; vehicle-obstacle: a centre closer than one radius to
  the surface; terrain: touching the ground faster than 2 m/s). For each (kind,
  vehicle, other) pair the count is the larger of the simulator's contact onsets and
  the onsets seen at every 10 ms step (the simulator checks every 20 ms); ground
  impacts are the simulator's alone. No-fly zone entries are ``no_fly_entries``;
* ``min_separation_m``: the least centre-to-centre distance between two airborne
  vehicles in the mission phase; ``separation_ok``: it is >= 0.9 ``d_safe_vehicle_m``
  (None with one vehicle);
* ``min_clearance_m``: the least distance from an airborne vehicle's centre to any
  obstacle's surface, declared or not, static or moving, over the whole flight;
  ``clearance_ok``: it is >= 1.0 m (None without obstacles); no-fly zones apart, as
  ``min_no_fly_clearance_m``;
* ``completed``: every vehicle's true centre was within the goal's ``radius_m`` of its
  goal, all of them at once, for ``hold_s``, by the mission's time limit after the
  mission phase began; ``truth_time_to_goal_s`` is when (None if not);
* ``filter_active_share``: the share of vehicle-ticks in which the safety filter
  changed the planner's command, as the flight result reports it (``result.safety``'s
  ``active_share``), None when it does not.

A job that cannot be flown (its planner does not build, the flight raises, a worker
dies) gives a row with ``failed`` true, the reason in ``failure`` and no scores; a
flight that the planner ended by faulting is ``failed`` too, and keeps its truth scores.
``summary_table`` gives one line per planner over those rows (``summary.md`` beside
``results.json``).

``--workers N`` runs jobs in N processes; ``--dask ADDRESS`` on a Dask distributed
cluster (the scheduler's address). The rows are the same either way.
"""

from __future__ import annotations

import json
import math
import os
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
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
from sitl_sim.world import no_fly_clearance_m, obstacle_centres, obstacle_clearance_m

__all__ = ["Suite", "Job", "load_suite", "run_job", "evaluate", "table_rows", "summary",
           "summary_table", "ROW_FIELDS", "TRUTH_FIELDS"]

# the truth scores of every flight (see the module's docstring)
TRUTH_FIELDS = ("failed", "failure", "collisions", "no_fly_entries", "min_separation_m",
                "separation_ok", "min_clearance_m", "clearance_ok", "min_no_fly_clearance_m",
                "completed", "truth_time_to_goal_s", "filter_active_share")
ROW_FIELDS = ("mission", "planner", "repeat", "seed", "static_rs_violations",
              "static_collisions", "moving_rs_violations", "moving_collisions",
              "time_to_goal_s", "path_length_m", "track_rmse_m", "track_swaps") + TRUTH_FIELDS
SEPARATION_SHARE = 0.9  # separation_ok: at least this share of d_safe_vehicle_m
CLEARANCE_OK_M = 1.0  # clearance_ok: at least this far from every obstacle surface
TRACK_PERIOD_S = 0.1  # tracking is scored every 0.1 s of the mission phase
TRACK_MATCH_M = 3.0  # a track is matched to a true centre within this
# how a flight that the planner ended starts its reason (offboard.fleet's words)
_PLANNER_ENDED = ("planner fault", "internal error")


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
    truth_path: str | None = None  # write the simulator's truth log here (tests)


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


def jobs_for(suite: Suite, planners: Sequence[str], repeats: int, fast: bool,
             truth_dir: Path | None = None) -> list[Job]:
    """The suite's jobs; with ``truth_dir``, each writes the simulator's truth log there
    as ``<mission>.<planner>.<repeat>.truth.mcap``."""
    missions = [m for m in suite.missions if not fast or not suite.fast_missions
                or m[0] in suite.fast_missions]
    return [Job(name, text, src, planner, r, suite.rs_m, suite.collision_m,
                suite.fast_time_limit_s if fast else None,
                None if truth_dir is None else str(truth_path_of(truth_dir, name, planner, r)))
            for name, src, text in missions for planner in planners for r in range(repeats)]


def truth_path_of(truth_dir: Path, mission: str, planner: str, repeat: int) -> Path:
    """Where a job's truth log goes under ``evaluate --truth-logs DIR``."""
    return Path(truth_dir) / f"{mission}.{planner}.{repeat}.truth.mcap"


def _mission_for(job: Job) -> tuple[Mission, Any, float]:
    """(mission, scenario, the planner's nominal budget) of a job."""
    data = tomllib.loads(job.text)
    data.setdefault("planner", {})["kind"] = job.planner
    base = Path(job.source).parent
    mission = parse_mission(data, job.source, job.text, base)
    # the budget is measured, not enforced: in lockstep it is judged in vehicle time, in
    # which a call takes none (an overrun on the machine's clock would depend on its load)
    budget = mission.planner.budget_s
    if job.time_limit_s is not None:
        mission = replace(mission, time_limit_s=min(mission.time_limit_s, job.time_limit_s))
    scenario = parse_scenario(tomllib.loads(job.text), job.source, base)
    seed = 1000 * job.repeat + scenario.sensor.seed
    scenario = replace(scenario, sensor=replace(scenario.sensor, seed=seed))
    return mission, scenario, budget


class _Sampler:
    """Truth, every step: closest approach to each obstacle, path length, tracking, and
    the flight's truth scores (separation, clearance, contacts, the goal)."""

    def __init__(self, harness: Lockstep, fleet: Fleet, mission: Mission) -> None:
        self.h, self.fleet = harness, fleet
        obs = harness.sim.scenario.obstacles
        self.obstacles = obs
        self.zones = harness.sim.scenario.no_fly_zones
        self.min_d = np.full(len(obs), np.inf)
        self.radius_m = harness.sim.scenario.vehicle_radius_m
        self.slots = mission.final_slots_ned_m()
        self.goal_radius_m = mission.goal.radius_m
        self.hold_s = mission.goal.hold_s
        self.time_limit_s = mission.time_limit_s
        self.min_sep = math.inf
        self.min_clear = math.inf
        self.min_no_fly = math.inf
        self.mission_t0: float | None = None  # the first and last step in the mission phase
        self.mission_t1: float | None = None
        self._in_goal_since: float | None = None
        self.goal_t: float | None = None  # when every vehicle had held its goal region
        self._contacts: set[tuple[str, int, int]] = set()
        self.onsets: dict[tuple[str, int, int], int] = {}
        self.path_m = 0.0
        self._last: np.ndarray | None = None
        self._track_k = 0  # the next tracking sample is the k-th of the mission phase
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
        self._truth(sim.t_s, pos, airborne)
        if self.fleet.phase == "mission":
            if self._last is not None:
                self.path_m += float(np.linalg.norm(pos - self._last, axis=1).sum())
            self._last = pos.copy()
            # at t0 + 0.1 k of the mission phase (not 0.1 s after the last sample: in
            # floats, 10 ms steps would make that 0.11 s at times)
            assert self.mission_t0 is not None
            due = self.mission_t0 + TRACK_PERIOD_S * self._track_k
            if self.tracker is not None and sim.t_s + 1e-6 >= due:
                self._track_k += 1
                self._tracks(sim.t_s)

    def _truth(self, t_s: float, pos: np.ndarray, airborne: np.ndarray) -> None:
        now: set[tuple[str, int, int]] = set()
        n = len(pos)
        mission = self.fleet.phase == "mission"
        if mission:
            if self.mission_t0 is None:
                self.mission_t0 = t_s
            self.mission_t1 = t_s
        if n > 1:
            d = pos[:, None, :] - pos[None, :, :]
            d2 = (d * d).sum(axis=2)
            d2[np.diag_indices(n)] = math.inf
            ii, jj = np.nonzero(np.triu(d2 < (2.0 * self.radius_m) ** 2, k=1))
            now.update(("vehicle", int(i), int(j)) for i, j in zip(ii, jj))
            up = np.nonzero(airborne)[0]
            if mission and len(up) > 1:
                self.min_sep = min(self.min_sep, math.sqrt(float(d2[np.ix_(up, up)].min())))
        if self.obstacles:
            clear = obstacle_clearance_m(pos, self.obstacles, t_s)
            for i, j in zip(*np.nonzero(clear < self.radius_m)):
                now.add(("obstacle", int(i), self.obstacles[j].obstacle_id))
            if airborne.any():
                self.min_clear = min(self.min_clear, float(clear[airborne].min()))
        if self.zones:
            nfz = no_fly_clearance_m(pos, self.zones)
            for i, j in zip(*np.nonzero(nfz < 0.0)):
                now.add(("no_fly_zone", int(i), self.zones[j].zone_id))
            if airborne.any():
                self.min_no_fly = min(self.min_no_fly, float(nfz[airborne].min()))
        for key in now - self._contacts:
            self.onsets[key] = self.onsets.get(key, 0) + 1
        self._contacts = now
        # the goal, from the mission phase's start to its time limit, on true positions
        if (self.mission_t0 is None or self.goal_t is not None
                or t_s - self.mission_t0 > self.time_limit_s + 1e-9):
            return
        inside = bool(np.all(np.linalg.norm(pos - self.slots, axis=1) <= self.goal_radius_m))
        if not inside:
            self._in_goal_since = None
            return
        if self._in_goal_since is None:
            self._in_goal_since = t_s
        if t_s - self._in_goal_since >= self.hold_s - 1e-9:
            self.goal_t = t_s

    def scores(self, sim_contacts: Sequence[Any], mission: Mission) -> dict[str, Any]:
        """The flight's truth scores (TRUTH_FIELDS but failed, failure and the filter's)."""
        theirs: dict[tuple[str, int, int], int] = {}
        for c in sim_contacts:
            key = (c.kind, c.vehicle, c.other)
            theirs[key] = theirs.get(key, 0) + 1
        keys = set(theirs) | set(self.onsets)
        count = {k: max(theirs.get(k, 0), self.onsets.get(k, 0)) for k in keys}
        bound = SEPARATION_SHARE * mission.safety.d_safe_vehicle_m
        sep = _finite(self.min_sep)
        clear = _finite(self.min_clear)
        return {
            "collisions": sum(v for k, v in count.items() if k[0] != "no_fly_zone"),
            "no_fly_entries": sum(v for k, v in count.items() if k[0] == "no_fly_zone"),
            "min_separation_m": sep,
            "separation_ok": None if sep is None else bool(self.min_sep >= bound),
            "min_clearance_m": clear,
            "clearance_ok": None if clear is None else bool(self.min_clear >= CLEARANCE_OK_M),
            "min_no_fly_clearance_m": _finite(self.min_no_fly),
            "completed": self.goal_t is not None,
            "truth_time_to_goal_s": (None if self.goal_t is None or self.mission_t0 is None
                                     else round(self.goal_t - self.mission_t0, 2)),
            "truth_window_s": (None if self.mission_t0 is None
                               else [self.mission_t0, self.mission_t1]),
        }

    def _tracks(self, t_s: float) -> None:
        assert self.tracker is not None
        est = [tr for tr in self.tracker.tracks if tr.confirmed]
        if not est or not self.obstacles:
            return
        truth = obstacle_centres(self.obstacles, t_s)
        p = np.array([tr.position_at(t_s)[0] for tr in est])
        d = np.linalg.norm(p[:, None, :] - truth[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(np.where(d <= TRACK_MATCH_M, d, 1e6))
        for r, c in zip(rows.tolist(), cols.tolist()):
            if d[r, c] > TRACK_MATCH_M:
                continue
            self.track_sq.append(float(d[r, c]) ** 2)
            tid, oid = est[r].track_id, self.obstacles[c].obstacle_id
            if tid in self.owner and self.owner[tid] != oid:
                self.swaps += 1
            self.owner[tid] = oid


def _finite(x: float, digits: int = 3) -> float | None:
    return round(float(x), digits) if math.isfinite(x) else None


def filter_active_share(result: Any) -> float | None:
    """The share of vehicle-ticks in which the safety filter changed the planner's command,
    as the flight result reports it (``result.safety["active_share"]``), or None."""
    safety = getattr(result, "safety", None)
    if not isinstance(safety, Mapping):
        return None
    share = safety.get("active_share")
    if isinstance(share, bool) or not isinstance(share, (int, float)):
        return None
    return round(float(share), 4) if math.isfinite(share) else None


def failed_row(job: Job, reason: str, seed: int | None = None) -> dict[str, Any]:
    """The row of a job that could not be flown: every field, no scores."""
    row: dict[str, Any] = {k: None for k in ROW_FIELDS}
    row.update({"mission": job.mission, "planner": job.planner, "repeat": job.repeat,
                "seed": seed, "failed": True, "failure": reason, "completed": False,
                "success": False, "reason": reason, "truth_collisions": [], "encounters": []})
    return row


def run_job(job: Job) -> dict[str, Any]:
    """Fly one job and score it; a pure function of the job. A job that cannot be built
    or flown gives a row marked failed, with the reason, instead of raising."""
    seed: int | None = None
    try:
        mission, scenario, budget_s = _mission_for(job)
        seed = scenario.sensor.seed
        return _fly(job, mission, scenario, budget_s)
    except Exception as exc:  # one job's failure is its row, not the evaluation's end
        return failed_row(job, f"{type(exc).__name__}: {exc}", seed)


def _fly(job: Job, mission: Mission, scenario: Any, budget_s: float) -> dict[str, Any]:
    truth_path = None if job.truth_path is None else Path(job.truth_path)
    harness = Lockstep(mission, scenario, seed=scenario.sensor.seed, truth_path=truth_path)
    w0 = time.perf_counter()
    harness.open()
    try:
        fleet = Fleet(mission, harness.links(), build_planner(mission), clock=harness.clock)
        s = _Sampler(harness, fleet, mission)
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
    truth = s.scores(harness.collisions(), mission)
    # time to goal on truth, as the truth score has it; "unreachable" when the planner said
    # so and the truth never had the goal held (the fleet's own judgement is on estimates)
    unreachable = fleet.tick.unreachable is not None and not truth["completed"]
    plan = np.array(result.plan_compute_s) if result.plan_compute_s else np.zeros(1)
    ended = next((p for p in _PLANNER_ENDED if p in result.reason), None)
    row: dict[str, Any] = {
        "mission": job.mission, "planner": job.planner, "repeat": job.repeat,
        "seed": scenario.sensor.seed, **counts,
        "time_to_goal_s": (truth["truth_time_to_goal_s"] if truth["completed"] else
                           ("unreachable" if unreachable else None)),
        "path_length_m": round(s.path_m, 2),
        "track_rmse_m": (round(math.sqrt(float(np.mean(s.track_sq))), 3) if s.track_sq
                         else None),
        "track_swaps": s.swaps,
        "failed": ended is not None,
        "failure": result.reason if ended is not None else None,
        **truth,
        "filter_active_share": filter_active_share(result),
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
        futures = {pool.submit(run_job, j): j for j in jobs}
        for f in as_completed(futures):
            try:
                yield f.result()
            except Exception as exc:  # the worker died (run_job itself does not raise)
                yield failed_row(futures[f], f"worker: {type(exc).__name__}: {exc}")


def _run_dask(jobs: Sequence[Job], address: str) -> Iterator[dict[str, Any]]:
    from dask.distributed import Client
    from dask.distributed import as_completed as dask_completed

    with Client(address, timeout="30s") as client:
        futures = client.map(run_job, list(jobs), pure=False)
        job_of = {f.key: j for f, j in zip(futures, jobs)}
        for f in dask_completed(futures):
            try:
                yield f.result()
            except OSError:
                raise
            except Exception as exc:  # the worker died (run_job itself does not raise)
                yield failed_row(job_of[f.key], f"worker: {type(exc).__name__}: {exc}")


def evaluate(suite: Suite, planners: Sequence[str], repeats: int = 1, workers: int = 1,
             dask: str | None = None, fast: bool = False,
             progress: Callable[[int, int, dict[str, Any]], None] | None = None,
             truth_dir: Path | None = None) -> list[dict[str, Any]]:
    """Every job's row, sorted by (mission, planner, repeat); with ``truth_dir`` each
    job's truth log too (:func:`truth_path_of`)."""
    if truth_dir is not None:
        Path(truth_dir).mkdir(parents=True, exist_ok=True)
    jobs = jobs_for(suite, planners, repeats, fast, truth_dir)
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
        out.append((label, [_num(_total(by[p], key) / reps[p]) for p in planners]))
    out.append(("Goals: reached / unreachable / not", [
        "{} / {} / {}".format(
            sum(isinstance(r["time_to_goal_s"], float) for r in by[p]),
            sum(r["time_to_goal_s"] == "unreachable" for r in by[p]),
            sum(r["time_to_goal_s"] is None for r in by[p])) for p in planners]))
    out.append(("Mean time to goal (s)", [_mean([r["time_to_goal_s"] for r in by[p]
                                                  if isinstance(r["time_to_goal_s"], float)])
                                           for p in planners]))
    out.append(("Mean path length (m)", [_mean([r["path_length_m"] for r in by[p]
                                                if r["path_length_m"] is not None])
                                          for p in planners]))
    out.append(("Track RMSE (m)", [_mean([r["track_rmse_m"] for r in by[p]
                                           if r["track_rmse_m"] is not None], 3)
                                    for p in planners]))
    out.append(("Track swaps", [str(_total(by[p], "track_swaps")) for p in planners]))
    if any(r.get("failed") for r in rows):  # jobs that could not be flown, or faulted
        out.append(("Failed flights", [str(sum(bool(r.get("failed")) for r in by[p]))
                                       for p in planners]))
    return out


def _total(rows: Sequence[dict[str, Any]], key: str) -> int:
    """The sum of a count over the rows that have it (a failed job's row has none)."""
    return sum(r[key] for r in rows if r.get(key) is not None)


SUMMARY_COLUMNS = ("planner", "flights", "failed", "collisions", "separation violations",
                   "clearance violations", "completed", "median time to goal (s)",
                   "median filter share")


def summary(rows: Sequence[dict[str, Any]], planners: Sequence[str]
            ) -> list[dict[str, Any]]:
    """Per planner, over every mission and repeat, from the truth scores: flights, failed
    ones, collisions (summed), flights whose separation or clearance was not ok,
    completion (share of flights), the median truth time to goal of completed flights,
    the median filter share (None where no flight reported one)."""
    out = []
    for p in planners:
        mine = [r for r in rows if r["planner"] == p]
        times = [r["truth_time_to_goal_s"] for r in mine
                 if r.get("completed") and r.get("truth_time_to_goal_s") is not None]
        shares = [r["filter_active_share"] for r in mine
                  if r.get("filter_active_share") is not None]
        out.append({
            "planner": p, "flights": len(mine),
            "failed": sum(bool(r.get("failed")) for r in mine),
            "collisions": _total(mine, "collisions"),
            "separation_violations": sum(r.get("separation_ok") is False for r in mine),
            "clearance_violations": sum(r.get("clearance_ok") is False for r in mine),
            "completed": sum(bool(r.get("completed")) for r in mine),
            "completion_pct": (100.0 * sum(bool(r.get("completed")) for r in mine) / len(mine)
                               if mine else None),
            "median_time_to_goal_s": float(np.median(times)) if times else None,
            "median_filter_share": float(np.median(shares)) if shares else None,
        })
    return out


def summary_table(rows: Sequence[dict[str, Any]], planners: Sequence[str]) -> str:
    """:func:`summary` as a plain markdown table, then each failed job and its reason."""
    lines = ["| " + " | ".join(SUMMARY_COLUMNS) + " |",
             "|---|" + "---:|" * (len(SUMMARY_COLUMNS) - 1)]
    for s in summary(rows, planners):
        pct = "-" if s["completion_pct"] is None else f"{s['completion_pct']:.0f}%"
        med = s["median_time_to_goal_s"]
        share = s["median_filter_share"]
        lines.append("| " + " | ".join([
            s["planner"], str(s["flights"]), str(s["failed"]), str(s["collisions"]),
            str(s["separation_violations"]), str(s["clearance_violations"]),
            f"{pct} ({s['completed']})", "-" if med is None else f"{med:.1f}",
            "-" if share is None else f"{share:.3f}"]) + " |")
    failed = [r for r in rows if r.get("failed") and r["planner"] in planners]
    if failed:
        lines += ["", "Failed:", ""]
        lines += [f"* {r['mission']} / {r['planner']} / repeat {r['repeat']}: {r['failure']}"
                  for r in failed]
    return "\n".join(lines) + "\n"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:.1f}"


def _mean(xs: Sequence[float], digits: int = 1) -> str:
    return "-" if not xs else f"{float(np.mean(xs)):.{digits}f}"


def write_results(rows: Sequence[dict[str, Any]], out_dir: Path, planners: Sequence[str],
                  meta: dict[str, Any]) -> tuple[Path, Path]:
    """``results.json`` (one row per mission x planner x repeat), ``results.png``, and
    ``summary.md`` (:func:`summary_table`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    res = out_dir / "results.json"
    res.write_text(json.dumps({"meta": meta, "rows": list(rows)}, indent=1))
    (out_dir / "summary.md").write_text(summary_table(rows, planners))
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
        vals = [_total(mine, key) / reps for _label, key in TABLE_CRITERIA]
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

