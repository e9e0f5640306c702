"""Evaluate's per-run scores (seed 004's per-encounter counts, time to goal, path length,
track RMSE and swaps) against a reference computed here, from the documented
definitions (docs/guide/evaluate.md), on the simulator's truth log.

Two vehicles fly 30 m north, 6 m apart, through three spheres nobody declared: a static
one 1 m off the west vehicle's line, one crossing the east line at 2 m/s, and a static one
far to the east. The sensor sees them and the tracker tracks them, so every score has
something to count. The flight runs through evaluate's ``run_job``; its truth log is
written at 100 Hz here (50 Hz by default), so that it holds every 10 ms step evaluate
scores, and the reference has the same samples, not a subset. The tracker's confirmed
tracks are recorded at every step of the flight (the only score that is not on truth
alone: it judges the tracker's estimates against the true centres).

The reference shares no code with evaluate's scorer: it reads the MCAP with
tests/integration/truthlog.py, matches tracks to obstacles by enumerating every
matching, and takes the mission phase from the fleet's phase as recorded at each step.
"""

from __future__ import annotations

import functools
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offboard.harness import evaluate, lockstep
from offboard.harness.evaluate import Job, run_job
from sitl_sim.truth import TruthRecorder
from tests.integration.truthlog import Truth, read_truth

RS_M = 5.0  # the suite's rs_m: NSB aims 3.5 m from a centre, so both near spheres count
COLLISION_M = 1.0
MATCH_M = 3.0  # a track is matched to a true centre within this (the documented gate)
TRACK_PERIOD_S = 0.1

MISSION = """
[mission]
name = "scores_pair"
origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }
takeoff_alt_m = 4.0
time_limit_s = 60.0

[[vehicles]]
name = "west"
spawn_ned_m = [0.0, -3.0, 0.0]
goal_ned_m = [30.0, -3.0, -4.0]

[[vehicles]]
name = "east"
spawn_ned_m = [0.0, 3.0, 0.0]
goal_ned_m = [30.0, 3.0, -4.0]

[goal]
radius_m = 1.0
hold_s = 1.0

[planner]
kind = "nsb"

[planner.nsb]
face_velocity = true

[safety]
v_max_m_s = 4.0
d_safe_obstacle_m = 3.0
d_safe_vehicle_m = 2.5
min_separation_m = 1.0
min_obstacle_clearance_m = 0.0

[tracking]
obstacle_radius_m = 0.5
detection_point = "centre"
confirm_hits = 1
confirm_window = 3

[sim]
airframe = "seed002_1p4kg"

[sim.sensor]
range_m = 10.0
fov_deg = 180.0
noise_std_m = 0.2
rate_hz = 10.0
report = "centre"
seed = 5

[[world.obstacles]]
id = 1
kind = "sphere"            # 1 m east of the west vehicle's line
center_ned_m = [15.0, -2.0, -4.0]
radius_m = 0.5
known = false

[[world.obstacles]]
id = 2
kind = "sphere"            # crosses the lines westwards at 2 m/s, near the east vehicle
center_ned_m = [20.0, 31.0, -4.0]
radius_m = 0.5
known = false
velocity_ned_m_s = [0.0, -2.0, 0.0]

[[world.obstacles]]
id = 3
kind = "sphere"            # far to the east: never within rs_m
center_ned_m = [15.0, 25.0, -4.0]
radius_m = 0.5
known = false
"""


Step = tuple[float, str, list[tuple[int, np.ndarray]]]  # (t_s, the fleet's phase, tracks)


def _recording(steps: list[Step]) -> type[evaluate._Sampler]:
    """Evaluate's sampler, which beside it appends to ``steps`` at every step: the vehicle
    time, the fleet's phase, and every confirmed track's id and estimated position."""

    class Recording(evaluate._Sampler):
        def __call__(self) -> None:
            super().__call__()
            t = self.h.sim.t_s
            tracker = self.fleet.tick.world_estimator.tracker  # type: ignore[attr-defined]
            steps.append((t, self.fleet.phase,
                          [(tr.track_id, np.array(tr.position_at(t)[0], dtype=float))
                           for tr in tracker.tracks if tr.confirmed]))

    return Recording


@pytest.fixture
def flown(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
          ) -> tuple[dict[str, Any], Truth, list[Step]]:
    """(evaluate's row, the truth log at 100 Hz, the recorded steps) of one flight."""
    steps: list[Step] = []
    monkeypatch.setattr(lockstep, "TruthRecorder", functools.partial(TruthRecorder,
                                                                     rate_hz=100.0))
    monkeypatch.setattr(evaluate, "_Sampler", _recording(steps))
    src = tmp_path / "scores_pair.toml"
    src.write_text(MISSION)
    truth_path = tmp_path / "truth.mcap"
    row = run_job(Job("scores_pair", MISSION, str(src), "nsb", 0, RS_M, COLLISION_M,
                      truth_path=str(truth_path)))
    assert row["failed"] is False, row["failure"]
    return row, read_truth(truth_path), steps


def _key(t_s: float) -> int:
    return round(t_s * 1e6)


def _centres(truth: Truth) -> tuple[dict[int, dict[int, np.ndarray]], list[int]]:
    """{sample time key: {obstacle id: true centre}}, and the obstacle ids: the obstacles
    topic is written with every sample when an obstacle moves, once at the start if not."""
    ids = [o["id"] for o in truth.obstacles[0][1]]
    out: dict[int, dict[int, np.ndarray]] = {}
    latest = {o["id"]: np.array(o["center_ned_m"]) for o in truth.obstacles[0][1]}
    by_t = {_key(t): obs for t, obs in truth.obstacles}
    for t in truth.t_s:
        for o in by_t.get(_key(t), []):
            latest[o["id"]] = np.array(o["center_ned_m"])
        out[_key(t)] = dict(latest)
    return out, ids


def _best_matching(d: np.ndarray) -> list[tuple[int, int]]:
    """Track-obstacle pairs within MATCH_M: the most pairs, then the least total
    distance, by enumerating every matching (a handful of tracks and obstacles)."""
    n_t, n_o = d.shape
    best: tuple[int, float, list[tuple[int, int]]] = (0, 0.0, [])
    for k in range(1, min(n_t, n_o) + 1):
        for rows in itertools.combinations(range(n_t), k):
            for cols in itertools.permutations(range(n_o), k):
                if any(d[r, c] > MATCH_M for r, c in zip(rows, cols)):
                    continue
                total = float(sum(d[r, c] for r, c in zip(rows, cols)))
                if k > best[0] or (k == best[0] and total < best[1]):
                    best = (k, total, list(zip(rows, cols)))
    return best[2]


def _reference(truth: Truth, steps: list[Step],
               slots: np.ndarray, goal_radius_m: float, hold_s: float,
               time_limit_s: float) -> dict[str, Any]:
    centres, ids = _centres(truth)
    t, pos, up = truth.t_s, truth.pos_ned_m, ~truth.on_ground
    mission_t = [s[0] for s in steps if s[1] == "mission"]
    t0, t1 = mission_t[0], mission_t[-1]
    in_mission = {_key(x) for x in mission_t}

    # per encounter: the least distance from an airborne vehicle's centre to the
    # obstacle's centre, over the whole flight; moving: its centre ever changed
    closest = {i: math.inf for i in ids}
    for k in range(len(t)):
        for v in range(pos.shape[1]):
            if up[k, v]:
                for i in ids:
                    closest[i] = min(closest[i],
                                     float(np.linalg.norm(pos[k, v] - centres[_key(t[k])][i])))
    first = centres[_key(t[0])]
    moving = {i: any(not np.array_equal(c[i], first[i]) for c in centres.values()) for i in ids}
    touched = {c["other"] for c in truth.collisions if c["kind"] == "obstacle"}
    counts = {f"{kind}_{what}": 0 for kind in ("static", "moving")
              for what in ("rs_violations", "collisions")}
    for i in ids:
        kind = "moving" if moving[i] else "static"
        counts[f"{kind}_rs_violations"] += int(closest[i] < RS_M)
        counts[f"{kind}_collisions"] += int(closest[i] <= COLLISION_M or i in touched)

    # path length: each vehicle's true track over the mission phase, summed over vehicles
    k_mission = [k for k in range(len(t)) if _key(t[k]) in in_mission]
    assert len(k_mission) == len(in_mission), "a mission step is missing from the truth log"
    path = float(sum(np.linalg.norm(pos[b] - pos[a], axis=1).sum()
                     for a, b in zip(k_mission, k_mission[1:])))

    # time to goal: every true centre within the goal radius of its goal, all at once,
    # for hold_s, by the time limit after the mission phase began
    since = reached = None
    for k in range(len(t)):
        if t[k] < t0 - 1e-9 or t[k] - t0 > time_limit_s + 1e-9:
            continue
        if not bool(np.all(np.linalg.norm(pos[k] - slots, axis=1) <= goal_radius_m)):
            since = None
            continue
        since = t[k] if since is None else since
        if t[k] - since >= hold_s - 1e-9:
            reached = t[k] - t0
            break

    # tracking: every 0.1 s of the mission phase from its start, each confirmed track's
    # estimate against the true centre it is matched to; a swap is a track matched to
    # another obstacle than it last was
    sq: list[float] = []
    owner: dict[int, int] = {}
    swaps = 0
    next_t = t0
    for ts, phase, tracks in steps:
        if phase != "mission" or ts < next_t - 1e-6:
            continue
        next_t += TRACK_PERIOD_S
        if not tracks:
            continue
        c = np.array([centres[_key(ts)][i] for i in ids])
        p = np.array([q for _tid, q in tracks])
        d = np.linalg.norm(p[:, None, :] - c[None, :, :], axis=2)
        for r, j in _best_matching(d):
            sq.append(float(d[r, j]) ** 2)
            tid = tracks[r][0]
            if tid in owner and owner[tid] != ids[j]:
                swaps += 1
            owner[tid] = ids[j]
    return {**counts, "closest": closest, "moving": moving, "window": (t0, t1),
            "path_m": path, "reached_s": reached,
            "rmse_m": math.sqrt(float(np.mean(sq))) if sq else None, "n_track": len(sq),
            "swaps": swaps}


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_per_run_scores_match_their_definitions_on_the_truth_log(
        flown: tuple[dict[str, Any], Truth, list[Step]]) -> None:
    row, truth, steps = flown
    # the truth log holds every 10 ms step (and the recorder's first and last)
    assert np.allclose(np.diff(truth.t_s[1:-1]), 0.01, atol=1e-9), "not 100 Hz"
    slots = np.array([[30.0, -3.0, -4.0], [30.0, 3.0, -4.0]])
    ref = _reference(truth, steps, slots, 1.0, 1.0, 60.0)

    # the flight exercises every score: a static and a moving encounter within r_s, one
    # far obstacle, tracks matched, the goal reached
    assert ref["moving"] == {1: False, 2: True, 3: False}
    assert ref["closest"][1] < RS_M and ref["closest"][2] < RS_M, ref["closest"]
    assert ref["closest"][3] > RS_M + 5.0, ref["closest"]
    assert ref["n_track"] > 20 and ref["reached_s"] is not None, ref

    # seed 004's per-encounter counts, and each encounter's closest approach (3 decimals)
    for key in ("static_rs_violations", "static_collisions", "moving_rs_violations",
                "moving_collisions"):
        assert row[key] == ref[key], (key, row[key], ref[key])
    for e in row["encounters"]:
        assert e["kind"] == ("moving" if ref["moving"][e["obstacle"]] else "static")
        assert abs(e["closest_m"] - ref["closest"][e["obstacle"]]) <= 5e-4 + 1e-9, e
    assert row["truth_window_s"] == list(ref["window"])

    # path length (2 decimals)
    assert abs(row["path_length_m"] - ref["path_m"]) <= 5e-3 + 1e-9, (row["path_length_m"],
                                                                      ref["path_m"])
    assert 55.0 < ref["path_m"] < 75.0  # two vehicles, 30 m each and a detour

    # time to goal, on truth (2 decimals), as the truth score gives it
    assert isinstance(row["time_to_goal_s"], float)
    assert abs(row["time_to_goal_s"] - ref["reached_s"]) <= 5e-3 + 1e-9, (
        row["time_to_goal_s"], ref["reached_s"])
    assert row["truth_time_to_goal_s"] == row["time_to_goal_s"]

    # tracking (3 decimals)
    assert row["track_rmse_m"] is not None
    assert abs(row["track_rmse_m"] - ref["rmse_m"]) <= 5e-4 + 1e-9, (row["track_rmse_m"],
                                                                     ref["rmse_m"])
    assert row["track_swaps"] == ref["swaps"]
