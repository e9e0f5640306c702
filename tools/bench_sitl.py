"""Benchmark of the bundled SITL (``sitl_sim``): real-time factor, physics rate and memory.

For each fleet size (``--sizes``, default 1,10,50,100) it measures, in one run:

1. **Telemetry RTF**: the real-time factor of ``run(endpoint, speed=None, duration_s=D)``
   in-process with the endpoint's default telemetry streams (HEARTBEAT 1 Hz, SYS_STATUS
   2 Hz, ATTITUDE 50 Hz, LOCAL_POSITION_NED 30 Hz, GLOBAL_POSITION_INT 10 Hz,
   EXTENDED_SYS_STATE 5 Hz = 98 messages per vehicle-second) on every vehicle link plus
   the GCS copy. A separate drain process (multiprocessing, spawn) binds every client
   port and the GCS port and counts what really arrives; the table shows the messages
   received per vehicle per second of vehicle time on each link (expect about 98).
2. **Physics rate**: ``Simulation.step`` alone (no sockets), shown as steps/s and as
   real-time factor (steps/s x dt).
3. **Memory**: peak RSS (``ru_maxrss``) of the process that ran the size, the RSS after
   imports for reference, and the tracemalloc peak of the Python heap (measured in a
   separate, shorter pass afterwards, because tracing slows Python down).

In both timed cases every vehicle is armed and hovering: ``arm(True)``, ``takeoff`` to
MIS_TAKEOFF_ALT, then ``--warmup`` vehicle seconds of physics before the clock starts.

Each (size, repeat) runs in a fresh child process (``--one N``) pinned to one CPU
(``os.sched_setaffinity``), with the drain process pinned to another CPU when there
is one; the parent collects one JSON line per child and prints medians over
``--repeats``, because shared machines are noisy. The output is a markdown table for
the Benchmarks page with PASS/FAIL against the targets (>= 15x at 10 vehicles and >= 5x at 100
vehicles with full telemetry), the baseline figures from the issue
(gym-pybullet-drones: 2.1x at 10 drones, 0.8x at 80) and one line describing the machine.

Run from the repository root::

    python tools/bench_sitl.py                         # sizes 1,10,50,100, 3 repeats
    python tools/bench_sitl.py --sizes 10 --repeats 5 --duration 10
    python tools/bench_sitl.py --one 100 --profile /tmp/sitl100.pstats   # one child, profiled

Ports default to a range away from PX4's (sim binds 36000+i, sends to 35000+i, GCS
34550 from 34770) so a running sim on the default ports is not disturbed.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import resource
import selectors
import socket
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from multiprocessing.connection import Connection
from multiprocessing.context import SpawnProcess
from pathlib import Path
from typing import TYPE_CHECKING, Any

from benchlib import machine_line, positive, sizes_type, two_cpus

if TYPE_CHECKING:  # sitl_sim is imported lazily: the drain process must stay light
    from sitl_sim.core import Simulation
    from sitl_sim.endpoint import PortConfig

HOST = "127.0.0.1"
EXPECTED_MSGS_PER_VEHICLE_S = 1.0 + 2.0 + 50.0 + 30.0 + 10.0 + 5.0  # default streams
BASELINES: tuple[tuple[str, int, float], ...] = (
    ("gym-pybullet-drones (issue)", 10, 2.1),
    ("gym-pybullet-drones (issue)", 80, 0.8),
)
TARGETS_RTF: dict[int, float] = {10: 15.0, 100: 5.0}  # full telemetry, one core
DRAIN_QUIET_S = 0.2  # a link is drained once nothing arrived for this long
DRAIN_RCVBUF = 4 << 20


# ---------------------------------------------------------------------------- drain process
def _drain_main(ports: list[int], gcs_port: int | None, cpu: int | None,
                conn: Connection) -> None:
    """Bind ``ports`` (vehicle i on ports[i]) and the GCS port; count datagrams on command.

    Protocol on ``conn``: sends ("ready", None) once bound (or ("error", text)); on
    "count" it reads until the links are quiet, replies ("counts", dict) and resets;
    on "stop" it does the same and exits.
    """
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    sel = selectors.DefaultSelector()
    socks: list[socket.socket] = []
    try:
        for port in [*ports, *([gcs_port] if gcs_port is not None else [])]:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, DRAIN_RCVBUF)
            try:
                s.bind((HOST, port))
            except OSError as exc:
                s.close()
                raise OSError(f"drain cannot bind UDP {HOST}:{port}: {exc.strerror}") from exc
            s.setblocking(False)
            sel.register(s, selectors.EVENT_READ, len(socks))
            socks.append(s)
    except OSError as exc:
        conn.send(("error", str(exc)))
        for s in socks:
            s.close()
        return
    n_vehicle = len(ports)
    counts = [0] * len(socks)
    bad = [0]  # frames that are not MAVLink or carry another vehicle's system id
    gcs_sysids: set[int] = set()
    buf = bytearray(65536)

    def read_ready(timeout_s: float) -> int:
        got = 0
        for key, _ in sel.select(timeout_s):
            idx: int = key.data
            s = socks[idx]
            while True:
                try:
                    nbytes = s.recv_into(buf)
                except (BlockingIOError, InterruptedError):
                    break
                got += 1
                counts[idx] += 1
                magic = buf[0]
                sysid = buf[5] if magic == 0xFD else buf[3] if magic == 0xFE else -1
                if nbytes < 8 or sysid < 0:
                    bad[0] += 1
                elif idx < n_vehicle:
                    if sysid != idx + 1:
                        bad[0] += 1
                else:
                    gcs_sysids.add(sysid)
        return got

    def report() -> None:
        quiet_since = time.monotonic()
        while time.monotonic() - quiet_since < DRAIN_QUIET_S:
            if read_ready(DRAIN_QUIET_S / 4):
                quiet_since = time.monotonic()
        conn.send(("counts", {
            "vehicle": counts[:n_vehicle],
            "gcs": counts[n_vehicle] if gcs_port is not None else 0,
            "gcs_sysids": len(gcs_sysids),
            "bad": bad[0],
        }))
        counts[:] = [0] * len(counts)
        bad[0] = 0
        gcs_sysids.clear()

    conn.send(("ready", None))
    try:
        while True:
            read_ready(0.05)
            if conn.poll():
                cmd = conn.recv()
                report()
                if cmd == "stop":
                    break
    finally:
        for s in socks:
            s.close()


class Drain:
    """Handle of the drain process; a context manager that starts it and waits until bound."""

    def __init__(self, ports: PortConfig, n: int, cpu: int | None) -> None:
        self._args = ([ports.client_base_port + i for i in range(n)], ports.gcs_port, cpu)
        self._conn: Connection | None = None
        self._proc: SpawnProcess | None = None

    def __enter__(self) -> "Drain":
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_drain_main, args=(*self._args, child), daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        ready = parent.poll(60.0)
        kind, detail = parent.recv() if ready else ("error", "drain did not start within 60 s")
        if kind != "ready":
            self.__exit__()
            raise RuntimeError(str(detail))
        return self

    def counts(self, cmd: str = "count") -> dict[str, Any]:
        assert self._conn is not None
        self._conn.send(cmd)
        if not self._conn.poll(120.0):
            raise RuntimeError("drain process did not report its counts")
        kind, detail = self._conn.recv()
        assert kind == "counts", kind
        return dict(detail)

    def __exit__(self, *exc: object) -> None:
        if self._proc is not None:
            if self._proc.is_alive():
                try:
                    self.counts("stop")
                except (RuntimeError, OSError, EOFError):
                    pass
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5.0)
        if self._conn is not None:
            self._conn.close()


# ---------------------------------------------------------------------------- one size (child)
@dataclass
class Result:
    """What one child measures for one fleet size; one JSON line."""

    n: int
    dt_s: float
    telemetry_vehicle_s: float
    telemetry_wall_s: float
    telemetry_rtf: float
    tx_frames: int
    rx_vehicle_link: int
    rx_gcs_link: int
    rx_min_vehicle: int  # the least any one vehicle's client port received
    gcs_sysids: int
    rx_bad: int
    physics_steps: int
    physics_wall_s: float
    physics_steps_per_s: float
    physics_rtf: float
    rss_import_mib: float
    rss_peak_mib: float
    tracemalloc_peak_mib: float  # NaN when skipped
    cpu: int | None
    drain_cpu: int | None
    profiled: bool = False

    @property
    def rx_vehicle_per_vs(self) -> float:
        return self.rx_vehicle_link / (self.n * self.telemetry_vehicle_s)

    @property
    def rx_gcs_per_vs(self) -> float:
        return self.rx_gcs_link / (self.n * self.telemetry_vehicle_s)


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


SIGNING_KEY: bytes | None = None  # set by --signing


def _hovering_sim(n: int, warmup_s: float, check: bool = True) -> Simulation:
    """N default-scenario vehicles, armed, taken off and hovering after ``warmup_s``."""
    from sitl_sim.core import Simulation
    from sitl_sim.scenario import default_scenario

    scenario = default_scenario(n)
    if SIGNING_KEY is not None:  # --signing: every vehicle signs its telemetry
        from dataclasses import replace

        scenario = replace(scenario, vehicles=tuple(replace(v, signing_key=SIGNING_KEY)
                                                    for v in scenario.vehicles))
    sim = Simulation(scenario)
    for ap in sim.autopilots:
        ap.arm(True)
        ap.takeoff(math.nan, sim.origin.alt_m)
    sim.step(round(warmup_s / sim.dt_s))
    if check and (not sim.armed.all() or sim.on_ground.any()):
        raise RuntimeError(f"{n} vehicles did not take off during the {warmup_s} s warm-up")
    return sim


def _telemetry_run(n: int, ports: PortConfig, warmup_s: float, duration_s: float,
                   profile: Path | None = None) -> tuple[float, float, float, int]:
    """Returns (vehicle seconds, wall seconds, RTF from run(), frames sent)."""
    from sitl_sim.endpoint import MavlinkEndpoint, run

    sim = _hovering_sim(n, warmup_s)
    with MavlinkEndpoint(sim, ports) as endpoint:
        t0 = sim.t_s
        w0 = time.perf_counter()
        if profile is None:
            rtf = run(endpoint, speed=None, duration_s=duration_s)
        else:
            import cProfile

            prof = cProfile.Profile()
            rtf = prof.runcall(run, endpoint, speed=None, duration_s=duration_s)
            prof.dump_stats(str(profile))
        wall = time.perf_counter() - w0
        return sim.t_s - t0, wall, rtf, endpoint.stats().tx_frames


def _physics_run(n: int, warmup_s: float, duration_s: float) -> tuple[int, float, float]:
    """Returns (steps, wall seconds, dt)."""
    sim = _hovering_sim(n, warmup_s)
    steps = max(1, round(duration_s / sim.dt_s))
    w0 = time.perf_counter()
    sim.step(steps)
    return steps, time.perf_counter() - w0, sim.dt_s


def _tracemalloc_peak_mib(n: int, ports: PortConfig, duration_s: float) -> float:
    """Peak traced Python heap while building a size-N sim and endpoint and running it."""
    import tracemalloc

    from sitl_sim.endpoint import MavlinkEndpoint, run

    tracemalloc.start()
    try:
        sim = _hovering_sim(n, 0.5, check=False)
        with MavlinkEndpoint(sim, ports) as endpoint:
            run(endpoint, speed=None, duration_s=duration_s)
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def measure_one(n: int, args: argparse.Namespace) -> Result:
    """Measure one fleet size in this process (the ``--one N`` child)."""
    cpu: int | None = args.cpu
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    ports = _ports_of(args)
    _check_ports(ports, n)
    # import everything and compile the numba kernels outside the timed runs
    _hovering_sim(min(n, 2), 0.1, check=False)
    rss_import = _maxrss_mib()
    profile: Path | None = args.profile
    with Drain(ports, n, args.drain_cpu) as drain:
        vs, wall, rtf, tx = _telemetry_run(n, ports, args.warmup, args.duration, profile)
        rx = drain.counts()
        steps, pwall, dt = _physics_run(n, args.warmup, args.physics_duration)
        rss_peak = _maxrss_mib()
        tm_peak = math.nan
        if args.tracemalloc_duration > 0:
            tm_peak = _tracemalloc_peak_mib(n, ports, args.tracemalloc_duration)
            drain.counts()
    return Result(
        n=n, dt_s=dt, telemetry_vehicle_s=vs, telemetry_wall_s=wall, telemetry_rtf=rtf,
        tx_frames=tx, rx_vehicle_link=sum(rx["vehicle"]), rx_gcs_link=rx["gcs"],
        rx_min_vehicle=min(rx["vehicle"]), gcs_sysids=rx["gcs_sysids"], rx_bad=rx["bad"],
        physics_steps=steps, physics_wall_s=pwall, physics_steps_per_s=steps / pwall,
        physics_rtf=steps / pwall * dt, rss_import_mib=rss_import, rss_peak_mib=rss_peak,
        tracemalloc_peak_mib=tm_peak, cpu=cpu, drain_cpu=args.drain_cpu,
        profiled=profile is not None,
    )


def _check_ports(ports: PortConfig, n: int) -> None:
    """The three port ranges (sim binds, client ports, GCS pair) must not overlap."""
    ranges = {
        "sim bind": range(ports.base_port, ports.base_port + n),
        "client": range(ports.client_base_port, ports.client_base_port + n),
        "gcs": range(ports.gcs_port or 0, (ports.gcs_port or 0) + 1),
        "gcs bind": range(ports.gcs_bind_port, ports.gcs_bind_port + 1),
    }
    names = list(ranges)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            ra, rb = ranges[a], ranges[b]
            if ra.start < rb.stop and rb.start < ra.stop:
                raise SystemExit(f"bench_sitl: {a} ports {ra.start}..{ra.stop - 1} overlap "
                                 f"{b} ports {rb.start}..{rb.stop - 1} at {n} vehicles")


# ---------------------------------------------------------------------------- parent
def _child_cmd(n: int, args: argparse.Namespace, cpu: int | None,
               drain_cpu: int | None) -> list[str]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--one", str(n),
           "--duration", str(args.duration), "--physics-duration", str(args.physics_duration),
           "--warmup", str(args.warmup), "--tracemalloc-duration", str(args.tracemalloc_duration),
           "--base-port", str(args.base_port), "--client-base-port", str(args.client_base_port),
           "--gcs-port", str(args.gcs_port), "--gcs-bind-port", str(args.gcs_bind_port)]
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    if drain_cpu is not None:
        cmd += ["--drain-cpu", str(drain_cpu)]
    if args.signing:
        cmd.append("--signing")
    return cmd


def _run_child(cmd: list[str]) -> Result:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise SystemExit(f"bench_sitl: child failed ({proc.returncode}): {' '.join(cmd)}\n"
                         f"{proc.stderr[-4000:]}")
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        raise SystemExit(f"bench_sitl: child printed no result\n{proc.stdout}\n{proc.stderr}")
    return Result(**json.loads(lines[-1]))


def _fmt(x: float, nd: int = 2) -> str:
    return "n/a" if math.isnan(x) else f"{x:.{nd}f}"


def _median(results: list[Result], attr: str) -> float:
    vals = [float(getattr(r, attr)) for r in results]
    vals = [v for v in vals if not math.isnan(v)]
    return statistics.median(vals) if vals else math.nan


def render(by_size: dict[int, list[Result]], args: argparse.Namespace) -> str:
    """The markdown report: results table, reference table, notes and the machine line."""
    out: list[str] = []
    repeats = max(len(v) for v in by_size.values())
    out.append(f"### SITL benchmark: medians of {repeats} runs, {args.duration:g} s vehicle "
               f"time with telemetry, {args.physics_duration:g} s physics only, one core")
    out.append("")
    out.append("| vehicles | RTF, full telemetry | (min-max) | target | result "
               "| rx msg/veh/s vehicle link | rx msg/veh/s GCS link | physics steps/s "
               "| physics RTF | peak RSS MiB (+ over imports) | Python heap peak MiB |")
    out.append("|---:|---:|---:|---:|:---:|---:|---:|---:|---:|---:|---:|")
    warnings: list[str] = []
    for n, rs in sorted(by_size.items()):
        rtfs = [r.telemetry_rtf for r in rs]
        rtf = statistics.median(rtfs)
        target = TARGETS_RTF.get(n)
        verdict = "" if target is None else ("PASS" if rtf >= target else "FAIL")
        rx_v = statistics.median(r.rx_vehicle_per_vs for r in rs)
        rx_g = statistics.median(r.rx_gcs_per_vs for r in rs)
        rss = _median(rs, "rss_peak_mib")
        out.append(
            f"| {n} | {rtf:.2f}x | {min(rtfs):.2f}-{max(rtfs):.2f} "
            f"| {'' if target is None else f'>= {target:g}x'} | {verdict} "
            f"| {rx_v:.1f} | {rx_g:.1f} "
            f"| {_median(rs, 'physics_steps_per_s'):.0f} | {_median(rs, 'physics_rtf'):.2f}x "
            f"| {rss:.0f} (+{rss - _median(rs, 'rss_import_mib'):.1f}) "
            f"| {_fmt(_median(rs, 'tracemalloc_peak_mib'))} |")
        for r in rs:
            sent = r.tx_frames
            got = r.rx_vehicle_link + r.rx_gcs_link
            low = r.rx_min_vehicle / r.telemetry_vehicle_s < 0.95 * EXPECTED_MSGS_PER_VEHICLE_S
            if got < sent or r.rx_bad or low or r.gcs_sysids != n:
                warnings.append(f"n={n}: sent {sent} frames, received {got} "
                                f"({r.rx_bad} bad, GCS saw {r.gcs_sysids}/{n} systems, "
                                f"weakest vehicle {r.rx_min_vehicle / r.telemetry_vehicle_s:.1f}"
                                f" msg/s)")
    out.append("")
    out.append("| reference | vehicles | RTF |")
    out.append("|---|---:|---:|")
    for name, n, rtf in BASELINES:
        out.append(f"| {name} | {n} | {rtf:g}x |")
    for n, rtf in sorted(TARGETS_RTF.items()):
        out.append(f"| target, full telemetry, one core | {n} | >= {rtf:g}x |")
    out.append("")
    out.append(f"Telemetry check: expected about {EXPECTED_MSGS_PER_VEHICLE_S:g} msg per "
               f"vehicle-second on each link (HEARTBEAT 1 + SYS_STATUS 2 + ATTITUDE 50 + "
               f"LOCAL_POSITION_NED 30 + GLOBAL_POSITION_INT 10 + EXTENDED_SYS_STATE 5 Hz).")
    out.extend(f"WARNING telemetry loss: {w}" for w in warnings)
    r0 = next(iter(by_size.values()))[0]
    out.append(f"Sim on CPU {r0.cpu}, drain process on CPU {r0.drain_cpu}; vehicles armed and "
               f"hovering; peak RSS includes the interpreter, numpy, numba and pymavlink "
               f"(after imports and JIT: {_median(_all(by_size), 'rss_import_mib'):.0f} MiB).")
    out.append(machine_line(("numpy", "numba", "pymavlink")))
    return "\n".join(out)


def _all(by_size: dict[int, list[Result]]) -> list[Result]:
    return [r for rs in by_size.values() for r in rs]


def run_all(args: argparse.Namespace) -> int:
    sizes: list[int] = args.sizes
    for n in sizes:
        _check_ports(_ports_of(args), n)
    cpu, drain_cpu = two_cpus()
    by_size: dict[int, list[Result]] = {n: [] for n in sizes}
    t_start = time.monotonic()
    for rep in range(args.repeats):  # interleave sizes so slow phases of the box spread out
        for n in sizes:
            r = _run_child(_child_cmd(n, args, cpu, drain_cpu))
            by_size[n].append(r)
            print(f"bench_sitl: n={n:<4d} run {rep + 1}/{args.repeats}: "
                  f"telemetry RTF {r.telemetry_rtf:6.2f}x "
                  f"(rx {r.rx_vehicle_per_vs:5.1f} / {r.rx_gcs_per_vs:5.1f} msg/veh/s), "
                  f"physics RTF {r.physics_rtf:6.2f}x, peak RSS {r.rss_peak_mib:.0f} MiB, "
                  f"heap peak {_fmt(r.tracemalloc_peak_mib)} MiB "
                  f"[{time.monotonic() - t_start:.0f} s]", file=sys.stderr, flush=True)
    if args.json is not None:
        args.json.write_text("".join(json.dumps(asdict(r)) + "\n"
                                     for rs in by_size.values() for r in rs))
    print(render(by_size, args))
    return 0


def _ports_of(args: argparse.Namespace) -> PortConfig:
    from sitl_sim.endpoint import PortConfig

    return PortConfig(host=HOST, base_port=args.base_port,
                      client_base_port=args.client_base_port, gcs_port=args.gcs_port,
                      gcs_bind_port=args.gcs_bind_port)


# ---------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=sizes_type(1, '1,10,50,100'), default=[1, 10, 50, 100], metavar="N,N,...")
    p.add_argument("--repeats", type=int, default=3, metavar="R")
    p.add_argument("--duration", type=positive, default=5.0, metavar="D",
                   help="vehicle seconds of the telemetry run (default 5)")
    p.add_argument("--physics-duration", type=positive, default=10.0, metavar="D",
                   help="vehicle seconds of the physics-only run (default 10)")
    p.add_argument("--warmup", type=positive, default=3.0, metavar="S",
                   help="vehicle seconds from takeoff to the start of the clock (default 3)")
    p.add_argument("--tracemalloc-duration", type=float, default=1.0, metavar="S",
                   help="vehicle seconds of the traced heap pass; 0 skips it (default 1)")
    p.add_argument("--base-port", type=int, default=36000, help="sim binds BASE+i")
    p.add_argument("--client-base-port", type=int, default=35000,
                   help="sim sends to CLIENT_BASE+i; the drain binds them")
    p.add_argument("--gcs-port", type=int, default=34550)
    p.add_argument("--gcs-bind-port", type=int, default=34770)
    p.add_argument("--json", type=Path, default=None, metavar="PATH",
                   help="also write every run's raw result as JSON lines")
    child = p.add_argument_group("child mode (used by the parent, or by hand for profiling)")
    p.add_argument("--signing", action="store_true",
                   help="MAVLink 2 signing on every vehicle (a fixed test key)")
    child.add_argument("--one", type=int, default=None, metavar="N",
                       help="measure N vehicles once in this process and print one JSON line")
    child.add_argument("--cpu", type=int, default=None, help="pin this process to CPU")
    child.add_argument("--drain-cpu", type=int, default=None, help="pin the drain to CPU")
    child.add_argument("--profile", type=Path, default=None, metavar="PATH.pstats",
                       help="with --one: cProfile the telemetry run, write stats, print top 15")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.repeats < 1:
        raise SystemExit("bench_sitl: --repeats must be >= 1")
    if args.one is None:
        if args.profile is not None:
            raise SystemExit("bench_sitl: --profile needs --one N")
        return run_all(args)
    if args.one < 1:
        raise SystemExit("bench_sitl: --one must be >= 1")
    if args.signing:
        global SIGNING_KEY
        SIGNING_KEY = bytes(range(32))
    result = measure_one(args.one, args)
    print(json.dumps(asdict(result)), flush=True)
    if args.profile is not None:
        import pstats

        print(f"bench_sitl: telemetry RTF under cProfile {result.telemetry_rtf:.2f}x, "
              f"{result.telemetry_vehicle_s:g} vehicle s", file=sys.stderr)
        pstats.Stats(str(args.profile), stream=sys.stderr).sort_stats("tottime").print_stats(15)
    return 0


if __name__ == "__main__":
    sys.exit(main())
