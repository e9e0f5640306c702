"""The dmpc planner off the tick: a decision never blocks ``plan()``.

In real time its decisions run in a worker process and ``plan()`` follows the last
committed plan; a decision that comes late is waited for while that plan lasts, then
the vehicles brake and it is dropped. In lockstep the runner has the decision computed
when it is due, outside the tick's budget. The values the planner derives at reset are
in every tick's diagnostics.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pytest

from offboard.domain import FleetState
from offboard.estimation.world import DeclaredWorld
from offboard.fleet.core import mission_world
from offboard.mission import load_mission
from offboard.planning.dmpc.params import DmpcParams, derive
from offboard.planning.dmpc.planner import DmpcPlanner
from offboard.safety.runner import InlineRunner, PlannerRunner

REPO = Path(__file__).resolve().parents[2]
SWAP10 = REPO / "config" / "missions" / "swap_10.toml"


def _hovering(path: Path = SWAP10) -> tuple[object, FleetState]:
    mission = load_mission(path)
    pos = np.array([v.spawn_ned_m for v in mission.vehicles], dtype=float)
    pos[:, 2] = -mission.takeoff_alt_m
    n = len(pos)
    fleet = FleetState(0.0, tuple(v.name for v in mission.vehicles), pos, np.zeros((n, 3)),
                       np.zeros(n), np.ones(n, dtype=bool))
    return mission, fleet


def _at(fleet: FleetState, t_s: float, pos: np.ndarray | None = None) -> FleetState:
    return FleetState(t_s, fleet.names, fleet.pos_ned_m if pos is None else pos,
                      fleet.vel_ned_m_s, fleet.yaw_rad, fleet.active)


def test_the_derived_values_follow_the_fleet_size_and_are_in_the_diagnostics() -> None:
    prm = DmpcParams()
    small, big = derive(prm, 3, 5.0), derive(prm, 50, 5.0)
    assert small.max_iterations == 10 and big.max_iterations == 2
    assert derive(prm, 12, 5.0).max_iterations == 3
    assert derive(prm, 1, 5.0).max_neighbours == 0  # alone: nobody to keep apart from
    # the plans' speed limit follows v_max, the cruise speed 0.9 of it
    assert small.plan_speed_m_s == pytest.approx(0.8 * 5.0 * math.cos(math.pi / 8))
    assert small.cruise_speed_m_s == pytest.approx(0.9 * small.plan_speed_m_s)
    assert small.ready_in_s == prm.decision_s
    # set in the mission, a value is used as it is
    assert derive(DmpcParams(max_iterations=4), 50, 5.0).max_iterations == 4
    mission, fleet = _hovering()
    planner = DmpcPlanner(mission.planner.params)  # type: ignore[arg-type]
    sp = planner.plan(0.0, fleet, mission_world(mission))
    d = sp.diagnostics
    assert d["max_iterations"] == 4 and d["steps"] == 20 and d["ready_in_s"] == 1.0
    assert d["following"] == "wait" and d["decisions"] == 0
    np.testing.assert_array_equal(sp.vel_ned_m_s, 0.0)  # it holds for the first decision


def test_in_lockstep_the_runner_has_a_decision_computed_when_due_outside_the_budget() -> None:
    """An InlineRunner with a 10 ms budget: every plan() call is within it, although a
    decision of ten vehicles takes longer, because the runner calls
    await_due before each call, outside the budget. The decision asked for at t = 0
    takes over at t = 1 s (ready_in_s), not before and not after."""
    mission, fleet = _hovering()
    world = mission_world(mission)
    planner = DmpcPlanner(mission.planner.params)  # type: ignore[arg-type]
    runner = InlineRunner(planner, 0.010, time.perf_counter)
    assert planner.lockstep
    assert runner.reset(fleet, world) is None
    seen = []
    for k in range(60):
        t = k * 0.05
        out = runner.plan(t, _at(fleet, t), world)
        assert out.error is None, (t, out.error)
        seen.append((t, out.setpoints.diagnostics["decisions"]))  # type: ignore[union-attr]
    first = next(t for t, d in seen if d >= 1)
    assert first == pytest.approx(1.0)
    assert seen[-1][1] == 2  # one a second: at 1 s and 2 s
    assert planner._last is not None and planner._last.solve_ms > 10.0  # beyond the budget
    runner.close()


def test_over_a_real_link_plan_never_waits_for_a_decision() -> None:
    """Bound to a real-time clock (as the PlannerRunner binds it), the decisions run in a
    worker process. Vehicle time is run here far faster than the decisions can follow
    (a tick every call, no wait), so every decision is late: plan() still returns at
    once; the fleet holds until the first decision comes, follows each plan while a late
    decision is awaited, brakes (zero velocity) once a plan runs out and drops the late
    decision. Then, paced at the tick rate, the decisions come in time."""
    mission, fleet = _hovering()
    world = mission_world(mission)
    # one Nash iteration a decision: light enough to come in time on a loaded machine
    planner = DmpcPlanner(dataclasses.replace(mission.planner.params,
                                              max_iterations=1))
    runner = PlannerRunner(planner, 0.5, time.perf_counter)
    try:
        assert not planner.lockstep
        assert runner.reset(fleet, world, budget_s=30.0) is None
        walls, states = [], []
        t = 0.0
        w_end = time.perf_counter() + 15.0
        while time.perf_counter() < w_end and not (
                "brake" in {s for s, _ in states} and planner.dropped >= 1):
            w0 = time.perf_counter()
            sp = planner.plan(t, _at(fleet, t), world)
            walls.append(time.perf_counter() - w0)
            states.append((sp.diagnostics["following"], sp.vel_ned_m_s.copy()))
            assert sp.diagnostics["runs"] == "worker process"
            t += 0.25  # a plan of 10 s lasts 40 calls, a few milliseconds
            time.sleep(0.0005)
        kinds = [s for s, _ in states]
        assert kinds[0] == "wait"
        assert "plan, decision late" in kinds and "brake" in kinds, set(kinds)
        assert planner.dropped >= 1 and planner.late_decisions >= 1
        for s, v in states:
            if s in ("wait", "brake"):
                np.testing.assert_array_equal(v, 0.0)
        # never the time of a decision (hundreds of ms here): the tail is the machine's
        # (preemption on a loaded machine), measured 0.16 ms median, p99 5-8 ms, at most 12
        ms = np.array(walls) * 1e3
        assert planner._last is not None
        assert np.median(ms) < 1.0 and ms.max() < min(50.0, planner._last.solve_ms), (
            np.median(ms), np.percentile(ms, 99), ms.max(), planner._last.solve_ms)
        # late decisions lengthen the time a decision has before it takes over (1.25 the
        # last three's, at most half the horizon): the hand-over stays seamless
        # paced as the ticks are (vehicle time = wall time), decisions come in time
        late_before = planner.late_decisions
        committed_before = planner.decisions
        t0_w, t0 = time.perf_counter(), t
        while planner.decisions < committed_before + 4 and time.perf_counter() - t0_w < 40.0:
            t = t0 + (time.perf_counter() - t0_w)
            planner.plan(t, _at(fleet, t), world)
            time.sleep(0.05)
        assert planner.decisions >= committed_before + 4
        assert planner.late_decisions - late_before <= 1  # the one in flight may be late
    finally:
        runner.close()
    assert planner._worker is None  # the runner's close ended the worker process


GOALNEAR = REPO / "config" / "suites" / "stress" / "17_goalnear.toml"


@pytest.mark.parametrize("aware", [True, False])
def test_an_obstacle_is_kept_no_farther_off_than_the_nearest_goal_is_from_it(
        aware: bool) -> None:
    # stress mission 17: each goal 1.5-4 m from a declared obstacle's surface, nearer than
    # d_safe_obstacle_m + separation_margin_m
    mission, fleet = _hovering(GOALNEAR)
    world = DeclaredWorld(mission_world(mission), mission.known_obstacles).world(0.0, fleet)
    assert world.obstacles
    planner = DmpcPlanner(DmpcParams(goal_aware_margin=aware))
    planner.bind_clock(lockstep=True)
    planner.reset(fleet, world)
    planner._request(0.0, fleet, world)
    assert planner._pending is not None
    goals = mission.final_slots_ned_m()
    full = world.d_safe_obstacle_m + planner.params.separation_margin_m
    for (centre, _vel, radius, column), o in zip(planner._pending.obstacles, world.obstacles,
                                                  strict=True):
        axis = np.array([1.0, 1.0, 0.0]) if column else np.ones(3)
        nearest = float(np.min(np.linalg.norm((goals - centre) * axis, axis=1))) - o.radius_m
        kept = radius - o.radius_m
        if aware:
            # never beyond the nearest goal (which lies inside the full margin here)
            assert kept <= min(full, nearest) + 1e-9, (kept, nearest)
        else:
            assert kept == pytest.approx(full)
    if aware:
        assert any(r - o.radius_m < full for (_c, _v, r, _k), o
                   in zip(planner._pending.obstacles, world.obstacles, strict=True))
