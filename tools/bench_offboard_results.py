"""The results of ``tools/bench_offboard.py``: one record per flight and per NSB-only run
(each child prints one as a JSON line), and the markdown report the parent prints from
them (the tick table, the recording overhead, every flight, the notes).

Imported by ``bench_offboard.py``; run that one.
"""

from __future__ import annotations

import argparse
import math
import statistics
from dataclasses import dataclass

from bench_offboard_mission import (
    D_SAFE_VEHICLE_M,
    GOAL_DOWN_M,
    GOAL_NORTH_M,
    LARGE_N,
    PLANNER_RATE_HZ,
    SPAWN_SPACING_M,
    TARGET_N,
    TARGET_P99_MS,
    V_MAX_M_S,
    speed_for,
)
from benchlib import machine_line

__all__ = ["pct", "FlightRun", "NsbRun", "Case", "render"]


# ---------------------------------------------------------------------------- results
def pct(sorted_vals: list[float], q: float) -> float:
    """Nearest-rank percentile as ``offboard fly`` prints it (index int(q * n))."""
    if not sorted_vals:
        return math.nan
    return sorted_vals[min(len(sorted_vals) - 1, int(q * len(sorted_vals)))]


@dataclass
class FlightRun:
    """One flight (one child); times in ms unless named otherwise."""

    n: int
    record: bool
    speed: float
    time_limit_s: float
    ticks: int
    tick_median_ms: float
    tick_p99_ms: float
    tick_max_ms: float
    plan_median_ms: float
    plan_p99_ms: float
    tick_rate_hz: float  # mission ticks per vehicle second of the mission phase (rate_hz if kept)
    success: bool
    reason: str
    mission_time_s: float  # vehicle time of the mission phase (to hold, or to the abort)
    wall_s: float
    cpu_busy: float  # CPU time of the fleet process / wall time of Fleet.run (1.0 = saturated)
    min_separation_m: float
    min_obstacle_clearance_m: float
    lost: int
    left_armed: int
    log_mib: float
    sim_summary: str
    sim_collisions: int
    sim_collision_lines: list[str]
    cpu: int | None
    sim_cpu: int | None
    profiled: bool = False
    fixed_job_median_ms: float = math.nan  # see fixed_job_baseline
    fixed_job_p99_ms: float = math.nan


@dataclass
class NsbRun:
    n: int
    calls: int
    median_ms: float
    p99_ms: float
    max_ms: float
    paced_calls: int  # calls with --nsb-paced-gap-ms of sleep before each, as between ticks
    paced_median_ms: float
    paced_p99_ms: float
    mean_active_rows: float  # avoidance rows per vehicle per call (how busy task 1 was)
    cpu: int | None


def _fmt(x: float, nd: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{nd}f}"


def _med(vals: list[float]) -> float:
    vals = [v for v in vals if math.isfinite(v)]
    return statistics.median(vals) if vals else math.nan


Case = tuple[int, bool, float]  # (vehicles, recording, sim speed)


def _case_order(case: Case) -> tuple[int, bool, float]:
    n, rec, speed = case
    return n, not rec, -speed


def _fmt_ratio(a: float, b: float) -> str:
    return f"{a / b:.1f}x" if math.isfinite(a) and math.isfinite(b) and b > 0 else "n/a"


def render(flights: dict[Case, list[FlightRun]], nsb: dict[int, list[NsbRun]],
           args: argparse.Namespace) -> str:
    """The markdown report: the tick table, the recording overhead, every flight, notes."""
    out: list[str] = []
    reps = max((len(v) for v in flights.values()), default=0)
    nreps = max((len(v) for v in nsb.values()), default=0)
    out.append(f"### Offboard planner tick latency, telemetry in to setpoints out: medians of "
               f"{reps} flight(s) and {nreps} NSB-only run(s) per case, one core")
    out.append("")
    out.append("| vehicles | sim speed | recording | mission ticks | tick median ms "
               "| tick p99 ms | tick max ms | fixed job of the tick median, p99 ms "
               "| plan() in flight, median ms "
               "| NSB alone median ms | NSB alone p99 ms | NSB alone, paced, median ms "
               "| tick / NSB alone (median) "
               "| fleet CPU busy | target | result |")
    out.append("|---:|---:|:---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|")
    for case in sorted(flights, key=_case_order):
        n, rec, speed = case
        runs = flights[case]
        med = _med([r.tick_median_ms for r in runs])
        p99 = _med([r.tick_p99_ms for r in runs])
        nb = nsb.get(n, [])
        nmed = _med([r.median_ms for r in nb])
        np99 = _med([r.p99_ms for r in nb])
        target = n == TARGET_N and rec
        official = target and speed == speed_for(n, args)
        verdict = ""
        if target:
            verdict = "PASS" if p99 < TARGET_P99_MS else "FAIL"
            if not official:
                verdict = f"({verdict})"
        out.append(
            f"| {n} | {speed:g}x | {'on' if rec else 'off'} "
            f"| {sum(r.ticks for r in runs) // len(runs)} | {_fmt(med)} | {_fmt(p99)} "
            f"| {_fmt(_med([r.tick_max_ms for r in runs]))} "
            f"| {_fmt(_med([r.fixed_job_p99_ms for r in runs]))} "
            f"| {_fmt(_med([r.plan_median_ms for r in runs]))} "
            f"| {_fmt(nmed, 3)} | {_fmt(np99, 3)} "
            f"| {_fmt(_med([r.paced_median_ms for r in nb]), 3)} | {_fmt_ratio(med, nmed)} "
            f"| {_fmt(100 * _med([r.cpu_busy for r in runs]), 0)} % "
            f"| {f'p99 < {TARGET_P99_MS:g} ms' if target else ''} | {verdict} |")
    rec_n = args.record_size
    on = flights.get((rec_n, True, speed_for(rec_n, args)))
    off = flights.get((rec_n, False, speed_for(rec_n, args)))
    if on and off:
        out.append("")
        out.append(f"Recording overhead at {rec_n} vehicles, {speed_for(rec_n, args):g}x (the same "
                   f"flight with FlightRecorder to a temporary MCAP and tap=recorder.frame, vs "
                   f"recorder=None and no tap):")
        out.append("")
        out.append("| recording | tick median ms | tick p99 ms | mission ticks | tick rate Hz "
                   "| fleet CPU busy | log MiB |")
        out.append("|---|---:|---:|---:|---:|---:|---:|")
        vals = {}
        for label, runs in (("on", on), ("off", off)):
            vals[label] = (_med([r.tick_median_ms for r in runs]),
                           _med([r.tick_p99_ms for r in runs]),
                           _med([r.cpu_busy for r in runs]))
            out.append(f"| {label} | {_fmt(vals[label][0])} | {_fmt(vals[label][1])} "
                       f"| {sum(r.ticks for r in runs) // len(runs)} "
                       f"| {_fmt(_med([r.tick_rate_hz for r in runs]), 1)} "
                       f"| {_fmt(100 * vals[label][2], 0)} % "
                       f"| {_fmt(_med([r.log_mib for r in runs]), 1) if label == 'on' else '-'} |")
        out.append(f"| ratio on/off | {_fmt_ratio(vals['on'][0], vals['off'][0])} "
                   f"| {_fmt_ratio(vals['on'][1], vals['off'][1])} | | "
                   f"| {_fmt_ratio(vals['on'][2], vals['off'][2])} | |")
    out.append("")
    out.append("Flights (every run):")
    out.append("")
    out.append("| vehicles | speed | recording | outcome | mission phase s (vehicle) "
               "| tick rate Hz | wall s | min separation m | min obstacle clearance m "
               "| sim collisions | simulator |")
    out.append("|---:|---:|:---:|---|---:|---:|---:|---:|---:|---|---|")
    for case in sorted(flights, key=_case_order):
        n, rec, speed = case
        for r in flights[case]:
            outcome = "success" if r.success else f"FAILED: {r.reason}"
            if r.left_armed:
                outcome += f"; {r.left_armed} LEFT ARMED"
            if r.lost:
                outcome += f"; {r.lost} links lost"
            coll = str(r.sim_collisions)
            if r.sim_collision_lines:
                coll += " (" + "; ".join(r.sim_collision_lines[:3]) + (
                    "; ..." if r.sim_collisions > 3 else "") + ")"
            out.append(f"| {n} | {speed:g}x | {'on' if rec else 'off'} | {outcome} "
                       f"| {_fmt(r.mission_time_s, 1)} | {_fmt(r.tick_rate_hz, 1)} "
                       f"| {r.wall_s:.0f} | {_fmt(r.min_separation_m)} "
                       f"| {_fmt(r.min_obstacle_clearance_m)} | {coll} | {r.sim_summary} |")
    out.append("")
    out.append(
        f"Mission: vehicles on the border of a square grid {SPAWN_SPACING_M:g} m apart, "
        f"polygon formation with "
        f"{args.spacing:g} m between neighbours (d_safe_vehicle {D_SAFE_VEHICLE_M:g} m), goal "
        f"{GOAL_NORTH_M:g} m north at {-GOAL_DOWN_M:g} m, two spheres near the path, v_max "
        f"{V_MAX_M_S:g} m/s, NSB at rate_hz {PLANNER_RATE_HZ:g} of vehicle time. Sim speed 2x "
        f"below {LARGE_N} vehicles, 1x from {LARGE_N}, where the mission time limit is "
        f"{args.time_limit_large:g} s: the mission phase ends by timeout and the fleet lands "
        f"everyone, so 'FAILED: timed out ... waiting for the goal' is expected there. "
        f"Tick = FlightResult.tick_compute_s (start of the poll that received the telemetry to "
        f"the last setpoint sent), mission phase only; p99 is nearest-rank, as `offboard fly` "
        f"prints it. plan() in flight = NsbPlanner.plan inside those ticks. NSB alone: "
        f"{args.nsb_calls} calls of NsbPlanner.plan on kinematic flight-like states, reset "
        f"every {args.nsb_episode} ticks; 'paced': {args.nsb_paced_calls} more, each after a "
        f"{args.nsb_paced_gap_ms:g} ms sleep as between ticks in flight (an idle core runs the "
        f"same call several times slower). Fleet CPU busy = CPU time / wall time of Fleet.run. "
        f"A row in parentheses is a cross-check at another sim speed, not the target case. "
        f"Fixed job: after each flight, with the simulator still running, a job that never "
        f"varies (a plain interpreter loop), calibrated to the flight's tick median, "
        f"{args.fixed_job_calls} times at the tick's pace on the fleet's CPU, waiting on the "
        f"fleet's ports between jobs as the loop does: the machine's own tail at that median "
        f"(see fixed_job_baseline).")
    some = next(iter(flights.values()))[0] if flights else None
    if some is not None:
        out.append(f"Fleet child on CPU {some.cpu}, simulator on CPU {some.sim_cpu}.")
    out.append(machine_line(("numpy", "numba", "pymavlink", "mcap")))
    return "\n".join(out)
