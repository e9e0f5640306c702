"""Seed 004's three planners against the seed's own equations and plain geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.domain import FleetState, Goal, ObstacleEstimate, Route, World
from offboard.planning.reactive.astar import AstarParams, AstarPlanner, Grid, astar_search
from offboard.planning.reactive.geometric import GeometricParams, GeometricPlanner, pca
from offboard.planning.reactive.reference import SplineReference, cruise_speed
from offboard.planning.reactive.repulsion import (
    RepulsionParams,
    RepulsionPlanner,
    repulsion_magnitude,
)


def world(goal: tuple[float, float, float] | list, obstacles: tuple[ObstacleEstimate, ...] = (),
          n: int = 1, v_max: float = 10.0) -> World:
    goals = [goal] if n == 1 and not isinstance(goal, list) else goal
    return World(obstacles=obstacles,
                 goal=Goal(0.5, vehicles=tuple(Route(np.array([g], dtype=float)) for g in goals)),
                 formation_offsets_ned_m=None, v_max_m_s=v_max, d_safe_obstacle_m=2.5,
                 d_safe_vehicle_m=3.0)


def fleet(pos: list[list[float]], vel: list[list[float]] | None = None, t: float = 0.0) -> FleetState:
    p = np.array(pos, dtype=float)
    v = np.zeros_like(p) if vel is None else np.array(vel, dtype=float)
    return FleetState(t, tuple(f"uav{i + 1}" for i in range(len(p))), p, v,
                      np.zeros(len(p)), np.ones(len(p), dtype=bool))


# -- the reference -------------------------------------------------------------------------

def test_cruise_speed_gives_the_average_asked() -> None:
    for length, avg in ((200.0, 7.5), (80.0, 5.0), (500.0, 9.0)):
        v = cruise_speed(length, avg, 30.0, 2.5)
        t = length / v + v / 2.5  # accelerate, cruise, brake (each at 2.5 m/s^2)
        assert length / t == pytest.approx(avg, rel=1e-9)
    # too short for the average: the best a trapezoid does, sqrt(a L)/2 on average
    assert cruise_speed(10.0, 7.5, 30.0, 2.5) == pytest.approx(5.0)
    assert cruise_speed(1000.0, 9.99, 10.0, 2.5) == 10.0  # capped at the maximum


def test_a_spline_reference_passes_its_waypoints_and_averages_its_speed() -> None:
    pts = np.array([[0.0, 0.0, -5.0], [30.0, 10.0, -5.0], [60.0, 0.0, -8.0], [90.0, 20.0, -5.0]])
    ref = SplineReference(pts, 7.5, 10.0, 2.5)
    for p in pts:  # the curve goes through every waypoint
        assert min(np.linalg.norm(ref._xyz - p, axis=1)) < 0.2
    t, dt = 0.0, 0.01
    while not ref.done and t < 200:  # a vehicle on its reference
        ref.advance(dt, ref.point(ref.progress_m), 3.0)
        t += dt
    assert ref.length_m / t == pytest.approx(7.5, rel=0.03)
    assert np.allclose(ref.point(ref.length_m), pts[-1], atol=1e-6)


def test_the_reference_waits_for_a_vehicle_held_back() -> None:
    ref = SplineReference(np.array([[0.0, 0, -5], [50.0, 0, -5]]), 7.5, 10.0)
    ref.advance(1.0, np.array([0.0, 0, -5]), 3.0)
    s = ref.progress_m
    ref.advance(1.0, np.array([-10.0, 0, -5]), 3.0)  # the vehicle is 10 m behind
    assert ref.progress_m == s


# -- geometric ----------------------------------------------------------------------------

def test_pca_follows_equations_5_to_8() -> None:
    r = np.array([10.0, 1.0, 0.0])
    c = np.array([-5.0, 0.0, 0.0])
    tau, r_m = pca(r, c)
    assert tau == pytest.approx(2.0) and np.allclose(r_m, [0.0, 1.0, 0.0])
    assert float(r_m @ c) == pytest.approx(0.0)  # equation 6
    tau, _ = pca(np.array([10.0, 0, 0]), np.array([5.0, 0, 0]))  # veering away
    assert tau < 0


def test_geometric_turns_as_equation_11_says() -> None:
    """An obstacle 1 m left of a straight northbound course: the vehicle turns to
    u = (v tau + r_A)/|.|, r_A = (r_s - |r_m|)/|r_m| (-r_m), at its own speed."""
    obstacle = ObstacleEstimate(1, "sphere", np.array([20.0, -1.0, -5.0]), 0.5)
    w = world((100.0, 0.0, -5.0), (obstacle,))
    planner = GeometricPlanner(GeometricParams(position_gain=0.0, cooperative=False))
    f = fleet([[0.0, 0.0, -5.0]])
    planner.reset(f, w)
    for _ in range(40):  # let the reference get up to speed, the vehicle on it
        ref = planner.refs.refs[0]
        ref.advance(0.05, ref.point(ref.progress_m), 3.0)
    ref = planner.refs.refs[0]
    v_a = ref.tangent(ref.progress_m) * ref.speed_at(ref.progress_m)
    p = ref.point(ref.progress_m)
    out = planner.plan(0.0, fleet([p.tolist()]), w).vel_ned_m_s[0]
    r = obstacle.center_ned_m - p
    r[2] = 0.0
    tau, r_m = pca(r, -v_a)
    r_f = 0.5 + 2.5 - np.linalg.norm(r_m)
    u = v_a * tau + r_f / np.linalg.norm(r_m) * (-r_m)
    expected = u / np.linalg.norm(u) * np.linalg.norm(v_a)
    assert np.allclose(out, expected, atol=1e-6)
    assert out[1] > 0.0  # away from the obstacle, to the right


def test_geometric_vector_sharing_splits_the_miss_distance_as_equation_12() -> None:
    """Two vehicles of the fleet head for each other: each takes |v_B|/(|v_A|+|v_B|) of
    the miss distance, so r_s = |r_A| + |r_B| + |r_m|."""
    p = np.array([[0.0, 0.0, -5.0], [6.0, 0.5, -5.0]])
    w = world([(60.0, 0.0, -5.0), (-30.0, 0.5, -5.0)], n=2)
    planner = GeometricPlanner(GeometricParams(position_gain=0.0))
    f = fleet(p.tolist())
    planner.reset(f, w)
    v_des = planner.refs.command(0.0, f)
    planner.refs.reset(f, w)  # plan() advances the same references again from the start
    out = planner.plan(0.0, f, w).vel_ned_m_s
    va, vb = v_des[0], v_des[1]
    r = p[1] - p[0]
    tau, r_m = pca(r, vb - va)
    r_f = 3.0 - np.linalg.norm(r_m)
    na, nb = np.linalg.norm(va), np.linalg.norm(vb)
    r_a = nb / (na + nb) * r_f / np.linalg.norm(r_m) * (-r_m)
    r_b = na / (na + nb) * r_f / np.linalg.norm(r_m) * r_m
    assert 0.0 < tau <= 10.0 and r_f > 0.0  # a conflict
    assert np.linalg.norm(r_a) + np.linalg.norm(r_b) + np.linalg.norm(r_m) == pytest.approx(3.0)
    u_a = va * tau + r_a
    assert np.allclose(out[0], u_a / np.linalg.norm(u_a) * na, atol=1e-6)
    u_b = vb * tau + r_b
    assert np.allclose(out[1], u_b / np.linalg.norm(u_b) * nb, atol=1e-6)


def test_geometric_keeps_its_side_on_a_frontal_course() -> None:
    obstacle = ObstacleEstimate(1, "sphere", np.array([4.0, 0.0, -5.0]), 0.5)
    w = world((100.0, 0.0, -5.0), (obstacle,))
    planner = GeometricPlanner(GeometricParams(cooperative=False))
    planner.reset(fleet([[0.0, 0.0, -5.0]]), w)
    sides = []
    for k, y in enumerate([0.0, -0.01, 0.01, -0.02, 0.02]):  # noise on the miss distance
        out = planner.plan(0.05 * k, fleet([[0.02 * k, y, -5.0]]), w).vel_ned_m_s[0]
        sides.append(np.sign(out[1]))
    assert sides == [1.0] * 5  # right, every time


# -- repulsion ----------------------------------------------------------------------------

def test_repulsion_force_is_equation_13() -> None:
    cos_a, v_r, v_max, r, r_s = 0.8, 4.0, 10.0, 7.0, 2.5
    expected = (cos_a * (30 + 30 * v_r / v_max) / (r - r_s)) ** 2
    got = repulsion_magnitude(np.array([cos_a]), np.array([v_r]), v_max, np.array([r]), r_s,
                              30.0, 30.0, 1e9)
    assert got[0] == pytest.approx(expected)
    sat = repulsion_magnitude(np.array([cos_a, 0.5, -0.5]), np.array([4.0, 1.0, 1.0]), v_max,
                              np.array([7.0, 2.0, 5.0]), r_s, 30.0, 30.0, 10.0)
    assert sat.tolist() == [10.0, 10.0, 0.0]  # saturated; inside r_s; receding: none


def test_repulsion_pushes_away_from_the_obstacle_and_sums_over_obstacles() -> None:
    """The sum of equation 13's forces, each straight away from its obstacle (side_weight
    0), then with side_weight 1 turned halfway to the side being passed; before the
    speed limit (the force itself)."""
    rel = np.array([[8.0, 2.0, 0.0], [8.0, -3.0, 0.0]])  # to two obstacles, unequal
    dist = np.linalg.norm(rel, axis=1) - 0.5
    v_rel = np.array([[4.0, 0.0, 0.0], [4.0, 1.0, 0.0]])
    away = -rel / np.linalg.norm(rel, axis=1)[:, None]
    mags = []
    for k in range(2):
        speed = np.linalg.norm(v_rel[k])
        cos_a = float(v_rel[k] @ -away[k]) / speed
        mags.append((cos_a * (30 + 30 * speed / 10.0) / (dist[k] - 2.5)) ** 2)
    straight = RepulsionPlanner(RepulsionParams(max_force_m_s=1e9, force_share=10.0,
                                                side_weight=0.0))
    got = straight._push(rel, dist, v_rel, 2.5, 10.0)
    assert np.allclose(got, mags[0] * away[0] + mags[1] * away[1])
    turned = RepulsionPlanner(RepulsionParams(max_force_m_s=1e9, force_share=10.0,
                                              side_weight=1.0))
    got = turned._push(rel, dist, v_rel, 2.5, 10.0)
    expected = np.zeros(3)
    for k in range(2):
        v_hat = v_rel[k] / np.linalg.norm(v_rel[k])
        across = away[k] - (away[k] @ v_hat) * v_hat
        d = away[k] + across / np.linalg.norm(across)
        expected += mags[k] * d / np.linalg.norm(d)
    assert np.allclose(got, expected)
    # with no relative motion there is no force
    assert np.allclose(straight._push(rel, dist, np.zeros((2, 3)), 2.5, 10.0), 0.0)


# -- A* -----------------------------------------------------------------------------------

def test_astar_on_an_empty_grid_is_the_grid_distance() -> None:
    grid = Grid(np.zeros(3), 1.0, (21, 11, 1))
    cost = np.ones(21 * 11)
    path = astar_search(grid, cost, np.array([0.0, 0, 0]), np.array([20.0, 5, 0]), planar=True)
    assert path is not None
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert length == pytest.approx(15.0 + 5.0 * math.sqrt(2.0))  # octile distance


def test_astar_goes_through_the_gap_in_a_wall() -> None:
    grid = Grid(np.zeros(3), 1.0, (21, 21, 1))
    cost = np.ones(21 * 21)
    for y in range(21):
        if y != 15:
            cost[grid.flat((10, y, 0))] = np.inf
    path = astar_search(grid, cost, np.array([0.0, 10, 0]), np.array([20.0, 10, 0]), True)
    assert path is not None
    assert any(np.allclose(p[:2], [10.0, 15.0]) for p in path)
    cost[grid.flat((10, 15, 0))] = np.inf
    assert astar_search(grid, cost, np.array([0.0, 10, 0]), np.array([20.0, 10, 0]), True) is None


def test_astar_reports_a_goal_inside_an_obstacle_unreachable_and_holds() -> None:
    obstacle = ObstacleEstimate(1, "sphere", np.array([20.0, 0.0, -5.0]), 0.5)
    w = world((20.0, 0.0, -5.0), (obstacle,))
    planner = AstarPlanner()
    f = fleet([[0.0, 0.0, -5.0]])
    planner.reset(f, w)
    sp = planner.plan(0.0, f, w)
    assert "unreachable" not in sp.diagnostics  # not yet: it holds for unreachable_after_s
    assert np.allclose(sp.vel_ned_m_s, 0.0)
    for t in (0.5, 0.9):
        assert "unreachable" not in planner.plan(t, fleet([[0.0, 0.0, -5.0]], t=t), w).diagnostics
    sp = planner.plan(1.0, fleet([[0.0, 0.0, -5.0]], t=1.0), w)
    assert "safety distance" in str(sp.diagnostics["unreachable"])
    assert np.allclose(sp.vel_ned_m_s, 0.0)


def test_astar_waits_out_a_moving_obstacle_crossing_its_goal() -> None:
    """A moving obstacle whose way crosses the goal, but not yet inside its safety
    distance there: no path for a moment is not an unreachable goal."""
    passing = ObstacleEstimate(1, "sphere", np.array([20.0, -5.0, -5.0]), 0.5,
                               np.array([0.0, 5.0, 0.0]), position_cov_m2=np.eye(3) * 1e-4,
                               source="track")
    w = world((20.0, 0.0, -5.0), (passing,))
    planner = AstarPlanner(AstarParams(planar=True))
    f = fleet([[0.0, 0.0, -5.0]])
    planner.reset(f, w)
    sp = planner.plan(0.0, f, w)
    assert "unreachable" not in sp.diagnostics


def test_astar_flies_round_an_obstacle_with_its_safety_distance() -> None:
    obstacle = ObstacleEstimate(1, "sphere", np.array([15.0, 0.0, -5.0]), 0.5)
    w = world((30.0, 0.0, -5.0), (obstacle,))
    planner = AstarPlanner(AstarParams(planar=True))
    f = fleet([[0.0, 0.0, -5.0]])
    planner.reset(f, w)
    sp = planner.plan(0.0, f, w)
    assert "unreachable" not in sp.diagnostics
    path = planner._plans[0].path
    assert path is not None
    # every leg keeps the safety distance (3 m from the centre), to the grid's resolution
    for a, b in zip(path[:-1], path[1:]):
        s = np.linspace(0, 1, 50)[:, None]
        d = np.linalg.norm(a + (b - a) * s - obstacle.center_ned_m, axis=1)
        assert d.min() >= 3.0 - 0.75, d.min()
    assert np.allclose(path[-1], [30.0, 0.0, -5.0])


def test_astar_with_no_way_through_says_so() -> None:
    """A wall of obstacles across the whole grid: no path."""
    wall = tuple(ObstacleEstimate(k, "cylinder", np.array([15.0, float(y), 0.0]), 1.0)
                 for k, y in enumerate(range(-40, 41, 2)))
    w = world((30.0, 0.0, -5.0), wall)
    planner = AstarPlanner(AstarParams(planar=True, unreachable_after_s=0.0))
    f = fleet([[0.0, 0.0, -5.0]])
    planner.reset(f, w)
    sp = planner.plan(0.0, f, w)
    assert "no path" in str(sp.diagnostics.get("unreachable"))


def test_astar_keeps_out_of_no_fly_zones() -> None:
    from offboard.common.geometry import NoFlyZone

    w = world((30.0, 0.0, -5.0))
    w = World(obstacles=(), goal=w.goal, formation_offsets_ned_m=None, v_max_m_s=10.0,
              d_safe_obstacle_m=1.0, d_safe_vehicle_m=3.0,
              no_fly_zones=(NoFlyZone(1, (15.0, 0.0), 4.0),))
    planner = AstarPlanner(AstarParams(planar=True))
    f = fleet([[0.0, 0.0, -5.0]])
    planner.reset(f, w)
    planner.plan(0.0, f, w)
    path = planner._plans[0].path
    assert path is not None
    for a, b in zip(path[:-1], path[1:]):
        pts = a + (b - a) * np.linspace(0, 1, 50)[:, None]
        assert np.hypot(pts[:, 0] - 15.0, pts[:, 1]).min() >= 4.0 + 1.0 - 0.75


# -- the formation's reference and the separation rule --------------------------------------

def formation_world(obstacles: tuple[ObstacleEstimate, ...] = (), goal_x: float = 60.0,
                    offsets: list[list[float]] | None = None) -> World:
    off = np.array(offsets if offsets is not None else [[0.0, -3.0, 0.0], [0.0, 3.0, 0.0]])
    return World(obstacles=obstacles,
                 goal=Goal(1.0, centre=Route(np.array([[goal_x, 0.0, -5.0]]))),
                 formation_offsets_ned_m=off, v_max_m_s=5.0, d_safe_obstacle_m=2.5,
                 d_safe_vehicle_m=2.5)


def test_a_formation_follows_one_reference_and_waits_for_a_vehicle_behind() -> None:
    from offboard.planning.reactive.common import ReferenceParams, References

    w = formation_world()
    refs = References(ReferenceParams())
    f = fleet([[0.0, -3.0, -5.0], [0.0, 3.0, -5.0]])
    refs.reset(f, w)
    assert refs.centre is not None and refs.refs == []
    assert np.allclose(refs.points(), [[0.0, -3.0, -5.0], [0.0, 3.0, -5.0]])
    for k in range(40):  # both on their slots: it moves on
        p = refs.points()
        refs.command(0.05 * k, fleet(p.tolist()), w)
    s = refs.centre.progress_m
    assert s > 1.0
    p = refs.points()
    held = [[p[0, 0] - 5.0, p[0, 1], p[0, 2]], p[1].tolist()]  # the first 5 m behind its slot
    for k in range(40, 60):
        refs.command(0.05 * k, fleet(held), w)
    assert refs.centre.progress_m == s  # the whole formation waits for it


def test_a_formation_does_not_wait_for_a_vehicle_whose_slot_is_in_an_obstacle() -> None:
    from offboard.planning.reactive.common import ReferenceParams, References

    pillar = ObstacleEstimate(1, "cylinder", np.array([3.0, -3.0, 0.0]), 1.0, height_m=20.0)
    w = formation_world((pillar,))
    refs = References(ReferenceParams())
    refs.reset(fleet([[0.0, -3.0, -5.0], [0.0, 3.0, -5.0]]), w)
    refs.command(0.0, fleet([[0.0, -3.0, -5.0], [0.0, 3.0, -5.0]]), w)
    for k in range(1, 40):  # the first vehicle held where it started, its slot by the pillar
        p = refs.points()
        refs.command(0.05 * k, fleet([[-5.0, -3.0, -5.0], p[1].tolist()]), w)
    assert refs.centre is not None and refs.centre.progress_m > 3.0  # moved on past it


def test_the_leash_slows_a_formation_before_it_stops_it() -> None:
    from offboard.planning.reactive.common import leash_rate

    assert leash_rate([], 3.0) == 1.0
    assert leash_rate([0.5, 1.5], 3.0) == 1.0
    assert leash_rate([2.25], 3.0) == pytest.approx(0.5)
    assert leash_rate([0.0, 3.0], 3.0) == 0.0


def test_keep_apart_holds_a_head_on_pair_and_turns_each_to_its_right() -> None:
    from offboard.planning.reactive.common import closing_limit, keep_apart

    f = fleet([[0.0, 0.0, -5.0], [8.0, 0.0, -5.0]])
    cmd = np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])
    out, changed, _ = keep_apart(cmd, f, 2.5, 2.0, 0.8, 1.0, 1.0)
    c = float(closing_limit(np.array([8.0 - 2.5]), 2.0, 0.8, 1.0)[0])
    assert changed.all()
    assert out[0, 0] - out[1, 0] == pytest.approx(c)  # the pair closes at the limit ...
    assert out[0, 0] == pytest.approx(c / 2.0)  # ... each at half of it
    assert out[0, 1] > 0.0 and out[1, 1] < 0.0  # each to its own right: they pass
    # c response + c^2 / (2 braking) = gap
    assert c * 0.8 + c * c / 4.0 == pytest.approx(8.0 - 2.5)


def test_keep_apart_leaves_neighbours_abreast_and_takes_all_against_an_idle_one() -> None:
    from offboard.planning.reactive.common import closing_limit, keep_apart

    abreast = fleet([[0.0, 0.0, -5.0], [0.0, 3.0, -5.0]])
    cmd = np.array([[5.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    out, changed, _ = keep_apart(cmd, abreast, 2.5, 2.0, 0.8, 1.0, 1.0)
    assert not changed.any() and np.allclose(out, cmd)  # 3 m apart, flying side by side
    idle = FleetState(0.0, ("uav1", "uav2"), np.array([[0.0, 0.0, -5.0], [6.0, 0.0, -5.0]]),
                      np.zeros((2, 3)), np.zeros(2), np.array([True, False]))
    out, _, _ = keep_apart(np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), idle, 2.5, 2.0, 0.8,
                        1.0, 0.0)
    assert out[0, 0] == pytest.approx(float(closing_limit(np.array([3.5]), 2.0, 0.8, 1.0)[0]))
    assert np.allclose(out[1], 0.0)  # not commanded: not changed


def test_a_goal_near_an_obstacle_shrinks_only_that_obstacles_safety_distance() -> None:
    from offboard.planning.reactive.common import goal_safety, obstacle_arrays

    near = ObstacleEstimate(1, "sphere", np.array([10.0, 2.5, -5.0]), 0.5)  # 2 m from the goal
    far = ObstacleEstimate(2, "sphere", np.array([30.0, 0.0, -5.0]), 0.5)
    inside = ObstacleEstimate(3, "sphere", np.array([50.0, 0.0, -5.0]), 1.0)
    arr = obstacle_arrays((near, far, inside))
    goals = np.array([[10.0, 0.0, -5.0], [50.0, 0.5, -5.0]])
    r_s = goal_safety(arr, goals, 3.0, 1.5, 0.5)
    assert r_s[0].tolist() == pytest.approx([1.5, 3.0, 3.0])  # 2 m less the 0.5 m margin
    assert r_s[1, 2] == 3.0  # a goal inside an obstacle keeps it: unreachable, as it is


def test_repulsion_does_not_push_formation_vehicles_off_their_slots() -> None:
    w = formation_world(offsets=[[0.0, -1.5, 0.0], [0.0, 1.5, 0.0]])
    planner = RepulsionPlanner()
    f = fleet([[0.0, -4.0, -5.0], [0.0, 4.0, -5.0]])  # 8 m apart, slots 3 m apart
    planner.reset(f, w)
    sp = planner.plan(0.0, f, w)
    assert sp.diagnostics["pushed"] == 0
    assert sp.vel_ned_m_s[0, 1] > 0.0 and sp.vel_ned_m_s[1, 1] < 0.0  # toward their slots


def test_astar_cost_keeps_d_safe_where_it_can_and_takes_a_gap_where_it_must() -> None:
    from offboard.planning.reactive.astar import cost_field

    grid = Grid(np.array([0.0, -20.0, -5.0]), 1.0, (41, 41, 1))
    # a wall across the way at x = 20 with a 4 m opening: narrower than 2 x 2.5 m
    wall = tuple(ObstacleEstimate(k, "cylinder", np.array([20.0, float(y), 0.0]), 1.0,
                                  height_m=20.0)
                 for k, y in enumerate(list(range(-21, -2, 2)) + list(range(3, 22, 2))))
    cost, removed = cost_field(grid, wall, 2.5, 1.0, 10.0, 1.0, 0.0, 1.5, None)
    gap = grid.flat(grid.index(np.array([20.0, 0.0, -5.0])))
    assert not removed[gap] and 1.0 < cost[gap] <= 11.0  # passable, at a cost
    assert removed[grid.flat(grid.index(np.array([20.0, -3.0, -5.0])))]
    assert cost[grid.flat(grid.index(np.array([5.0, 0.0, -5.0])))] == 1.0
    path = astar_search(grid, np.where(removed, np.inf, cost), np.array([0.0, 0.0, -5.0]),
                        np.array([40.0, 0.0, -5.0]), planar=True)
    assert path is not None and any(abs(p[0] - 20.0) < 0.5 and abs(p[1]) <= 1.0 for p in path)


def test_astar_plans_one_path_for_a_formation_and_a_detour_where_a_slot_is_blocked() -> None:
    pillar = ObstacleEstimate(1, "cylinder", np.array([15.0, 3.0, 0.0]), 1.0, height_m=20.0)
    w = formation_world((pillar,), goal_x=40.0)
    planner = AstarPlanner(AstarParams(planar=True))
    f = fleet([[0.0, -3.0, -5.0], [0.0, 3.0, -5.0]])
    planner.reset(f, w)
    assert planner._plans == [] and planner._centre is not None
    assert planner._centre.path is not None  # one path, the centre's
    sp = planner.plan(0.0, f, w)
    assert sp.diagnostics["detours"] == 1  # the second slot's way runs into the pillar
    assert planner._detours[0] is None and planner._detours[1] is not None
    path = planner._detours[1].path
    assert path is not None
    for a, b in zip(path[:-1], path[1:]):  # the detour keeps d_safe from the pillar
        pts = a + (b - a) * np.linspace(0, 1, 50)[:, None]
        assert np.hypot(pts[:, 0] - 15.0, pts[:, 1] - 3.0).min() >= 1.0 + 2.5 - 0.75
