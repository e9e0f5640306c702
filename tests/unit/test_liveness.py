"""The safety layer's liveness (offboard.safety.liveness): a stalled vehicle is given a
way round, and a goal that cannot be reached is reported, against closed-loop runs of
the velocity-loop model of tests/unit/test_safety_filter.py."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from offboard.domain import FleetState, Goal, ObstacleEstimate, Route, Setpoints, World
from offboard.planning.gridpath import level_path
from offboard.safety.layer import SafetyLayer
from offboard.safety.liveness import Liveness
from offboard.safety.params import FilterParams, LivenessParams
from offboard.safety.runner import PlanOutcome
from tests.unit.test_safety_filter import VelocityLoop

V_MAX = 4.0


def cup(centre_x: float, radius_m: float = 6.0, pillar_r: float = 0.8) -> tuple[ObstacleEstimate, ...]:
    """Touching columns in a half circle opening towards -x (towards the start): a trap
    for a vehicle flown straight at a goal behind it."""
    out = []
    for k, a in enumerate(np.linspace(-math.pi / 2, math.pi / 2, 13)):
        out.append(ObstacleEstimate(k + 1, "cylinder",
                                    np.array([centre_x + radius_m * math.cos(a),
                                              radius_m * math.sin(a), 0.0]), pillar_r))
    return tuple(out)


def fly_layer(goal: np.ndarray, obstacles: tuple[ObstacleEstimate, ...], seconds: float,
              liveness: bool) -> tuple[np.ndarray, list[str | None], SafetyLayer]:
    layer = SafetyLayer(("v0",), V_MAX, V_MAX, 5, 3.0, 2.5,
                        liveness_params=LivenessParams(enabled=liveness))
    loop = VelocityLoop(np.array([[0.0, 0.0, -5.0]]), np.zeros((1, 3)))
    world = World(obstacles, Goal(1.0, vehicles=(Route(goal.reshape(1, 3)),)), None,
                  V_MAX, 3.0, 2.5)
    trace, reasons = [], []
    cmd = np.zeros((1, 3))
    t = 0.0
    k = 0
    while t < seconds:
        if k % 2 == 0:  # 25 Hz
            fleet = FleetState(t, ("v0",), loop.pos.copy(), loop.vel.copy(), np.zeros(1),
                               np.ones(1, bool))
            d = goal.reshape(1, 3) - loop.pos
            dist = float(np.linalg.norm(d))
            straight = d / max(dist, 1e-9) * min(V_MAX, dist)
            out = layer.check(t, PlanOutcome(Setpoints(straight, np.full(1, np.nan)), None, 0.0),
                              fleet, world)
            cmd = out.vel_ned_m_s
            reasons.append(out.unreachable)
        loop.step(cmd)
        trace.append(loop.pos[0].copy())
        t += loop.dt
        k += 1
    return np.array(trace), reasons, layer


def test_a_vehicle_in_a_cup_between_it_and_its_goal_is_taken_round_it() -> None:
    goal = np.array([30.0, 0.0, -5.0])
    obstacles = cup(14.0)
    trapped, _, _ = fly_layer(goal, obstacles, 60.0, liveness=False)
    assert np.linalg.norm(trapped[-1] - goal) > 10.0  # the filter alone holds it in the cup
    trace, reasons, layer = fly_layer(goal, obstacles, 60.0, liveness=True)
    assert np.linalg.norm(trace[-1] - goal) < 1.0, trace[-1]
    assert layer.liveness.detours >= 1
    assert not any(reasons)
    # and the detour kept clear of every column (the filter's margin, less its lag)
    centres = np.array([o.center_ned_m[:2] for o in obstacles])
    clear = np.linalg.norm(trace[:, None, :2] - centres[None], axis=2) - 0.8
    assert clear.min() >= 1.0, clear.min()


def test_a_goal_a_track_covers_is_reported_unreachable_after_unreachable_s() -> None:
    goal = np.array([20.0, 0.0, -5.0])
    track = ObstacleEstimate(1000001, "sphere", goal.copy(), 1.0,
                             position_cov_m2=np.eye(3) * 0.01, source="track")
    _, reasons, _ = fly_layer(goal, (track,), 30.0, liveness=True)
    first = next(i for i, r in enumerate(reasons) if r)
    t_first = first * 0.04
    assert LivenessParams().unreachable_s <= t_first <= LivenessParams().unreachable_s + 0.1
    assert "v0" in str(reasons[first]) and "track 1000001" in str(reasons[first])


def _watch(path: Callable[[float], np.ndarray], seconds: float) -> list[float]:
    """The times at which the liveness watch gives a vehicle flying ``path(t)`` (it is
    not steered by the watch: only when a detour would begin is recorded) a detour; its
    goal is at the origin, 5 m up, with nothing in the way."""
    prm = LivenessParams()
    live = Liveness(("v0",), prm, V_MAX, 1.0)
    goal = np.array([0.0, 0.0, -5.0])
    world = World((), Goal(1.0, vehicles=(Route(goal.reshape(1, 3)),)), None, V_MAX, 3.0, 2.5)
    started = []
    for k in range(int(seconds / 0.04)):
        t = k * 0.04
        fleet = FleetState(t, ("v0",), path(t).reshape(1, 3), np.zeros((1, 3)), np.zeros(1),
                           np.ones(1, bool))
        out = live.apply(t, np.zeros((1, 3)), fleet, world)
        if out.stalled[0]:
            started.append(t)
            live.reset()
    return started


def test_a_vehicle_on_a_route_of_its_planner_away_from_its_goal_is_not_stalled() -> None:
    # a lap at 3 m/s on a 12 m circle whose near side passes the goal: for most of it the
    # vehicle gets no nearer its goal, but it is on its way
    def lap(t: float) -> np.ndarray:
        a = 3.0 / 12.0 * t
        return np.array([12.0 - 12.0 * math.cos(a), 12.0 * math.sin(a), -5.0])

    assert _watch(lap, 40.0) == []


def test_a_vehicle_that_oscillates_short_of_its_goal_is_stalled_after_stall_s() -> None:
    # 2 m back and forth at 20 m from the goal: moving, and going nowhere
    def rock(t: float) -> np.ndarray:
        return np.array([20.0 + 2.0 * math.sin(1.5 * t), 0.0, -5.0])

    started = _watch(rock, 20.0)
    assert started, "never stalled"
    # stall_s after its best approach, which comes within the first swing (4.2 s)
    stall_s = LivenessParams().stall_s
    assert stall_s <= started[0] <= stall_s + 2.0 * math.pi / 1.5, started


def test_a_detour_goes_through_a_gap_narrower_than_twice_its_margin() -> None:
    # a wall of touching columns (radius 2 m) across the way, with one opening of 3.3 m
    # between surfaces, 3.3 m off the straight line: its 0.75 m cells at margin_m (1.6 m)
    # find no way; the filter keeps 1.5 m, so there is one
    r, gap, mid = 2.0, 3.3, 3.3
    ys = [mid + gap / 2 + r + 2 * r * k for k in range(4)]
    ys += [mid - gap / 2 - r - 2 * r * k for k in range(6)]
    wall = tuple(ObstacleEstimate(k + 1, "cylinder", np.array([15.0, y, 0.0]), r)
                 for k, y in enumerate(ys))
    start, goal = np.array([10.0, -1.5, -5.0]), np.array([30.0, 0.0, -5.0])
    prm = LivenessParams()
    assert level_path(start, goal, wall, prm.margin_m, prm.resolution_m, prm.grid_margin_m,
                      goal_slack_m=1.0) is None
    live = Liveness(("v0",), prm, V_MAX, FilterParams().obstacle_margin_m)
    path = live._search(start, goal, wall, 1.0)
    assert path is not None
    np.testing.assert_allclose(path[-1], goal, atol=1.0)
    # densely along it: never nearer a column than the filter's margin (less a cell's
    # rounding)
    pts = np.vstack([np.linspace(a, b, 50) for a, b in zip(path[:-1], path[1:])])
    centres = np.array([o.center_ned_m[:2] for o in wall])
    clear = np.linalg.norm(pts[:, None, :2] - centres[None], axis=2) - r
    assert clear.min() >= FilterParams().obstacle_margin_m - 0.05, clear.min()
    # through the opening, not round the wall's ends
    crossing = pts[np.argmin(np.abs(pts[:, 0] - 15.0))]
    assert abs(crossing[1] - mid) < gap / 2, crossing


def test_the_detour_search_is_loaded_when_the_layer_is_built_not_in_a_tick() -> None:
    # a fresh process (the kernel is loaded once per process): building the liveness
    # watch loads the detour's compiled search, which its first detour would otherwise
    # load inside a tick; switched off, it loads nothing
    import subprocess
    import sys

    code = """
import offboard.planning.reactive.grid_search as g
from offboard.safety.liveness import Liveness
from offboard.safety.params import LivenessParams
Liveness(("a", "b"), LivenessParams(enabled=ENABLED), 5.0, 1.0)
print(g._kernel is not None)
"""
    for enabled in (False, True):
        r = subprocess.run([sys.executable, "-c", code.replace("ENABLED", str(enabled))],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == str(enabled), (enabled, r.stdout, r.stderr)


def test_a_detour_with_nothing_to_go_round_is_the_straight_line_at_any_span() -> None:
    # free space: the shortest way at the vehicle's height is the segment to the goal
    # (the grid gives it too, where it fits), built without a grid, also where one would
    # be past MAX_CELLS (400 m at 0.75 m cells) and gave none
    prm = LivenessParams()
    live = Liveness(("a",), prm, 5.0, 1.0)
    p = np.array([50.0, 50.0, -10.0])
    for goal in (np.array([200.0, 250.0, -4.0]), np.array([450.0, 450.0, -4.0])):
        path = live._search(p, goal, (), 1.5)
        assert path is not None
        np.testing.assert_array_equal(path, [p, [goal[0], goal[1], p[2]]])
    short = np.array([200.0, 250.0, -10.0])
    np.testing.assert_allclose(level_path(p, short, (), prm.margin_m, prm.resolution_m,
                                          prm.grid_margin_m, goal_slack_m=1.5), [p, short])
    assert level_path(p, np.array([450.0, 450.0, -10.0]), (), prm.margin_m,
                      prm.resolution_m, prm.grid_margin_m, goal_slack_m=1.5) is None
