"""Benchmark replay, report and the Foxglove views, each against its target, in one run.

1. A 4-vehicle flight of about 60 s (a square formation over 150 m, with an obstacle),
   recorded in lockstep, then read back: ``offboard replay`` (the summary) and
   ``offboard replay --check`` (the frames through the tick pipeline again), as
   multiples of real time (the log's span over the wall time). Targets: 100x and 20x.
2. ``offboard report`` on it: its wall time.
3. The Foxglove views' cost on a 20-vehicle flight (NSB, lockstep): the time the tick
   spends recording (``TickPipeline._record``, where the scene is built and handed to
   the recorder) with the views on and off, and the tick latency p99 beside it.
   Median of ``--repeat`` runs each.

    python tools/bench_replay.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

from benchlib import machine_line  # noqa: E402

from offboard.fleet.tick import TickPipeline  # noqa: E402
from offboard.harness.lockstep import fly_lockstep  # noqa: E402
from offboard.mission import load_mission  # noqa: E402
from offboard.recording.reader import read_log  # noqa: E402
from offboard.replay.check import check  # noqa: E402
from offboard.replay.summary import summarise  # noqa: E402

FOUR = """
[mission]
name = "bench_replay_4"
origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }
takeoff_alt_m = 3.0
time_limit_s = 120.0

[[vehicles]]
name = "uav1"
spawn_ned_m = [0.0, 0.0, 0.0]
[[vehicles]]
name = "uav2"
spawn_ned_m = [0.0, 4.0, 0.0]
[[vehicles]]
name = "uav3"
spawn_ned_m = [0.0, -4.0, 0.0]
[[vehicles]]
name = "uav4"
spawn_ned_m = [-4.0, 0.0, 0.0]

[formation]
shape = "polygon"
size_m = 3.0

[goal]
point_ned_m = [150.0, 0.0, -4.0]
radius_m = 1.0
hold_s = 1.0

[planner]
kind = "nsb"
rate_hz = 25

[safety]
v_max_m_s = 4.0
d_safe_obstacle_m = 3.0
d_safe_vehicle_m = 2.0
min_separation_m = 1.0

[[world.obstacles]]
kind = "sphere"
center_ned_m = [70.0, 1.0, -4.0]
radius_m = 1.5
"""


def _median_time(fn: object, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        w0 = time.perf_counter()
        fn()  # type: ignore[operator]
        out.append(time.perf_counter() - w0)
    return statistics.median(out)


def replay_figures(repeat: int, d: Path) -> None:
    (d / "four.toml").write_text(FOUR)
    log = d / "four.mcap"
    flight = fly_lockstep(load_mission(d / "four.toml"), log)
    rl = read_log(log)
    span = (max(e.log_time for e in rl.entries) - min(e.log_time for e in rl.entries)) / 1e9
    print(f"4 vehicles, {span:.1f} s of flight ({flight.result.reason}); "
          f"log {log.stat().st_size / 1e6:.1f} MB")
    t_sum = _median_time(lambda: summarise(read_log(log)), repeat)
    print(f"  replay (summary)   {t_sum:6.2f} s  {span / t_sum:6.0f}x real time  "
          f"target 100x: {'PASS' if span / t_sum >= 100 else 'FAIL'}")
    res: list[object] = []
    t_chk = _median_time(lambda: res.append(check(read_log(log))), repeat)
    ok = all(getattr(r, "divergence", 1) is None for r in res)
    print(f"  replay --check     {t_chk:6.2f} s  {span / t_chk:6.0f}x real time  "
          f"target 20x: {'PASS' if span / t_chk >= 20 else 'FAIL'}"
          f"  ({'identical' if ok else 'DIVERGED'})")
    t_rep = _median_time(lambda: subprocess.run(
        [sys.executable, "-m", "offboard", "report", str(log), "-o", str(d / "report")],
        check=True, capture_output=True, cwd=REPO), repeat)
    print(f"  offboard report    {t_rep:6.2f} s  (the command, start-up included)")


def _twenty(d: Path) -> Path:
    text = subprocess.run([sys.executable, str(REPO / "tools" / "swap_mission.py"), "20",
                           "--planner", "nsb"], check=True, capture_output=True,
                          text=True).stdout
    path = d / "swap_20.toml"
    path.write_text(text)
    return path


def scene_cost(repeat: int, d: Path) -> None:
    mission = load_mission(_twenty(d))
    original_record = TickPipeline._record
    original_period = TickPipeline.SCENE_PERIOD_S
    rows = {}
    for label, period, live in (("views off", float("inf"), None), ("views on", 0.1, None),
                                ("views on + --live", 0.1, 0)):
        rec_ms: list[float] = []
        lat_p99: list[float] = []
        rec_p99: list[float] = []
        for k in range(repeat):
            times: list[float] = []

            def timed(self: TickPipeline, *a: object, _times: list[float] = times,
                      **kw: object) -> None:
                w0 = time.perf_counter()
                original_record(self, *a, **kw)  # type: ignore[arg-type]
                _times.append(time.perf_counter() - w0)

            TickPipeline._record = timed  # type: ignore[method-assign]
            TickPipeline.SCENE_PERIOD_S = period
            try:
                flight = fly_lockstep(mission, d / f"twenty_{label}_{k}.mcap",
                                      live_port=live)
            finally:
                TickPipeline._record = original_record  # type: ignore[method-assign]
                TickPipeline.SCENE_PERIOD_S = original_period
            t = np.asarray(times) * 1e3
            rec_ms.append(float(np.median(t)))
            rec_p99.append(float(np.percentile(t, 99)))
            lat = np.asarray(flight.result.tick_compute_s) * 1e3
            lat_p99.append(float(np.percentile(lat, 99)))
        rows[label] = (statistics.median(rec_ms), statistics.median(rec_p99),
                       statistics.median(lat_p99))
    print("20 vehicles (NSB, lockstep): the tick's recording, with the Foxglove views "
          "(/scene, /tf, /location at 10 Hz)")
    for label, (med, p99, lat) in rows.items():
        print(f"  {label:18} record p50 {med:6.3f} ms  p99 {p99:6.3f} ms   tick latency "
              f"p99 {lat:6.2f} ms")
    off = rows["views off"]
    on = rows["views on"]
    print(f"  views on / off: record p99 {on[1] / off[1]:.2f}x, tick latency p99 "
          f"{on[2] / off[2]:.2f}x")


def encode_cost(repeat: int) -> None:
    """A 20-vehicle scene (with 10 obstacles and 5 tracks) encoded as the SDK's protobuf
    against the same message as JSON (protobuf's canonical JSON mapping), per update."""
    from offboard.recording.foxglove_views import scene_update

    pos = {f"uav{i}": (float(i), 2.0 * i, -5.0) for i in range(20)}
    obs = [(i, "sphere", (10.0 * i, 5.0, -5.0), 1.5, float("inf")) for i in range(10)]
    cov = [[1.0, 0.1, 0.0], [0.1, 2.0, 0.0], [0.0, 0.0, 0.5]]
    tracks = [(i, True, (3.0 * i, 1.0, -4.0), cov, 0.5) for i in range(5)]
    n = 2000
    w0 = time.perf_counter()
    for _ in range(n):
        data = scene_update(0, pos, obs, tracks=tracks).encode()
    proto_us = (time.perf_counter() - w0) / n * 1e6
    try:
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from google.protobuf import json_format
    except ImportError:
        print(f"scene update (20 vehicles): protobuf {proto_us:.0f} us, {len(data)} bytes "
              f"(JSON not measured: foxglove-schemas-protobuf is a test dependency)")
        return
    msg = SceneUpdate.FromString(data)
    w0 = time.perf_counter()
    for _ in range(n // 10):
        text = json_format.MessageToJson(msg, indent=None).encode()
    json_us = (time.perf_counter() - w0) / (n // 10) * 1e6
    print(f"scene update (20 vehicles, 10 obstacles, 5 tracks), built and encoded: SDK "
          f"protobuf {proto_us:.0f} us, {len(data)} bytes; the same as JSON {len(text)} "
          f"bytes ({len(text) / len(data):.1f}x), its JSON mapping alone {json_us:.0f} us")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    print(machine_line(("numpy", "mcap", "foxglove")))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        replay_figures(a.repeat, d)
        scene_cost(a.repeat, d)
    encode_cost(a.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
