"""Evaluate's truth scores against a reference computed here from the simulator's truth log.

Two vehicles fly 25 m north side by side, 4 m apart, in lockstep through evaluate's
``run_job``. The west one flies straight through a sphere that nobody declared and no
sensor sees (a contact, negative clearance); the east one passes a declared sphere 4 m
off. The reference reads the truth MCAP the simulator wrote, with the mcap library, and
brute-forces separation, clearance, contacts and the goal from its 50 Hz samples, which
are a subset of the 10 ms steps evaluate samples: evaluate's minima are at most the
reference's and within a step's motion of them.

A planner that does not build, and one that raises at every tick, give rows marked
failed with the reason, not an exception.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from offboard.domain import FleetState, World
from offboard.harness.evaluate import (
    ROW_FIELDS,
    Job,
    evaluate,
    load_suite,
    run_job,
    summary_table,
    write_results,
)
from offboard.planning import registry
from offboard.planning.base import PlannerContext

REPO = Path(__file__).resolve().parents[2]

MISSION = """
[mission]
name = "truth_pair"
origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }
takeoff_alt_m = 4.0
time_limit_s = 40.0

[[vehicles]]
name = "west"
spawn_ned_m = [0.0, -2.0, 0.0]
goal_ned_m = [25.0, -2.0, -4.0]

[[vehicles]]
name = "east"
spawn_ned_m = [0.0, 2.0, 0.0]
goal_ned_m = [25.0, 2.0, -4.0]

[goal]
radius_m = 1.0
hold_s = 1.0

[planner]
kind = "nsb"

[safety]
v_max_m_s = 3.0
d_safe_obstacle_m = 2.0
d_safe_vehicle_m = 2.5
min_separation_m = 2.0
min_obstacle_clearance_m = 1.0

[sim]
airframe = "seed002_1p4kg"

[sim.sensor]
enabled = false            # the undeclared sphere is never seen

[[world.obstacles]]
id = 1
kind = "sphere"            # on the west vehicle's line: flown through
center_ned_m = [12.0, -2.0, -4.0]
radius_m = 0.5
known = false

[[world.obstacles]]
id = 2
kind = "sphere"            # 4 m east of the east vehicle's line, its surface 4 m off
center_ned_m = [12.0, 7.0, -4.0]
radius_m = 1.0
known = true
"""


def _job(tmp_path: Path, planner: str = "nsb", truth: bool = True) -> Job:
    src = tmp_path / "truth_pair.toml"
    src.write_text(MISSION)
    return Job("truth_pair", MISSION, str(src), planner, 0, 3.0, 1.0,
               truth_path=str(tmp_path / "truth.mcap") if truth else None)


def _truth(path: Path) -> dict[str, Any]:
    """The truth log's samples, read directly."""
    t, pos, ground, contacts, obstacles = [], [], [], [], []
    with open(path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages():
            d = json.loads(msg.data)
            if ch.topic == "/truth/vehicles":
                t.append(d["t_s"])
                pos.append([v["pos_ned_m"] for v in d["vehicles"]])
                ground.append([v["on_ground"] for v in d["vehicles"]])
            elif ch.topic == "/truth/collisions":
                contacts.append(d)
            elif ch.topic == "/truth/obstacles" and not obstacles:
                obstacles = d["obstacles"]
    return {"t": np.array(t), "pos": np.array(pos), "ground": np.array(ground),
            "contacts": contacts, "obstacles": obstacles}


def _reference(tr: dict[str, Any], window: list[float], slots: np.ndarray, radius: float,
               hold: float, limit: float) -> dict[str, Any]:
    t, pos, up = tr["t"], tr["pos"], ~tr["ground"]
    sep = math.inf
    clear = math.inf
    for k in range(len(t)):
        if window[0] - 1e-9 <= t[k] <= window[1] + 1e-9 and up[k].all():
            sep = min(sep, float(np.linalg.norm(pos[k, 0] - pos[k, 1])))
        for i in range(pos.shape[1]):
            if not up[k, i]:
                continue
            for o in tr["obstacles"]:
                d = float(np.linalg.norm(pos[k, i] - np.array(o["center_ned_m"]))) - o["radius_m"]
                clear = min(clear, d)
    since, reached = None, None
    for k in range(len(t)):
        if t[k] < window[0] - 1e-9 or t[k] - window[0] > limit:
            continue
        inside = all(np.linalg.norm(pos[k, i] - slots[i]) <= radius for i in range(len(slots)))
        if not inside:
            since = None
            continue
        since = t[k] if since is None else since
        if t[k] - since >= hold - 1e-9:
            reached = t[k] - window[0]
            break
    return {"sep": sep, "clear": clear, "reached": reached,
            "contacts": [c for c in tr["contacts"] if c["kind"] != "no_fly_zone"]}


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_truth_scores_match_a_brute_force_over_the_truth_log(tmp_path: Path) -> None:
    job = _job(tmp_path)
    row = run_job(job)
    assert set(ROW_FIELDS) <= set(row)
    assert row["failed"] is False, row["failure"]
    tr = _truth(tmp_path / "truth.mcap")
    slots = np.array([[25.0, -2.0, -4.0], [25.0, 2.0, -4.0]])
    ref = _reference(tr, row["truth_window_s"], slots, 1.0, 1.0, 40.0)
    step = 3.0 * 2 * 0.01 + 0.01  # two vehicles at v_max for one 10 ms step, and rounding

    # separation: the vehicles fly side by side, 4 m apart
    assert 3.0 < ref["sep"] < 5.0, ref["sep"]
    assert ref["sep"] - step <= row["min_separation_m"] <= ref["sep"] + 1e-3
    assert row["separation_ok"] is (row["min_separation_m"] >= 0.9 * 2.5)

    # clearance: the west vehicle goes through the undeclared sphere
    assert ref["clear"] < 0.0
    assert ref["clear"] - step <= row["min_clearance_m"] <= ref["clear"] + 1e-3
    assert row["clearance_ok"] is False
    assert row["min_no_fly_clearance_m"] is None

    # contacts: the simulator's one onset with sphere 1, and no more seen every 10 ms
    assert [(c["kind"], c["vehicle"], c["other"]) for c in ref["contacts"]] == [
        ("obstacle", 0, 1)]
    assert row["collisions"] == len(ref["contacts"]) == 1
    assert row["no_fly_entries"] == 0
    assert row["truth_collisions"] and not row["success"]  # the flight is judged failed too

    # the goal: held on truth, as the reference finds it (50 Hz: within a sample)
    assert ref["reached"] is not None
    assert row["completed"] is True
    assert abs(row["truth_time_to_goal_s"] - ref["reached"]) <= 0.025
    # the filter knows of no obstacle and the vehicles keep 4 m: it never changed a command
    assert row["filter_active_share"] == 0.0


@dataclass(frozen=True)
class _NoParams:
    pass


class _Broken:
    name = "broken"

    def __init__(self, params: Any, ctx: PlannerContext) -> None:
        raise RuntimeError("cannot build: no solver")


class _Crashing:
    name = "crashing"

    def __init__(self, params: Any, ctx: PlannerContext) -> None:
        pass

    def reset(self, fleet: FleetState, world: World) -> None:
        pass

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Any:
        raise ZeroDivisionError("every tick")


@pytest.fixture
def bad_planners():  # type: ignore[no-untyped-def]
    for kind, cls in (("broken", _Broken), ("crashing", _Crashing)):
        registry.register(registry.PlannerSpec(kind, _NoParams, cls, "a test's"))
    yield
    registry.unregister("broken")
    registry.unregister("crashing")


def test_a_planner_that_does_not_build_gives_a_failed_row(tmp_path: Path,
                                                          bad_planners: None) -> None:
    row = run_job(_job(tmp_path, "broken", truth=False))
    assert row["failed"] is True and "cannot build: no solver" in row["failure"]
    assert set(ROW_FIELDS) <= set(row) and row["completed"] is False
    row = run_job(_job(tmp_path, "no_such_planner", truth=False))
    assert row["failed"] is True and "no_such_planner" in row["failure"]


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_planner_that_crashes_fails_its_rows_not_the_evaluation(tmp_path: Path,
                                                                 bad_planners: None) -> None:
    (tmp_path / "truth_pair.toml").write_text(MISSION)
    suite = load_suite(tmp_path)
    rows = evaluate(suite, ["broken", "crashing"])
    by = {r["planner"]: r for r in rows}
    assert by["broken"]["failed"] and "cannot build" in by["broken"]["failure"]
    crashed = by["crashing"]
    assert crashed["failed"] and "planner fault" in crashed["failure"], crashed["failure"]
    assert crashed["collisions"] == 0 and crashed["completed"] is False  # flown, then landed
    table = summary_table(rows, ["broken", "crashing"])
    assert "| broken | 1 | 1 |" in table and "| crashing | 1 | 1 |" in table
    assert "cannot build: no solver" in table
    # written beside results.json, and printed again from it by tools/eval_summary.py
    write_results(rows, tmp_path / "eval", ["broken", "crashing"], {"planners": ["broken",
                                                                                 "crashing"]})
    assert (tmp_path / "eval" / "summary.md").read_text() == table
    out = subprocess.run([sys.executable, str(REPO / "tools" / "eval_summary.py"),
                          str(tmp_path / "eval")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout == table, out.stderr
