"""Benchmark of the offboard planner service: tick latency in real flights, NSB alone, recording.

For each fleet size (``--sizes``, default 4,20,100) it measures, in one run:

1. **Tick latency in flight**: a generated mission (vehicles on the border of a square
   grid, 4 m apart, see :func:`bench_offboard_mission.spawn_grid`; a ``polygon``
   formation with ``--spacing`` m (default 3) between neighbours, > d_safe_vehicle_m = 2;
   goal 40 m north; two spherical obstacles on the tracks of two vehicles; v_max 4 m/s;
   planner at rate_hz 25) flown
   against ``python -m sitl_sim --mission FILE --speed S`` with ``Fleet(...).run()``
   in-process, ``MavlinkLink``s, ``NsbPlanner`` and a ``FlightRecorder`` to a temporary
   file, wired exactly as ``offboard fly`` does. The
   figure is ``FlightResult.tick_compute_s``: from the start of the poll that received
   the telemetry to after the last setpoint was sent, for every mission-phase tick
   (median and p99, ms). The column "plan()" is the part of it spent in
   ``NsbPlanner.plan`` during the same flight (timed by a thin wrapper).
   ``S`` is 2 below 50 vehicles and 1 from 50 on (the simulator manages ~2.5x at 100).
   At >= 50 vehicles the mission's ``time_limit_s`` is ``--time-limit-large`` (default
   20 s), so the mission phase ends by timeout and the fleet lands everyone; the
   "mission ticks" column tells how many ticks each case produced.
   Beside it, the machine's own tail: after the flight, with the simulator still
   running, a job that never varies (a plain interpreter loop), calibrated to the
   flight's tick median, runs ``--fixed-job-calls`` (500) times at the tick's pace on
   the fleet's CPU, waiting on the fleet's ports between jobs as the loop does
   (:func:`fixed_job_baseline`). Its p99 is what the machine adds to a tick of that
   median whatever the code does.
2. **NSB alone**: ``NsbPlanner.plan`` on synthetic, flight-like FleetState/World of the
   same mission: the fleet starts on its spawn grid at take-off height and is moved
   kinematically by the planner's own setpoints (p += v dt at 25 Hz, plus 2 cm noise),
   restarted (``reset``) every ``--nsb-episode`` ticks; ``--nsb-calls`` timed calls after
   10 untimed ones, back to back; then ``--nsb-paced-calls`` (150) more with a
   ``--nsb-paced-gap-ms`` (25 ms) sleep before each, as between ticks in flight, because
   an idle core runs the same call 2-3x slower than a busy one (cold caches, clocks).
   This is the baseline: tick minus NSB = what the link layer (MAVLink parse and send,
   and the recorder's tap on every frame) adds.
3. **Recording overhead**: the ``--record-size`` (default 20) flight flown again with
   ``recorder=None`` (no tap on the links either); tick median/p99 both ways and ratio.
   Inside the tick latency are the recorder's tap on every frame in (during the poll) and
   out (the setpoints, sent inside the tick); ``recorder.setpoints``/``tick``/``scene``
   run after the latency is taken and are not in it.

Target (issue): tick p99 < 5 ms at 20 vehicles, recording on (as ``offboard fly`` flies).

Each case runs in a fresh child process (``--flight N`` / ``--nsb N``) pinned to one CPU
(``os.sched_setaffinity``); a flight child starts the simulator pinned to another CPU
when there is one. The parent prints medians over ``--repeats`` (default 1 for flights,
because a flight takes 20-60 s; NSB-only uses ``--nsb-repeats``, default 3) and a
markdown table for the Benchmarks page with the machine line. By default the ``--record-size``
case is also flown at 1x (``--no-realtime-row`` skips it), since at 2x the link carries
twice the telemetry per wall second that a real flight does (the default
``--record-size``, 100, is flown at 1x already, so there is no extra row). The default run
takes about 5 minutes on a 2-CPU machine (NSB alone ~45 s; flights: 4 and 20 vehicles
~25-35 s each at 2x, 100 vehicles ~40 s; the fixed job after each, 10 s at 2x and 20 s
at 1x). With one flight per case the
loaded cases (20 vehicles recording, 100 vehicles) vary by up to 2x between runs; use
``--repeats 3`` (~12 minutes) for figures to publish.

Ports: the fleet's links bind ``--client-base-port``+i (default 40540..), the simulator
binds ``--sim-base-port``+i (default 40700..), sends the GCS copy to ``--gcs-port``
(40690, nobody listens) from ``--gcs-bind-port`` (40695). These are passed to the
simulator explicitly instead of ``offboard fly --sitl``'s layout (sim at client+40, GCS at
client+10), which overlaps the client range beyond 10 vehicles. They are checked for
overlap at the largest size and for being free before each flight.

The generated mission and its ports are in ``bench_offboard_mission.py``, the run
records and the markdown report in ``bench_offboard_results.py``; this script runs the
children and the parent.

Run from the repository root::

    python tools/bench_offboard.py                       # 4,20,100 vehicles, ~5 min
    python tools/bench_offboard.py --sizes 20 --repeats 3
    python tools/bench_offboard.py --flight 20 --profile /tmp/tick20.pstats   # one flight, profiled
    python tools/bench_offboard.py --flight 20 --breakdown     # one flight, tick by parts
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from types import FrameType
from typing import Any

from bench_offboard_mission import (
    D_SAFE_VEHICLE_M,
    HOST,
    LARGE_N,
    PLANNER_RATE_HZ,
    TARGET_N,
    check_ports,
    check_ports_free,
    mission_toml,
    speed_for,
    time_limit_for,
)
from bench_offboard_results import Case, FlightRun, NsbRun, pct, render
from benchlib import positive, service_env, sizes_type, two_cpus


def _pin(cpu: int | None) -> None:
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})


# ---------------------------------------------------------------------------- flight (child)
def _start_sim(mission_path: Path, n: int, speed: float, args: argparse.Namespace,
               sim_cpu: int | None, stderr_path: Path) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "sitl_sim", "--mission", str(mission_path),
           "--speed", f"{speed:g}", "--host", HOST,
           "--client-base-port", str(args.client_base_port),
           "--base-port", str(args.sim_base_port),
           "--gcs-port", str(args.gcs_port), "--gcs-bind-port", str(args.gcs_bind_port)]

    def pin_sim() -> None:
        if sim_cpu is not None:
            os.sched_setaffinity(0, {sim_cpu})

    err = open(stderr_path, "w")
    # its own session, as offboard fly does: a terminal Ctrl-C reaches only the fleet, which
    # lands everyone and then stops the simulator
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True,
                            preexec_fn=pin_sim, start_new_session=True)
    err.close()
    assert proc.stdout is not None
    deadline = time.monotonic() + 120.0
    line = proc.stdout.readline()
    while "sitl-sim ready" not in line:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            raise RuntimeError(f"the simulator did not start ({line.strip() or 'no output'}):\n"
                               f"{stderr_path.read_text()[-2000:]}")
        line = proc.stdout.readline()
    return proc


STAGES = ("poll", "observe+estimate", "plan", "guard", "send")


def fixed_job_baseline(n: int, args: argparse.Namespace, job_ms: float, period_s: float,
                       count: int) -> tuple[float, float]:
    """The machine's own tail for work that never varies: (median, p99) ms.

    A fixed job (a plain interpreter loop) calibrated to ``job_ms`` runs ``count``
    times, once every ``period_s`` (the planner's tick period), on the fleet's CPU, after
    the flight and with the simulator still running. Between jobs the child waits on
    sockets bound to the fleet's ports, which still receive every vehicle's telemetry,
    and drains them, as the fleet's loop waits between ticks. Any spread of the job's
    time is the machine's (wake-ups of an idle core, other processes, the hypervisor),
    not the code's: a tick p99 below this job's p99 cannot be had on this machine at
    this tick median.
    """
    def job(k: int) -> int:  # interpreter work alone: no library threads, no allocation
        x = 0
        for i in range(k):
            x += i * i
        return x

    job(200_000)
    t0 = time.perf_counter()
    job(200_000)
    k = max(1, round(200_000 * job_ms / ((time.perf_counter() - t0) * 1e3)))
    socks = []
    for i in range(n):
        sk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sk.setblocking(False)
        try:
            sk.bind((HOST, args.client_base_port + i))
        except OSError:
            sk.close()
            continue
        socks.append(sk)
    times: list[float] = []
    try:
        due = time.perf_counter() + period_s
        while len(times) < count:
            now = time.perf_counter()
            if now >= due:
                t = time.perf_counter()
                job(k)
                times.append((time.perf_counter() - t) * 1e3)
                due += period_s
                continue
            for sk in select.select(socks, [], [], min(0.005, due - now))[0]:
                try:
                    while True:
                        sk.recv(2048)
                except BlockingIOError:
                    pass
    finally:
        for sk in socks:
            sk.close()
    times.sort()
    return statistics.median(times), pct(times, 0.99)


def breakdown(stages: list[tuple[float, float, float, float, float]], ticks: list[float]) -> str:
    """Where the mission ticks' latency went, from the fleet's own per-tick stage times
    (FlightResult.tick_stages_s); "plan" includes the hand-over to the planner's thread."""
    if not stages:
        return "bench_offboard: breakdown: no mission ticks"
    out = [f"bench_offboard: breakdown of {len(stages)} mission ticks (ms; 'tick' is the "
           f"latency, the others its parts)", "part               median     p90     p99"]
    cols = list(zip(*stages)) + [tuple(ticks)]
    for name, col in zip((*STAGES, "tick"), cols):
        vals = sorted(v * 1e3 for v in col)
        out.append(f"{name:<17s} {statistics.median(vals):7.3f} {pct(vals, 0.9):7.3f} "
                   f"{pct(vals, 0.99):7.3f}")
    return "\n".join(out)


def measure_flight(n: int, args: argparse.Namespace) -> FlightRun:
    """Fly one generated mission against the simulator (the ``--flight N`` child)."""
    _pin(args.cpu)
    check_ports(args, n)
    check_ports_free(args, n)
    from offboard.fleet import Fleet
    from offboard.harness.sitl_child import stop_sitl
    from offboard.mission import load_mission
    from offboard.service import build_links, build_planner, open_recorder, tune_for_latency

    speed = speed_for(n, args)
    limit = time_limit_for(n, args)
    record = not args.no_record
    with tempfile.TemporaryDirectory(prefix="bench_offboard_") as tmp:
        tmpd = Path(tmp)
        mpath = tmpd / f"bench_{n}.toml"
        text = mission_toml(n, args.client_base_port, limit, args.spacing)
        if args.signing:  # MAVLink 2 signing on every link, both ends (a fixed test key)
            (tmpd / "bench.key").write_text(bytes(range(32)).hex())
            text = text.replace("[mission]\n", '[mission]\nsigning_key_file = "bench.key"\n', 1)
        mpath.write_text(text)
        mission = load_mission(mpath)

        # as offboard fly does it (offboard.commands.fly)
        log_path = tmpd / f"bench_{n}.mcap"
        recorder = open_recorder(mission, log_path) if record else None
        links = build_links(mission, recorder)
        tune_for_latency()
        fleet = Fleet(mission, links, build_planner(mission), recorder=recorder, speed=speed)

        prof = None
        if args.profile is not None:  # profile every pass of the loop in the mission phase
            import cProfile

            prof = cProfile.Profile()
            spin = fleet.loop.spin

            def profiled_spin(timeout_wall_s: float = 0.005) -> None:
                if fleet.phase != "mission":
                    return spin(timeout_wall_s)
                prof.enable()
                try:
                    return spin(timeout_wall_s)
                finally:
                    prof.disable()

            fleet.loop.spin = profiled_spin  # type: ignore[method-assign]

        def _on_signal(signum: int, frame: FrameType | None) -> None:
            fleet.request_stop()

        old_int = signal.signal(signal.SIGINT, _on_signal)
        old_term = signal.signal(signal.SIGTERM, _on_signal)
        sim_err = tmpd / "sim.stderr"
        sim = None
        fixed = (math.nan, math.nan)
        try:
            sim = _start_sim(mpath, n, speed, args, args.sim_cpu, sim_err)
            w0 = time.perf_counter()
            c0 = time.process_time()
            result = fleet.run()
            wall = time.perf_counter() - w0
            busy = (time.process_time() - c0) / wall
            if args.fixed_job_calls > 0 and result.tick_compute_s:
                job_ms = (args.fixed_job_ms if args.fixed_job_ms is not None
                          else 1e3 * statistics.median(result.tick_compute_s))
                fixed = fixed_job_baseline(n, args, job_ms, 1.0 / PLANNER_RATE_HZ / speed,
                                           args.fixed_job_calls)
        finally:
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
            if sim is not None:
                stop_sitl(sim)
            if recorder is not None:
                recorder.close()
        sim_lines = sim_err.read_text().splitlines() if sim_err.exists() else []
        summary = next((ln for ln in reversed(sim_lines) if "stopped at" in ln), "")
        collision_lines = [ln.removeprefix("sitl-sim: ") for ln in sim_lines
                           if "collision t=" in ln]
        log_mib = log_path.stat().st_size / 2**20 if log_path.exists() else 0.0
        if prof is not None:
            prof.dump_stats(str(args.profile))
        if args.breakdown:
            print(breakdown(result.tick_stages_s, result.tick_compute_s), file=sys.stderr)
            print(f"fixed job (at the tick's pace): median "
                  f"{fixed[0]:.3f} ms, p99 {fixed[1]:.3f} ms", file=sys.stderr)
        if args.ticks_json is not None:  # every mission tick, in order, by parts (s)
            args.ticks_json.write_text(json.dumps(
                [{"tick_s": t, **dict(zip(STAGES, st)), "plan_call_s": p}
                 for t, st, p in zip(result.tick_compute_s, result.tick_stages_s,
                                     result.plan_compute_s)]))

    ticks = sorted(result.tick_compute_s)
    plans = sorted(p for p in result.plan_compute_s if math.isfinite(p))
    ticks_ms = [t * 1e3 for t in ticks]
    plans_ms = [t * 1e3 for t in plans]
    mission_vs = result.mission_phase_s
    return FlightRun(
        n=n, record=record, speed=speed, time_limit_s=limit, ticks=len(ticks),
        tick_median_ms=statistics.median(ticks_ms) if ticks_ms else math.nan,
        tick_p99_ms=pct(ticks_ms, 0.99), tick_max_ms=max(ticks_ms, default=math.nan),
        plan_median_ms=statistics.median(plans_ms) if plans_ms else math.nan,
        plan_p99_ms=pct(plans_ms, 0.99),
        tick_rate_hz=len(ticks) / mission_vs if mission_vs > 0 else math.nan,
        success=result.success, reason=result.reason, mission_time_s=mission_vs,
        wall_s=wall, cpu_busy=busy, min_separation_m=result.min_separation_m,
        min_obstacle_clearance_m=result.min_obstacle_clearance_m,
        lost=len(result.lost_vehicles), left_armed=len(result.left_armed), log_mib=log_mib,
        sim_summary=summary.removeprefix("sitl-sim: "), sim_collisions=len(collision_lines),
        sim_collision_lines=collision_lines[:20],
        cpu=args.cpu, sim_cpu=args.sim_cpu, profiled=prof is not None,
        fixed_job_median_ms=fixed[0], fixed_job_p99_ms=fixed[1],
    )


# ---------------------------------------------------------------------------- NSB alone (child)
def measure_nsb(n: int, args: argparse.Namespace) -> NsbRun:
    """Time ``NsbPlanner.plan`` alone on flight-like synthetic states (the ``--nsb N`` child)."""
    _pin(args.cpu)
    import tomllib

    import numpy as np

    from offboard.domain import FleetState
    from offboard.estimation import DeclaredWorld
    from offboard.fleet import mission_world
    from offboard.mission import parse_mission
    from offboard.planning.nsb import avoidance_task, lower_id_rule
    from offboard.service import build_planner

    text = mission_toml(n, args.client_base_port, time_limit_for(n, args), args.spacing)
    mission = parse_mission(tomllib.loads(text), f"<bench {n}>", text)
    planner = build_planner(mission)
    s = mission.safety
    names0 = tuple(v.name for v in mission.vehicles)
    fleet0 = FleetState(0.0, names0, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n),
                        np.ones(n, dtype=bool))
    world = DeclaredWorld(mission_world(mission), mission.known_obstacles).world(0.0, fleet0)
    obstacles = world.obstacles
    names = tuple(v.name for v in mission.vehicles)
    spawn = np.array([v.spawn_ned_m for v in mission.vehicles], dtype=float)
    spawn[:, 2] = -mission.takeoff_alt_m
    rng = np.random.default_rng(0)
    dt = 1.0 / mission.planner.rate_hz
    active = np.ones(n, dtype=bool)
    yaw = np.zeros(n)

    times: list[float] = []
    paced: list[float] = []
    rows = 0
    samples = 0
    pos = spawn.copy()
    vel = np.zeros((n, 3))
    t = 0.0
    back_to_back = args.nsb_calls + 10
    total = back_to_back + args.nsb_paced_calls
    for k in range(total):
        if k >= back_to_back:
            time.sleep(args.nsb_paced_gap_ms / 1e3)
        if k % args.nsb_episode == 0:  # a new mission phase from the spawn grid
            pos = spawn + rng.normal(0.0, 0.05, spawn.shape)
            vel = np.zeros((n, 3))
            t = 0.0
            planner.reset(FleetState(t, names, pos.copy(), vel.copy(), yaw, active), world)
        fleet = FleetState(t, names, pos + rng.normal(0.0, 0.02, pos.shape), vel.copy(), yaw,
                           active)
        t0 = time.perf_counter()
        sp = planner.plan(t, fleet, world)
        el = time.perf_counter() - t0
        if k >= back_to_back:
            paced.append(el)
        elif k >= 10:
            times.append(el)
            if k % 50 == 0:  # sample how many avoidance rows were active (untimed)
                J, _ = avoidance_task(fleet.pos_ned_m, obstacles, lower_id_rule(active),
                                      s.d_safe_obstacle_m, s.d_safe_vehicle_m, 1.0)
                rows += int(np.count_nonzero(np.any(J != 0.0, axis=2)))
                samples += 1
        # the vehicles follow the setpoint with a first-order lag (tau 0.3 s)
        vel = vel + (sp.vel_ned_m_s - vel) * min(1.0, dt / 0.3)
        pos = pos + vel * dt
        t += dt
    ms = sorted(x * 1e3 for x in times)
    pms = sorted(x * 1e3 for x in paced)
    return NsbRun(n=n, calls=len(ms), median_ms=statistics.median(ms), p99_ms=pct(ms, 0.99),
                  max_ms=ms[-1], paced_calls=len(pms),
                  paced_median_ms=statistics.median(pms) if pms else math.nan,
                  paced_p99_ms=pct(pms, 0.99),
                  mean_active_rows=rows / max(1, samples) / n, cpu=args.cpu)


# ---------------------------------------------------------------------------- parent
def _common_args(args: argparse.Namespace) -> list[str]:
    out = ["--spacing", str(args.spacing), "--time-limit", str(args.time_limit),
           "--time-limit-large", str(args.time_limit_large),
           "--client-base-port", str(args.client_base_port),
           "--sim-base-port", str(args.sim_base_port), "--gcs-port", str(args.gcs_port),
           "--gcs-bind-port", str(args.gcs_bind_port), "--nsb-calls", str(args.nsb_calls),
           "--nsb-episode", str(args.nsb_episode),
           "--nsb-paced-calls", str(args.nsb_paced_calls),
           "--nsb-paced-gap-ms", str(args.nsb_paced_gap_ms),
           "--fixed-job-calls", str(args.fixed_job_calls)]
    return out  # --speed is given per case


def _run_child(cmd: list[str], timeout_s: float) -> dict[str, Any]:
    """Run one child and return its JSON line. On Ctrl-C (which the child gets too, from the
    terminal) wait for it to land its fleet and stop its simulator instead of killing it."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=service_env())
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except KeyboardInterrupt:
        try:
            out, _ = proc.communicate(timeout=120)
        except (subprocess.TimeoutExpired, KeyboardInterrupt):
            proc.terminate()  # the flight child stops its simulator on SIGTERM too
            out, _ = proc.communicate(timeout=30)
        res = [ln for ln in (out or "").splitlines() if ln.startswith("{")]
        detail = ""
        if res:
            r = json.loads(res[-1])
            if "reason" in r:
                detail = (f"; the flight child ended with: {r['reason']}, "
                          f"{r['left_armed']} vehicles left armed")
        raise SystemExit(f"bench_offboard: interrupted{detail}") from None
    except subprocess.TimeoutExpired:
        proc.terminate()
        out, err = proc.communicate(timeout=120)
        raise SystemExit(f"bench_offboard: child timed out after {timeout_s:.0f} s: "
                         f"{' '.join(cmd)}\n{err[-4000:]}") from None
    if proc.returncode != 0:
        raise SystemExit(f"bench_offboard: child failed ({proc.returncode}): {' '.join(cmd)}\n"
                         f"{err[-4000:]}")
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if not lines:
        raise SystemExit(f"bench_offboard: child printed no result\n{out}\n{err[-4000:]}")
    return dict(json.loads(lines[-1]))


def run_all(args: argparse.Namespace) -> int:
    sizes: list[int] = args.sizes
    check_ports(args, max(sizes))
    cpu, sim_cpu = two_cpus()
    me = [sys.executable, str(Path(__file__).resolve())]
    pin = (["--cpu", str(cpu)] if cpu is not None else []) + (
        ["--sim-cpu", str(sim_cpu)] if sim_cpu is not None else [])
    common = _common_args(args)
    flights: dict[Case, list[FlightRun]] = {}
    nsb: dict[int, list[NsbRun]] = {n: [] for n in sizes}
    t_start = time.monotonic()

    def log(msg: str) -> None:
        print(f"bench_offboard: {msg} [{time.monotonic() - t_start:.0f} s]", file=sys.stderr,
              flush=True)

    for rep in range(args.nsb_repeats):
        for n in sizes:
            r = NsbRun(**_run_child([*me, "--nsb", str(n), *common, *pin], 600))
            nsb[n].append(r)
            log(f"NSB alone n={n:<4d} run {rep + 1}/{args.nsb_repeats}: median "
                f"{r.median_ms:.3f} ms, p99 {r.p99_ms:.3f} ms, {r.mean_active_rows:.2f} "
                f"avoidance rows/vehicle")
    cases: list[Case] = [(n, True, speed_for(n, args)) for n in sizes]
    rn = args.record_size
    if rn in sizes and not args.no_record_compare:
        cases.insert(cases.index((rn, True, speed_for(rn, args))) + 1,
                     (rn, False, speed_for(rn, args)))
    if rn in sizes and args.realtime_row and speed_for(rn, args) != 1.0:
        cases.append((rn, True, 1.0))
    for rep in range(args.repeats):  # interleave cases so slow phases of the box spread out
        for n, rec, speed in cases:
            cmd = [*me, "--flight", str(n), *common, *pin, "--speed", f"{speed:g}",
                   *([] if rec else ["--no-record"])]
            r = FlightRun(**_run_child(cmd, 1800))
            flights.setdefault((n, rec, speed), []).append(r)
            log(f"flight n={n:<4d} {speed:g}x rec={'on ' if rec else 'off'} run "
                f"{rep + 1}/{args.repeats}: {r.ticks} ticks, median {r.tick_median_ms:.2f} ms, "
                f"p99 {r.tick_p99_ms:.2f} ms (plan {r.plan_median_ms:.2f} ms), CPU busy "
                f"{100 * r.cpu_busy:.0f} %, {'success' if r.success else 'failed: ' + r.reason}"
                f", wall {r.wall_s:.0f} s")
    if args.json is not None:
        args.json.write_text(
            "".join(json.dumps({"kind": "flight", **asdict(r)}) + "\n"
                    for rs in flights.values() for r in rs)
            + "".join(json.dumps({"kind": "nsb", **asdict(r)}) + "\n"
                      for rs in nsb.values() for r in rs))
    print(render(flights, nsb, args))
    return 0


# ---------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=sizes_type(2, '4,20,100'), default=[4, 20, 100], metavar="N,N,...")
    p.add_argument("--repeats", type=int, default=1, metavar="R",
                   help="flights per case (default 1: a flight takes 20-60 s)")
    p.add_argument("--nsb-repeats", type=int, default=3, metavar="R",
                   help="NSB-only runs per size (default 3)")
    p.add_argument("--nsb-calls", type=int, default=2000, metavar="K",
                   help="timed NsbPlanner.plan calls per NSB-only run (default 2000)")
    p.add_argument("--nsb-paced-calls", type=int, default=150, metavar="K",
                   help="NSB-only: then K more calls, each after a sleep (default 150)")
    p.add_argument("--nsb-paced-gap-ms", type=float, default=25.0, metavar="MS",
                   help="NSB-only: the sleep before each paced call, the wall time between "
                        "ticks at 2x (default 25)")
    p.add_argument("--nsb-episode", type=int, default=500, metavar="K",
                   help="NSB-only: restart from the spawn grid every K ticks (default 500)")
    p.add_argument("--fixed-job-calls", type=int, default=500, metavar="K",
                   help="after each flight, a fixed job of the tick median's length K times "
                        "at the tick's pace, the machine's own tail (default 500; 0: none)")
    p.add_argument("--record-size", type=int, default=TARGET_N, metavar="N",
                   help=f"size flown again without recording (default {TARGET_N})")
    p.add_argument("--no-record-compare", action="store_true",
                   help="skip the flight without recording")
    p.add_argument("--realtime-row", action=argparse.BooleanOptionalAction, default=True,
                   help="also fly the --record-size case at 1x, as in a real flight, where "
                        "the link carries half the telemetry per wall second (default on)")
    p.add_argument("--speed", type=positive, default=None, metavar="S",
                   help=f"simulation speed for every size (default 2 below {LARGE_N} vehicles, "
                        f"1 from {LARGE_N})")
    p.add_argument("--spacing", type=positive, default=3.0, metavar="M",
                   help="polygon neighbour spacing, > d_safe_vehicle_m = 2 (default 3)")
    p.add_argument("--time-limit", type=positive, default=60.0, metavar="S",
                   help=f"mission time_limit_s below {LARGE_N} vehicles (default 60)")
    p.add_argument("--time-limit-large", type=positive, default=20.0, metavar="S",
                   help=f"mission time_limit_s from {LARGE_N} vehicles on (default 20)")
    p.add_argument("--client-base-port", type=int, default=40540,
                   help="the fleet's links bind CLIENT_BASE+i (mission client_base_port)")
    p.add_argument("--sim-base-port", type=int, default=40700, help="the simulator binds BASE+i")
    p.add_argument("--gcs-port", type=int, default=40690, help="the simulator's GCS copy goes here")
    p.add_argument("--gcs-bind-port", type=int, default=40695)
    p.add_argument("--json", type=Path, default=None, metavar="PATH",
                   help="also write every run's raw result as JSON lines")
    child = p.add_argument_group("child mode (used by the parent, or by hand for profiling)")
    child.add_argument("--flight", type=int, default=None, metavar="N",
                       help="fly N vehicles once in this process and print one JSON line")
    child.add_argument("--nsb", type=int, default=None, metavar="N",
                       help="time NsbPlanner.plan for N vehicles and print one JSON line")
    child.add_argument("--fixed-job-ms", type=positive, default=None, metavar="MS",
                       help="with --flight: the fixed job's length (default: the tick median)")
    child.add_argument("--no-record", action="store_true", help="with --flight: recorder=None")
    child.add_argument("--signing", action="store_true",
                       help="with --flight: MAVLink 2 signing on every link (a test key)")
    child.add_argument("--cpu", type=int, default=None, help="pin this process to CPU")
    child.add_argument("--sim-cpu", type=int, default=None, help="pin the simulator to CPU")
    child.add_argument("--breakdown", action="store_true",
                       help="with --flight: print where the mission ticks' latency goes "
                            "(poll, fleet_state, world, plan, send)")
    child.add_argument("--ticks-json", type=Path, default=None, metavar="PATH",
                       help="with --flight: write every mission tick's latency and parts, "
                            "in order, as JSON")
    child.add_argument("--profile", type=Path, default=None, metavar="PATH.pstats",
                       help="with --flight: cProfile every mission-phase spin, write stats, "
                            "print the top 25 by tottime")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.repeats < 1 or args.nsb_repeats < 1 or args.nsb_calls < 1 or args.nsb_episode < 1:
        raise SystemExit("bench_offboard: --repeats, --nsb-repeats, --nsb-calls and "
                         "--nsb-episode must be >= 1")
    if args.nsb_paced_calls < 0 or args.nsb_paced_gap_ms < 0:
        raise SystemExit("bench_offboard: --nsb-paced-calls and --nsb-paced-gap-ms must be >= 0")
    if args.spacing <= D_SAFE_VEHICLE_M:
        raise SystemExit(f"bench_offboard: --spacing must exceed d_safe_vehicle_m = "
                         f"{D_SAFE_VEHICLE_M:g}")
    if args.flight is not None and args.nsb is not None:
        raise SystemExit("bench_offboard: give --flight or --nsb, not both")
    if args.flight is None and args.nsb is None:
        if args.profile is not None or args.breakdown:
            raise SystemExit("bench_offboard: --profile and --breakdown need --flight N")
        return run_all(args)
    if args.nsb is not None:
        print(json.dumps(asdict(measure_nsb(args.nsb, args))), flush=True)
        return 0
    if args.flight < 2:
        raise SystemExit("bench_offboard: --flight must be >= 2")
    result = measure_flight(args.flight, args)
    print(json.dumps(asdict(result)), flush=True)
    if args.profile is not None:
        import pstats

        print(f"bench_offboard: {result.ticks} mission ticks under cProfile, median "
              f"{result.tick_median_ms:.2f} ms, p99 {result.tick_p99_ms:.2f} ms",
              file=sys.stderr)
        pstats.Stats(str(args.profile), stream=sys.stderr).sort_stats("tottime").print_stats(25)
    return 0


if __name__ == "__main__":
    sys.exit(main())
