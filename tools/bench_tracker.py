"""Obstacle tracker update time at 5, 20 and 100 tracks (target: under 1 ms at 20).

    python tools/bench_tracker.py [--sizes 5,20,100] [--steps 300] [--repeats 3]

One vehicle sees every obstacle at every 10 Hz scan (detections with 0.2 m noise, in
body FRD with roll and pitch); a step is one scan through ``Tracker.step`` (frame change,
exclusion, gating, assignment, filter updates, lifecycle) and ``Tracker.estimates``.
The baseline in the same run is filterpy alone: one ``KalmanFilter.predict`` and one
``update`` per track, the floor of a tracker built on it. Medians of ``--repeats`` runs;
the median and p99 of the steps in each run after the first 20.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchlib import machine_line, sizes_type  # noqa: E402
from filterpy.kalman import KalmanFilter  # noqa: E402

from offboard.domain import FleetState
from offboard.estimation.tracker import Tracker, TrackerConfig, rotation_frd_to_ned  # noqa: E402
from offboard.planning.base import SensedObstacle  # noqa: E402

TARGET_MS = 1.0


def scenario(n: int, steps: int, seed: int) -> list[tuple[float, list[SensedObstacle], FleetState]]:
    rng = np.random.default_rng(seed)
    start = np.column_stack([rng.uniform(5, 60, n), rng.uniform(-60, 60, n),
                             rng.uniform(-12, -2, n)])
    vel = rng.normal(0.0, 3.0, (n, 3))
    vel[:, 2] = 0.0
    out = []
    veh = np.array([0.0, 0.0, -5.0])
    for k in range(steps):
        t = 0.1 * k
        eul = (0.1 * np.sin(t), 0.08 * np.cos(1.3 * t), 0.0)
        rot = rotation_frd_to_ned(*eul)
        p = start + vel * t
        rel = (p - veh) @ rot + 0.2 * rng.standard_normal((n, 3))  # R^T (p - veh)
        dets = [SensedObstacle(0, t, 65535, tuple(rel[i]), 200.0, tuple(veh), eul)
                for i in range(n)]
        fleet = FleetState(t, ("uav1",), veh[None], np.zeros((1, 3)), np.array([0.0]),
                           np.array([True]))
        out.append((t, dets, fleet))
    return out


def run_tracker(n: int, model: str, steps: int, seed: int) -> tuple[float, float, int]:
    data = scenario(n, steps, seed)
    tr = Tracker(TrackerConfig(model=model, sensor_range_m=200.0))
    times = []
    for t, dets, fleet in data:
        t0 = time.perf_counter()
        tr.step(t, dets, fleet)
        tr.estimates(t)
        times.append(time.perf_counter() - t0)
    body = np.array(times[20:]) * 1e3
    return float(np.median(body)), float(np.percentile(body, 99)), len(tr.tracks)


def run_filterpy(n: int, steps: int) -> float:
    kfs = []
    for _ in range(n):
        kf = KalmanFilter(6, 3)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        kf.R = np.eye(3) * 0.04
        kfs.append(kf)
    F = np.eye(6)
    F[:3, 3:] = np.eye(3) * 0.1
    Q = np.eye(6) * 1e-3
    z = np.zeros((3, 1))
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        for kf in kfs:
            kf.predict(F=F, Q=Q)
            kf.update(z)
        times.append(time.perf_counter() - t0)
    return float(np.median(np.array(times[20:]) * 1e3))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=sizes_type(1, "5,20,100"), default=[5, 20, 100])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    print(machine_line(("numpy", "scipy", "filterpy")))
    print("| tracks | model | step median | step p99 | filterpy alone (median) | tracks kept | "
          "target |")
    print("|---:|:---:|---:|---:|---:|---:|:---:|")
    for n in args.sizes:
        for model in ("cv", "imm"):
            runs = [run_tracker(n, model, args.steps, seed) for seed in range(args.repeats)]
            med = statistics.median(r[0] for r in runs)
            p99 = statistics.median(r[1] for r in runs)
            kept = runs[0][2]
            base = statistics.median(run_filterpy(n, args.steps) for _ in range(args.repeats))
            verdict = ""
            if n == 20 and model == "cv":
                verdict = f"< {TARGET_MS:g} ms {'PASS' if med < TARGET_MS else 'FAIL'}"
            print(f"| {n} | {model} | {med:.3f} ms | {p99:.3f} ms | {base:.3f} ms | {kept} | "
                  f"{verdict} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
