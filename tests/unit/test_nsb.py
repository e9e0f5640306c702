"""NSB planner (seed 002) against the seed's equations and a closed-loop kinematic flight.

Seed 002: v_NSB = v_1 + N(J_1)[v_2 + N(J_2) v_3], v_k = J_k^+ sigma_dot_k, N(J) = I - J^+ J,
sigma_dot_o = lambda_o (d_safe - D), J_o = dD/dp; sigma_dot_f = lambda_f (d_f - (p - p_c)),
J_f = I; sigma_dot_d = lambda_d (p_d - p), lambda_d = v_max / sqrt(|p_d - p|^2 + r_d^2).

Inter-vehicle avoidance: the seed's lower-ID rule (``neighbour_rule = 'lower_id'``, the tests
that name it) and the reciprocal rule (the default; the tests at the end): a pair's distance
is one task of both vehicles, dD/dt >= h(D), h = lambda_o (d_safe - D) inside d_safe.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import pkgutil

import numpy as np
import pytest

from offboard.common.config import ConfigError
from offboard.domain import FleetState, Goal, ObstacleEstimate, Route, World
from offboard.planning import nsb
from offboard.planning.base import Planner
from offboard.planning.nsb import (
    NeighbourPairs,
    NsbParams,
    NsbPlanner,
    avoidance_task,
    fuse,
    fuse_terms,
    goal_gain,
    goal_task,
    leader_velocity,
    least_distance,
    lower_id_rule,
    neighbour_pairs,
    null_space_projector,
    obstacle_task,
    pair_floor,
    pair_jacobian,
    pair_rate,
    pair_reach_m,
    pair_shares,
    pinv_task,
    reciprocal_avoidance,
    roundabout_sidestep,
    saturate,
    saturate_groups,
    surface_distance,
    timed_leader,
)
from offboard.planning.params import describe_params, parse_params

EYE = np.eye(3)
SEED_RULE = NsbParams(neighbour_rule="lower_id")  # seed 002's lower-ID rule


def sphere(i: int, c: tuple[float, float, float], r: float,
           vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> ObstacleEstimate:
    return ObstacleEstimate(i, "sphere", np.array(c, dtype=float), r, np.array(vel, dtype=float))


def fleet(pos: np.ndarray, t_s: float = 0.0, active: np.ndarray | None = None) -> FleetState:
    n = pos.shape[0]
    return FleetState(t_s, tuple(f"uav{i}" for i in range(n)), np.asarray(pos, dtype=float),
                      np.zeros((n, 3)), np.zeros(n),
                      np.ones(n, dtype=bool) if active is None else active)


def world(offsets: np.ndarray, obstacles: tuple[ObstacleEstimate, ...] = (),
          goal: np.ndarray | None = None, times: np.ndarray | None = None,
          v_max: float = 8.0, d_obs: float = 7.0, d_veh: float = 3.0,
          radius: float = 1.0) -> World:
    goal = np.array([[100.0, 0.0, -10.0]]) if goal is None else goal
    return World(obstacles, Goal(radius, centre=Route(np.asarray(goal, dtype=float), times)),
                 np.asarray(offsets, dtype=float), v_max, d_obs, d_veh)


def random_unit_rows(rng: np.random.Generator, k: int, max_cond: float = 1e3) -> np.ndarray:
    """k random unit rows (k <= 3) with condition number below max_cond (full row rank)."""
    while True:
        J = rng.standard_normal((k, 3))
        J /= np.linalg.norm(J, axis=1, keepdims=True)
        if np.linalg.cond(J) < max_cond:
            return J


# ----------------------------------------------------------------------- 1. task 1 is exact


@pytest.mark.parametrize("stacked", [False, True])
@pytest.mark.parametrize("k", [1, 2, 3])
def test_fused_velocity_meets_the_highest_task_exactly(k: int, stacked: bool) -> None:
    # J_1 v_NSB = sigma_dot_1,d for any lower tasks (seed 002, below the fusion formula)
    rng = np.random.default_rng(100 + k)
    for _ in range(200):
        J1 = random_unit_rows(rng, k)
        s1 = rng.uniform(0.0, 10.0, k)
        J2 = rng.standard_normal((int(rng.integers(1, 4)), 3))
        tasks = [(J1, s1), (J2, rng.standard_normal(J2.shape[0])), (EYE, rng.standard_normal(3))]
        v = fuse(tasks, stacked=stacked)
        np.testing.assert_allclose(J1 @ v, s1, rtol=0, atol=1e-9)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_planner_setpoint_meets_the_avoidance_rates_when_unsaturated(k: int) -> None:
    # vehicle 0 inside the shells of k obstacles (spheres around it), v_max high so the
    # fused velocity is not saturated: J_o v = lambda_o (d_safe - D) row by row
    rng = np.random.default_rng(7 + k)
    prm = NsbParams()  # positions under the ground too: the fusion alone
    for _ in range(50):
        p0 = rng.uniform(-5, 5, 3)
        J_dirs = random_unit_rows(rng, k)
        obs = tuple(sphere(m, tuple(p0 - (1.0 + rng.uniform(1, 5)) * J_dirs[m]), 1.0)
                    for m in range(k))
        pos = np.array([p0, p0 + [50.0, 0, 0]])
        w = world(rng.uniform(-3, 3, (2, 3)), obs, v_max=1e4, d_obs=7.0)
        planner = NsbPlanner(prm)
        f = fleet(pos)
        planner.reset(f, w)
        planner.leader_pos_ned_m = planner.leader_pos_ned_m + rng.normal(0, 2, 3)  # off-slot
        vel = planner.plan(0.0, f, w).vel_ned_m_s
        J, s = obstacle_task(p0, obs, np.zeros((0, 3)), 7.0, 3.0, prm.lambda_o)
        assert J.shape == (k, 3)
        np.testing.assert_allclose(J, J_dirs, atol=1e-12)  # unit normals from centre to drone
        np.testing.assert_allclose(J @ vel[0], s, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------- 2. projectors


@pytest.mark.parametrize("k", [1, 2, 3, 4, 6])
def test_projectors_are_symmetric_idempotent_and_annihilated_by_J(k: int) -> None:
    rng = np.random.default_rng(200 + k)
    J = rng.standard_normal((64, k, 3))
    J[::4, -1] = J[::4, 0]  # every fourth stack rank deficient (a repeated row)
    N = null_space_projector(J)
    np.testing.assert_allclose(N @ N, N, atol=1e-12)  # N N = N
    np.testing.assert_allclose(N, np.swapaxes(N, -1, -2), atol=1e-12)  # N = N^T
    np.testing.assert_allclose(J @ N, 0.0, atol=1e-12)  # J N = 0
    # rank-nullity: trace N = 3 - rank J
    rank = np.linalg.matrix_rank(J)
    np.testing.assert_allclose(np.trace(N, axis1=-2, axis2=-1), 3 - rank, atol=1e-9)


def test_projector_edge_cases_and_full_row_rank_formula() -> None:
    np.testing.assert_allclose(null_space_projector(EYE), 0.0, atol=1e-15)  # N(J_f = I) = {0}
    np.testing.assert_allclose(null_space_projector(np.zeros((2, 3))), EYE)  # inactive task
    np.testing.assert_allclose(null_space_projector(np.zeros((0, 3))), EYE)  # no rows at all
    rng = np.random.default_rng(3)
    J = rng.standard_normal((2, 3))
    s = rng.standard_normal(2)
    # full row rank: J^+ = J^T (J J^T)^-1
    np.testing.assert_allclose(pinv_task(J, s), J.T @ np.linalg.solve(J @ J.T, s), atol=1e-12)
    # batched equals per-matrix
    Js = rng.standard_normal((5, 3, 3))
    ss = rng.standard_normal((5, 3))
    np.testing.assert_allclose(pinv_task(Js, ss),
                               [np.linalg.pinv(a) @ b for a, b in zip(Js, ss)], atol=1e-12)


def test_nested_and_stacked_fusion_agree_when_the_middle_task_is_identity() -> None:
    rng = np.random.default_rng(4)
    J1 = random_unit_rows(rng, 2)
    tasks = [(J1, rng.standard_normal(2)), (EYE, rng.standard_normal(3)),
             (EYE, rng.standard_normal(3))]
    np.testing.assert_allclose(fuse(tasks), fuse(tasks, stacked=True), atol=1e-12)
    # seed 002's three-task formula, written out
    v1, v2, v3 = (np.linalg.pinv(J) @ s for J, s in tasks)
    N1 = EYE - np.linalg.pinv(J1) @ J1
    np.testing.assert_allclose(fuse(tasks), v1 + N1 @ (v2 + 0.0 * v3), atol=1e-12)
    # with J_f = I the goal task contributes nothing: N(J_f) = 0
    np.testing.assert_allclose(fuse_terms(tasks)[2], 0.0, atol=1e-15)


# ----------------------------------------------------------------------- 3. never towards


@pytest.mark.parametrize("saturation", ["scale", "priority"])
def test_lower_tasks_never_push_along_an_active_obstacle_normal(saturation: str) -> None:
    rng = np.random.default_rng(300)
    # positions anywhere, under the ground too: the fusion alone
    prm = NsbParams(saturation=saturation, neighbour_rule="lower_id")  # type: ignore[arg-type]
    checked = 0
    for _ in range(300):
        n = 3
        pos = rng.uniform(-6, 6, (n, 3))
        obs = (sphere(0, tuple(rng.uniform(-6, 6, 3)), rng.uniform(0.5, 2.0)),
               ObstacleEstimate(1, "cylinder", np.array([*rng.uniform(-6, 6, 2), 0.0]),
                                float(rng.uniform(0.5, 2.0)), height_m=float(rng.uniform(2, 12))))
        w = world(rng.uniform(-4, 4, (n, 3)), obs, goal=rng.uniform(-50, 50, (1, 3)),
                  v_max=float(rng.uniform(0.5, 8.0)), d_obs=4.0, d_veh=3.0)
        f = fleet(pos)
        planner = NsbPlanner(prm)
        planner.reset(f, w)
        vel = planner.plan(0.0, f, w).vel_ned_m_s
        J_all, s_all = avoidance_task(pos, obs, lower_id_rule(f.active), 4.0, 3.0, prm.lambda_o)
        s_f = planner.leader_vel_ned_m_s + prm.lambda_f * (w.formation_offsets_ned_m
                                                            - (pos - planner.leader_pos_ned_m))
        for i in range(n):
            rows = np.any(J_all[i] != 0.0, axis=1)
            J, s = J_all[i, rows], s_all[i, rows]
            if J.shape[0] == 0 or J.shape[0] > 3 or np.linalg.cond(J) > 1e3:
                continue  # task 1 inactive, or least-squares (inconsistent) rows
            checked += 1
            terms = fuse_terms([(J, s), (EYE, s_f[i]), (EYE, np.zeros(3))])
            # the lower tasks add nothing along the normals: J_o (v_NSB - v_1) = 0
            np.testing.assert_allclose(J @ (terms[1] + terms[2]), 0.0, atol=1e-9)
            np.testing.assert_allclose(J @ terms[0], s, atol=1e-9)  # J_o v_1 = sigma_dot_o
            # after v_max saturation: still moving away from (or along) every active surface
            assert np.all(J @ vel[i] >= -1e-9)
            assert np.linalg.norm(vel[i]) <= w.v_max_m_s * (1 + 1e-12)
    assert checked > 100


# ----------------------------------------------------------------------- 4. lower-ID rule


def test_lower_id_rule_drone0_ignores_drone1_and_drone1_avoids_drone0() -> None:
    prm = SEED_RULE
    pos = np.array([[0.0, 0.0, -10.0], [1.0, 0.0, -10.0]])  # 1 m apart, d_safe_vehicle 3 m
    offsets = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])  # slots pull them together
    # only vehicle-vehicle rows here
    J0, _ = obstacle_task(pos[0], (), np.zeros((0, 3)), 7.0, 3.0, prm.lambda_o)
    J1, s1 = obstacle_task(pos[1], (), pos[:1], 7.0, 3.0, prm.lambda_o)
    assert J0.shape == (0, 3)
    np.testing.assert_allclose(J1, [[1.0, 0.0, 0.0]])  # from drone 0 to drone 1
    np.testing.assert_allclose(s1, [prm.lambda_o * (3.0 - 1.0)])
    J, s = avoidance_task(pos, (), lower_id_rule(np.array([True, True])), 7.0, 3.0, prm.lambda_o)
    assert not np.any(J[0]) and np.allclose(J[1, 0], [1.0, 0.0, 0.0])

    w = world(offsets, goal=np.array([[0.0, 0.0, -10.0]]), v_max=1e3)
    f = fleet(pos)
    planner = NsbPlanner(prm)
    planner.reset(f, w)
    vel = planner.plan(0.0, f, w).vel_ned_m_s
    p_c = planner.leader_pos_ned_m
    v_c = planner.leader_vel_ned_m_s
    # drone 0: pure formation keeping, as if drone 1 were not there
    np.testing.assert_allclose(vel[0], v_c + prm.lambda_f * (offsets[0] - (pos[0] - p_c)),
                               atol=1e-12)
    # drone 1: moves away from drone 0 at exactly lambda_o (d_safe - D) = 10 m/s
    assert vel[1, 0] == pytest.approx(prm.lambda_o * 2.0, abs=1e-12)


def test_inactive_vehicle_gets_zero_setpoint_and_is_avoided_by_everyone() -> None:
    pos = np.array([[0.0, 0.0, -10.0], [2.0, 0.0, -10.0]])
    act = np.array([True, False])
    avoids = lower_id_rule(act)
    assert avoids[0, 1] and not avoids[1, 0]  # drone 0 avoids the inactive drone 1
    w = world(np.array([[0.0, 0.0, 0.0], [-2.0, 0.0, 0.0]]), v_max=1e3)
    planner = NsbPlanner(SEED_RULE)
    f = fleet(pos, active=act)
    planner.reset(f, w)
    np.testing.assert_allclose(planner.leader_pos_ned_m, pos[0])  # mean over active only
    sp = planner.plan(0.0, f, w)
    np.testing.assert_array_equal(sp.vel_ned_m_s[1], 0.0)
    assert sp.vel_ned_m_s[0, 0] == pytest.approx(-5.0 * (3.0 - 2.0), abs=1e-9)
    assert np.all(np.isnan(sp.yaw_rad))


# ----------------------------------------------------------------------- 5. goal gain


def test_goal_gain_tends_to_vmax_far_away_and_is_vmax_over_sqrt2_at_r_d() -> None:
    v_max, r_d = 8.0, 1.0
    u = np.array([0.6, 0.0, -0.8])
    far = goal_task(np.zeros(3), 1e4 * u, v_max, r_d)
    # |v| = v_max d / sqrt(d^2 + r_d^2) = v_max (1 - r_d^2/(2 d^2) + ...)
    assert np.linalg.norm(far) == pytest.approx(v_max, rel=1e-8)
    np.testing.assert_allclose(far / np.linalg.norm(far), u, atol=1e-12)
    at_rd = goal_task(np.zeros(3), r_d * u, v_max, r_d)
    assert np.linalg.norm(at_rd) == pytest.approx(v_max / math.sqrt(2.0), rel=1e-12)
    assert goal_gain(0.0, v_max, r_d) == pytest.approx(v_max / r_d)  # finite at the goal
    d = np.linspace(0.0, 100.0, 1001)
    speed = d * goal_gain(d, v_max, r_d)
    assert np.all(np.diff(speed) > 0) and np.all(speed < v_max)  # monotone, never above v_max
    # the virtual leader uses the same law, slowed by 1 / (1 + (e_max / e_wait)^2)
    v_c = leader_velocity(np.zeros(3), r_d * u, 0.0, v_max, r_d, 1.5)
    assert np.linalg.norm(v_c) == pytest.approx(v_max / math.sqrt(2.0), rel=1e-12)
    v_c = leader_velocity(np.zeros(3), 1e4 * u, 1.5, v_max, r_d, 1.5)
    assert np.linalg.norm(v_c) == pytest.approx(v_max / 2.0, rel=1e-8)


# ----------------------------------------------------------------------- 6. closed loop


TET_R_M = 4.0  # circumradius of the tetrahedron formation; edge = R sqrt(8/3) = 6.53 m


def tetrahedron() -> np.ndarray:
    return TET_R_M * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / math.sqrt(3)


@pytest.mark.parametrize("rule", ["lower_id", "reciprocal"])
@pytest.mark.parametrize("saturation", ["scale", "priority"])
def test_closed_loop_tetrahedron_passes_two_spheres_safely_and_reforms(saturation: str,
                                                                       rule: str) -> None:
    """Seed 002's simulation: 4 drones, tetrahedron, two spheres; lambda_o = 5, d_safe = 7 m,
    lambda_f = 5, v_max = 8 m/s, r_d = 1 m; kinematic vehicles p += v dt at 20 Hz.

    Bounds (derived):
    * obstacle surface: while a row is active, J v >= 0 (test 3) and a sphere is convex, so
      |x + v dt| >= |x| + x.v dt >= |x|: D does not decrease. Inactive, D >= d_safe and one
      step lowers it by at most v_max dt. Hence D >= d_safe - v_max dt = 6.6 m always.
    * vehicles (i > j, row active): with |v_1| <= v_max kept (priority saturation),
      dD/dt = lambda_o (d_v - D) - J v_j >= lambda_o (d_v - D) - v_max, so D cannot fall
      below d_v - v_max / lambda_o, plus one step of both vehicles: d_v - v_max/lambda_o -
      2 v_max dt = 2.6 m. (With "scale" saturation J v_i = s lambda_o (d_v - D), s <= 1, and
      the bound is not guaranteed; it is checked empirically.)
    * formation error once no avoidance row is active: with u = v_c - lambda_f e and
      |v_c| <= v_max, d|e|^2/dt = -2 lambda_f |e|^2 unsaturated and
      <= -(2/lambda_f)(v_max - |v_c|)(|u| - |v_c|) <= 0 saturated: |e_i| never grows.
      Trailing the leader far from the goal, v_c = v_max / (1 + (e/w)^2), so
      de/dt = -(v_max - |v_c|) <= -v_max e^2 / (2 w^2) for e <= w, i.e. after e_max <= w at
      t_w, e_max(t) <= w / (1 + v_max (t - t_w) / (2 w)); for e >= w the rate is at least
      v_max / 2, so t_w - t_off <= 2 (e(t_off) - w) / v_max. At the goal e -> 0.
    Measured (scale / priority): D_min 6.6005 / 6.6008 m, vehicle gap 4.68 / 4.68 m, e/bound
    at most 0.25 / 0.96, all vehicles in their goal regions at t = 38.2 / 39.1 s.

    With the reciprocal rule the vehicles here fly exactly their commands, for which every
    pair keeps dD/dt >= h(D) (and h(D) >= lambda_o (d_v - D)); by the per-tick bound of the
    planner's module docstring, D >= d_v once D >= d_v.
    """
    dt, v_max, d_obs, d_veh, lam_o = 0.05, 8.0, 7.0, 5.0, 5.0
    w_wait = 1.5
    offsets = tetrahedron()
    start = np.array([0.0, 0.0, -15.0])
    goal = np.array([120.0, 0.0, -15.0])
    obs = (sphere(0, (40.0, 7.0, -15.0), 2.0), sphere(1, (80.0, -6.0, -14.0), 2.0))
    w = world(offsets, obs, goal=goal[None], v_max=v_max, d_obs=d_obs, d_veh=d_veh, radius=1.0)
    rng = np.random.default_rng(2002)
    pos = start + offsets + rng.normal(0.0, 0.3, (4, 3))
    # seed 002's formation: the slots and the leader as it writes them
    planner = NsbPlanner(NsbParams(lambda_o=lam_o, lambda_f=5.0, r_d_m=1.0,
                                            leader_wait_error_m=w_wait,
                                            saturation=saturation,  # type: ignore[arg-type]
                                            neighbour_rule=rule,  # type: ignore[arg-type]
                                            project_slots=False, leader_path=False,
                                            leader_min_speed_fraction=0.0))
    _as_registered: Planner = planner  # the interface a registered planner meets (mypy)
    planner.reset(fleet(pos), w)
    i_low = np.tril_indices(4, -1)
    d_obs_min = d_veh_min = np.inf
    e_hist, any_row = [], []
    steps = int(60.0 / dt)
    for k in range(steps):
        t = k * dt
        f = fleet(pos, t)
        sp = planner.plan(t, f, w)
        any_row.append(int(sp.diagnostics["avoidance_rows"]) > 0)  # obstacle or pair rows
        vel = sp.vel_ned_m_s
        e_hist.append(np.linalg.norm(pos - planner.leader_pos_ned_m - offsets, axis=1).max())
        assert np.all(np.linalg.norm(vel, axis=1) <= v_max * (1 + 1e-12))
        pos = pos + vel * dt  # kinematic integrator
        clear = np.array([surface_distance(pos, ob)[0] for ob in obs])
        d_obs_min = min(d_obs_min, float(clear.min()))
        gaps = np.linalg.norm(pos[:, None] - pos[None, :], axis=2)[i_low]
        d_veh_min = min(d_veh_min, float(gaps.min()))
    e = np.array(e_hist)
    rows = np.array(any_row)

    # reached: every vehicle within the goal radius of its own goal point, and at rest
    assert np.all(np.linalg.norm(pos - goal - offsets, axis=1) < w.goal.radius_m * 1e-3)
    # the obstacles were met (rows active) and respected
    assert rows.sum() > 50
    assert d_obs_min >= d_obs - v_max * dt - 1e-9  # 6.6 m; measured 6.6008 m
    assert d_obs_min < d_obs  # ... and the shells were entered, so the bound is tight
    assert d_veh_min >= d_veh - v_max / lam_o - 2 * v_max * dt  # 2.6 m; measured ~4.7 m
    if rule == "reciprocal":  # every pair kept at dD/dt >= h(D) for what the vehicles fly
        assert d_veh_min >= d_veh - 1e-9
    # formation error after the last avoidance row switched off
    k_off = int(np.nonzero(rows)[0].max()) + 1
    after = e[k_off:]
    assert np.all(np.diff(after) <= 1e-9)  # never grows
    k_w = k_off + int(np.argmax(after <= w_wait))
    t_rel = (np.arange(k_w, steps) - k_w) * dt
    bound = w_wait / (1.0 + v_max * t_rel / (2.0 * w_wait))
    assert np.all(e[k_w:] <= bound + 1e-9)
    # while e >= w the trailing vehicle gains at >= v_max / 2: back below w in 2 (e - w)/v_max
    assert (k_w - k_off) * dt <= 2.0 * max(e[k_off] - w_wait, 0.0) / v_max + dt
    assert e[-1] < 1e-6


# ----------------------------------------------------------------------- 7. many rows


def test_two_obstacles_and_a_neighbour_at_once_are_all_respected() -> None:
    # drone 1's slot lies between two spheres and next to drone 0: k = 3 rows at once;
    # the seed's equations exactly: its lower-ID rule, without the neighbour-velocity
    # feed-forward
    prm = NsbParams(feedforward_neighbour_velocity=False, neighbour_rule="lower_id",
                    goal_aware_d_safe=False, project_slots=False, leader_path=False,
                    leader_min_speed_fraction=0.0)
    d_obs, d_veh, v_max, dt = 3.0, 3.0, 8.0, 0.05
    obs = (sphere(0, (10.0, 3.0, -10.0), 1.0), sphere(1, (11.0, -2.5, -9.0), 1.0))
    pos = np.array([[10.0, 0.0, -12.0], [0.0, 0.0, -10.0]])
    offsets = np.array([[0.0, 0.0, -2.0], [0.0, 0.0, 0.0]])
    w = world(offsets, obs, goal=np.array([[10.0, 0.0, -10.0]]), v_max=v_max, d_obs=d_obs,
              d_veh=d_veh)
    planner = NsbPlanner(prm)
    planner.reset(fleet(pos), w)
    planner.leader_pos_ned_m = np.array([10.0, 0.0, -10.0])  # drone 1's slot: between the two
    max_rows = 0
    for k in range(400):
        f = fleet(pos, k * dt)
        J, s = avoidance_task(pos, obs, lower_id_rule(f.active), d_obs, d_veh, prm.lambda_o)
        vel = planner.plan(k * dt, f, w).vel_ned_m_s
        rows1 = np.any(J[1] != 0.0, axis=1)
        max_rows = max(max_rows, int(rows1.sum()))
        # every active row of drone 1 is obeyed: moving away or along each surface
        assert np.all(J[1, rows1] @ vel[1] >= -1e-9)
        if rows1.sum() == 3 and np.linalg.norm(vel[1]) < v_max:  # square, full rank, exact
            np.testing.assert_allclose(J[1, rows1] @ vel[1], s[1, rows1], atol=1e-9)
        pos = pos + vel * dt
        for ob in obs:
            assert np.all(surface_distance(pos, ob)[0] >= d_obs - v_max * dt - 1e-9)
        assert np.linalg.norm(pos[1] - pos[0]) >= d_veh - v_max * dt - 1e-9
    assert max_rows == 3


def test_more_rows_than_dimensions_are_fused_by_least_squares() -> None:
    # k = 5 > 3 rows (4 spheres and a neighbour): v_1 = J^+ sigma_dot minimises |J v - s|
    prm = NsbParams()
    p = np.array([0.0, 0.0, -10.0])
    dirs = np.array([[1, 0, 0], [-1, 0.1, 0], [0, 1, 0], [0, -1, 0.2]], dtype=float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    obs = tuple(sphere(m, tuple(p - 2.5 * dirs[m]), 1.0) for m in range(4))
    J, s = obstacle_task(p, obs, np.array([p + [0.3, 0.3, 1.0]]), 2.0, 3.0, prm.lambda_o)
    assert J.shape == (5, 3)
    v1 = pinv_task(J, s)
    np.testing.assert_allclose(v1, np.linalg.lstsq(J, s, rcond=None)[0], atol=1e-12)
    np.testing.assert_allclose(J.T @ (J @ v1 - s), 0.0, atol=1e-9)  # normal equations
    np.testing.assert_allclose(null_space_projector(J), 0.0, atol=1e-12)  # nothing left below


# ----------------------------------------------------------------------- geometry, batching


def test_cylinder_distance_is_horizontal_below_the_top_and_to_the_rim_above() -> None:
    cyl = ObstacleEstimate(1, "cylinder", np.array([0.0, 0.0, -99.0]), 2.0, height_m=10.0)
    pos = np.array([[5.0, 0.0, -3.0], [0.0, 1.0, -14.0], [6.0, 0.0, -13.0], [0.0, 0.0, -5.0]])
    D, G = surface_distance(pos, cyl)
    np.testing.assert_allclose(D, [3.0, 4.0, 5.0, -2.0], atol=1e-12)  # centre's down ignored
    np.testing.assert_allclose(G[:3], [[1, 0, 0], [0, 0, -1], [0.8, 0, -0.6]], atol=1e-12)
    # gradient = finite difference of D (away from the axis and the rim circle)
    rng = np.random.default_rng(5)
    obstacles = (cyl, sphere(2, (1.0, 2.0, -3.0), 1.5),
                 ObstacleEstimate(3, "cylinder", np.array([4.0, -1.0, 0.0]), 1.0))
    for ob in obstacles:
        p = rng.uniform(-12, 12, (200, 3))
        D, G = surface_distance(p, ob)
        h = 1e-6
        fd = np.stack([(surface_distance(p + h * e, ob)[0] - surface_distance(p - h * e, ob)[0])
                       / (2 * h) for e in EYE], axis=1)
        np.testing.assert_allclose(G, fd, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(G, axis=1), 1.0, atol=1e-12)


def test_batched_avoidance_task_equals_the_per_vehicle_task() -> None:
    rng = np.random.default_rng(6)
    n = 12
    pos = rng.uniform(-8, 8, (n, 3))
    obs = (sphere(0, (0.0, 0.0, 0.0), 2.0),
           ObstacleEstimate(1, "cylinder", np.array([3.0, 3.0, 0.0]), 1.0, height_m=4.0))
    act = rng.random(n) > 0.2
    avoids = lower_id_rule(act)
    J, s = avoidance_task(pos, obs, avoids, 3.0, 4.0, 5.0)
    for i in range(n):
        Ji, si = obstacle_task(pos[i], obs, pos[avoids[i]], 3.0, 4.0, 5.0)
        k = Ji.shape[0]
        np.testing.assert_allclose(J[i, :k], Ji, atol=1e-12)
        np.testing.assert_allclose(s[i, :k], si, atol=1e-12)
        assert not np.any(J[i, k:]) and not np.any(s[i, k:])


def test_moving_obstacle_velocity_is_fed_forward_in_its_row() -> None:
    # dD/dt = J (v_i - v_obs) = lambda_o (d_safe - D)
    ob = sphere(0, (5.0, 0.0, 0.0), 1.0, vel=(-3.0, 1.0, 0.0))
    J, s = obstacle_task(np.zeros(3), (ob,), np.zeros((0, 3)), 7.0, 3.0, 5.0)
    np.testing.assert_allclose(J, [[-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(s, [5.0 * (7.0 - 4.0) + 3.0])
    J, s = obstacle_task(np.zeros(3), (ob,), np.zeros((0, 3)), 7.0, 3.0, 5.0,
                         feedforward_obstacle_velocity=False)
    np.testing.assert_allclose(s, [15.0])


# ----------------------------------------------------------------------- leader, saturation


def test_leader_starts_at_mean_slot_and_integrates_with_tick_dt() -> None:
    rng = np.random.default_rng(8)
    offsets = rng.uniform(-3, 3, (5, 3))
    pos = rng.uniform(-3, 3, (5, 3))
    w = world(offsets, goal=np.array([[30.0, 40.0, -10.0]]))
    planner = NsbPlanner()
    planner.reset(fleet(pos), w)
    p0 = np.mean(pos - offsets, axis=0)
    np.testing.assert_allclose(planner.leader_pos_ned_m, p0)
    planner.plan(10.0, fleet(pos, 10.0), w)  # first tick: dt = 0, the leader does not move
    np.testing.assert_allclose(planner.leader_pos_ned_m, p0)
    v_c = planner.leader_vel_ned_m_s.copy()
    e_max = np.linalg.norm(pos - p0 - offsets, axis=1).max()
    # the seed's law, with the leader's floor (a quarter of the speed) below its wait
    np.testing.assert_allclose(v_c, leader_velocity(p0, w.goal.centre.final_ned_m, e_max, 8.0, 1.0,
                                                    1.5, NsbParams().leader_min_speed_fraction))
    planner.plan(10.25, fleet(pos, 10.25), w)
    np.testing.assert_allclose(planner.leader_pos_ned_m, p0 + 0.25 * v_c)  # p_c += v_c dt


def test_untimed_leader_visits_waypoints_in_turn() -> None:
    wps = np.array([[10.0, 0.0, -10.0], [10.0, 10.0, -10.0], [0.0, 10.0, -10.0]])
    offsets = np.zeros((1, 3))
    w = world(offsets, goal=wps, radius=0.5)
    planner = NsbPlanner()
    pos = np.array([[0.0, 0.0, -10.0]])
    planner.reset(fleet(pos), w)
    visited = []
    for k in range(1200):
        f = fleet(pos, k * 0.05)
        pos = pos + planner.plan(k * 0.05, f, w).vel_ned_m_s * 0.05
        if not visited or visited[-1] != planner.waypoint_index:
            visited.append(planner.waypoint_index)
    assert visited == [0, 1, 2]
    np.testing.assert_allclose(pos[0], wps[-1], atol=1e-3)


def test_timed_leader_is_piecewise_linear_and_clamped() -> None:
    times = np.array([2.0, 6.0])
    pts = np.array([[4.0, 0.0, 0.0], [4.0, 8.0, 0.0]])
    p, v, k = timed_leader(4.0, times, pts)
    np.testing.assert_allclose(p, [4.0, 4.0, 0.0])
    np.testing.assert_allclose(v, [0.0, 2.0, 0.0])
    assert k == 1
    p, v, _ = timed_leader(9.0, times, pts)
    np.testing.assert_allclose(p, pts[-1])
    np.testing.assert_allclose(v, 0.0)
    # in the planner: times are since mission start (reset), from the initial centre
    w = world(np.zeros((1, 3)), goal=pts, times=times)
    planner = NsbPlanner()
    planner.reset(fleet(np.zeros((1, 3)), t_s=100.0), w)
    planner.plan(101.0, fleet(np.zeros((1, 3)), t_s=101.0), w)
    np.testing.assert_allclose(planner.leader_pos_ned_m, [2.0, 0.0, 0.0])  # half way to wp 0
    np.testing.assert_allclose(planner.leader_vel_ned_m_s, [2.0, 0.0, 0.0])
    planner.plan(107.0, fleet(np.zeros((1, 3)), t_s=107.0), w)
    np.testing.assert_allclose(planner.leader_pos_ned_m, pts[-1])


def test_saturation_scales_the_vector_and_keeps_its_direction() -> None:
    v = np.array([[30.0, 40.0, 0.0], [1.0, 2.0, 2.0], [0.0, 0.0, 0.0]])
    out = saturate(v, 10.0)
    np.testing.assert_allclose(out, [[6.0, 8.0, 0.0], [1.0, 2.0, 2.0], [0.0, 0.0, 0.0]])


def test_params_are_frozen_and_checked() -> None:
    prm = NsbParams()
    assert (prm.lambda_o, prm.lambda_f, prm.r_d_m, prm.leader_wait_error_m) == (5, 5, 1, 1.5)
    with pytest.raises(AttributeError):
        prm.lambda_o = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="lambda_f"):
        NsbParams(lambda_f=0.0)
    with pytest.raises(ValueError, match="saturation"):
        NsbParams(saturation="clip")  # type: ignore[arg-type]
    assert NsbPlanner.name == "nsb"


def test_neighbour_velocity_feedforward_makes_the_distance_follow_the_seed_law() -> None:
    """A lower-ID neighbour that does not avoid closes in at 3 m/s; with its velocity fed
    forward, the higher-ID drone's relative distance rate is lambda_o (d_safe - D)."""
    prm = NsbParams()
    d_veh = 3.0
    pos = np.array([[0.0, 0.0, -10.0], [2.0, 0.0, -10.0]])
    vel_j = np.array([[3.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # drone 0 heads at drone 1
    J, s = avoidance_task(pos, (), lower_id_rule(np.array([True, True])), 1.0, d_veh,
                          prm.lambda_o, vel_ned_m_s=vel_j)
    assert J.shape[1] == 1 and not np.any(J[0] != 0)  # drone 0 has no row
    u = J[1, 0]
    np.testing.assert_allclose(u, [1.0, 0.0, 0.0])
    v1 = pinv_task(J[1], s[1])
    # dD/dt = u . (v_1 - v_0) = lambda_o (d_safe - D)
    assert u @ (v1 - vel_j[0]) == pytest.approx(prm.lambda_o * (d_veh - 2.0), rel=1e-12)


def test_neighbour_rows_take_the_closer_of_reference_and_vehicle_pair() -> None:
    """With the vehicles' measured positions given, a neighbour row's distance and normal
    come from whichever of the reference pair and the vehicle pair is closer, so a
    vehicle lagging its reference is still kept clear."""
    lam, d_veh, d_obs = 5.0, 2.0, 2.0
    avoids = lower_id_rule(np.array([True, True]))
    # references 3 m apart (no row on them); the vehicles 1 m apart, along east
    ref = np.array([[0.0, 0.0, -5.0], [3.0, 0.0, -5.0]])
    veh = np.array([[0.0, 0.0, -5.0], [0.0, 1.0, -5.0]])
    J, s = avoidance_task(ref, (), avoids, d_obs, d_veh, lam)
    assert J.shape[1] == 0  # on the references alone nothing is near
    J, s = avoidance_task(ref, (), avoids, d_obs, d_veh, lam, actual_pos_ned_m=veh)
    assert not np.any(J[0])  # drone 0 avoids nobody (lower-ID rule)
    np.testing.assert_allclose(J[1, 0], [0.0, 1.0, 0.0])
    assert s[1, 0] == pytest.approx(lam * (d_veh - 1.0))
    # and the other way round: the references are the closer pair
    J, s = avoidance_task(veh[:, [1, 0, 2]] * [1, 3, 1], (), avoids, d_obs, d_veh, lam,
                          actual_pos_ned_m=np.array([[0.0, 0.0, -5.0], [0.0, 3.0, -5.0]]))
    np.testing.assert_allclose(J[1, 0], [1.0, 0.0, 0.0])
    assert s[1, 0] == pytest.approx(lam * (d_veh - 1.0))
    # obstacle rows stay on the references: 3 m off the surface, no row, whatever the vehicle
    obs = (sphere(0, (0.0, 0.0, 0.0), 1.0),)
    one = np.array([True])
    J, s = avoidance_task(np.array([[4.0, 0.0, 0.0]]), obs, lower_id_rule(one), d_obs, d_veh,
                          lam, actual_pos_ned_m=np.array([[0.0, 2.5, 0.0]]))
    assert J.shape[1] == 0


def test_planner_keeps_a_lagging_vehicle_clear_of_its_neighbour() -> None:
    """The planner's reference of drone 1 is 2 m from drone 0's, but drone 1 itself lags
    behind it, 0.8 m north of drone 0: with the guard, drone 1 moves away from drone 0
    along the vehicles' own separation; on the references alone it closes in."""
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    w = world(offsets, goal=np.array([[0.0, 0.0, -5.0]]), d_veh=2.0, v_max=50.0)  # leader at rest
    pos = np.array([[0.0, 0.0, -5.0], [0.0, 4.0, -5.0]])
    measured = np.array([[0.0, 0.0, -5.0], [0.8, 0.0, -5.0]])

    def separating_rate(guard: bool) -> float:
        planner = NsbPlanner(NsbParams(avoid_closer_position=guard))
        planner.reset(fleet(pos), w)
        planner.reference_ned_m = np.array([[0.0, 0.0, -5.0], [0.0, 2.0, -5.0]])
        vel = planner.plan(0.0, fleet(measured), w).vel_ned_m_s
        return float((vel[1] - vel[0]) @ [1.0, 0.0, 0.0])  # d/dt of the north gap

    assert separating_rate(True) > 1.0
    assert separating_rate(False) < 0.0


# ----------------------------------------------------------------------- 8. reciprocal rule
#
# A pair's distance D is one task of both vehicles: J = [u^T, -u^T], J^+ h = (u h/2, -u h/2),
# and the fused velocity keeps every pair at dD/dt >= h(D): h = lambda_o (d_safe - D) inside
# d_safe (seed 002), -(sqrt(2 a x + b^2) - b) outside, x = D - d_safe, b = a (t_r + 1/lambda_o).


def own_goals(goals: np.ndarray, v_max: float = 5.0, d_veh: float = 2.5,
              radius: float = 0.5) -> World:
    """A world without formation: each vehicle flies to its own goal."""
    return World((), Goal(radius, vehicles=tuple(Route(np.asarray(g, float)[None]) for g in goals)),
                 None, v_max, 3.0, d_veh)


def ring(n: int, r_m: float, down_m: float = -5.0) -> np.ndarray:
    ang = 2.0 * np.pi * np.arange(n) / n
    return np.stack([r_m * np.cos(ang), r_m * np.sin(ang), np.full(n, down_m)], axis=1)


def pair_gaps(pos: np.ndarray) -> np.ndarray:
    iu = np.triu_indices(pos.shape[0], 1)
    return np.linalg.norm(pos[:, None] - pos[None, :], axis=2)[iu]


def test_the_reciprocal_rule_is_the_default_and_the_seed_rule_stays_selectable() -> None:
    assert NsbParams().neighbour_rule == "reciprocal"
    # every parameter is declared with param(...) and described
    for f in dataclasses.fields(NsbParams):
        assert "offboard.param" in f.metadata, f.name
    assert all(info.doc for info in describe_params(NsbParams))
    prm = parse_params(NsbParams, {"neighbour_rule": "lower_id"}, "m.toml", "planner.nsb")
    assert prm.neighbour_rule == "lower_id"
    for bad in ({"neighbour_rule": "higher_id"}, {"braking_m_s2": 0.0},
                {"reaction_s": -1.0}, {"sidestep_gain": -0.5}):
        with pytest.raises(ConfigError):
            parse_params(NsbParams, bad, "m.toml", "planner.nsb")
    with pytest.raises(ValueError, match="neighbour_rule"):
        NsbParams(neighbour_rule="higher_id")  # type: ignore[arg-type]


def test_seed_rule_gives_the_seed_rows_in_the_planner() -> None:
    # three drones in a triangle of sides 1.2, 1.17, 1.17 m, d_safe 3 m, at rest on their
    # slots: with the lower-ID rule drone i has one row per lower neighbour,
    # sigma_dot = lambda_o (d - D) (+ J v_j = 0 at rest); drone 0 none. The planner's fused
    # velocity meets them exactly.
    pos = np.array([[0.0, 0.0, -10.0], [1.2, 0.0, -10.0], [0.6, 1.0, -10.0]])
    offsets = pos - pos.mean(axis=0)
    w = world(offsets, goal=pos.mean(axis=0)[None], v_max=1e3)
    planner = NsbPlanner(SEED_RULE)
    planner.reset(fleet(pos), w)
    sp = planner.plan(0.0, fleet(pos), w)
    assert sp.diagnostics["avoidance_rows"] == 3  # drone 1: {0}, drone 2: {0, 1}
    J, s = avoidance_task(pos, (), lower_id_rule(np.ones(3, dtype=bool)), 7.0, 3.0, 5.0)
    np.testing.assert_allclose(s[1, :1], [5.0 * (3.0 - 1.2)])
    np.testing.assert_allclose(s[2, :2], 5.0 * (3.0 - math.hypot(0.6, 1.0)))
    assert not np.any(J[0])
    for i in (1, 2):
        rows = np.any(J[i] != 0.0, axis=1)
        np.testing.assert_allclose(J[i, rows] @ sp.vel_ned_m_s[i], s[i, rows], atol=1e-9)
    np.testing.assert_allclose(sp.vel_ned_m_s[0], 0.0, atol=1e-12)  # drone 0 ignores both


def test_pair_rate_is_the_seed_law_inside_and_a_stopping_curve_outside() -> None:
    lam, d, a, t_r = 5.0, 2.5, 4.0, 1.0
    inside = np.linspace(0.0, d, 51)
    np.testing.assert_allclose(pair_rate(inside, d, lam, a, t_r), lam * (d - inside),
                               rtol=0, atol=1e-12)
    # outside: a pair closing at c = -h(D) that reacts for t_r + 1/lambda_o and then brakes
    # at a covers exactly x = D - d_safe, c (t_r + 1/lambda_o) + c^2 / (2 a) = x
    x = np.geomspace(1e-4, 100.0, 300)
    c = -pair_rate(d + x, d, lam, a, t_r)
    assert np.all(c > 0.0)
    np.testing.assert_allclose(c * (t_r + 1.0 / lam) + c * c / (2.0 * a), x, rtol=1e-9)
    # continuous at d_safe and never faster than the seed's law on either side
    assert abs(float(pair_rate(d + 1e-9, d, lam, a, t_r))) < 1e-8
    D = np.linspace(0.0, 50.0, 2001)
    assert np.all(np.abs(pair_rate(D, d, lam, a, t_r)) <= lam * np.abs(D - d) + 1e-12)
    # along dD/dt = h(D) the deceleration h'(D) h(D) stays below a
    h = pair_rate(D[D > d], d, lam, a, t_r)
    decel = np.gradient(h, D[D > d]) * h
    assert np.all(decel[1:-1] < a) and np.all(decel[1:-1] > 0.0)
    # the reach inverts it: a pair closing at C is held from pair_reach_m on
    for closing in (0.5, 5.0, 16.0):
        D_reach = pair_reach_m(closing, d, lam, a, t_r)
        assert -float(pair_rate(D_reach, d, lam, a, t_r)) == pytest.approx(closing, rel=1e-12)


def test_each_vehicle_of_a_close_pair_takes_half_the_rate_and_an_active_one_all_of_it() -> None:
    lam, d, br = 5.0, 2.5, 2.0
    pos = np.array([[0.0, 0.0, -5.0], [1.5, 0.0, -5.0]])  # 1.5 m apart, along north
    no_obs = (np.zeros((2, 0, 3)), np.zeros((2, 0)))
    for act, want in ((np.array([True, True]), [[-2.5, 0, 0], [2.5, 0, 0]]),
                      (np.array([True, False]), [[-5.0, 0, 0], [0, 0, 0]]),
                      (np.array([False, True]), [[0, 0, 0], [5.0, 0, 0]])):
        ref, _ = neighbour_pairs(pos, act)
        res = reciprocal_avoidance(*no_obs, np.zeros((2, 3)), ref, None, act, d, lam, br, 100.0)
        # dD/dt = lambda_o (d - D) = 5 m/s: shared 2.5 / 2.5, or all of it by the active one
        np.testing.assert_allclose(res.vel_ned_m_s, want, atol=1e-9)
        s_first, s_second = pair_shares(ref, act)
        np.testing.assert_allclose(res.vel_ned_m_s[0] @ [-1, 0, 0], s_first[0] * 5.0, atol=1e-9)
        np.testing.assert_allclose(res.vel_ned_m_s[1] @ [1, 0, 0], s_second[0] * 5.0, atol=1e-9)
    # through the planner: two hovering vehicles inside d_safe, each at its own goal
    w = own_goals(pos, v_max=100.0)
    planner = NsbPlanner()
    planner.reset(fleet(pos), w)
    vel = planner.plan(0.0, fleet(pos), w).vel_ned_m_s
    np.testing.assert_allclose(vel, [[-2.5, 0, 0], [2.5, 0, 0]], atol=1e-9)
    # the seed's rule instead: drone 0 stays, drone 1 takes the whole rate
    planner = NsbPlanner(SEED_RULE)
    planner.reset(fleet(pos), w)
    vel = planner.plan(0.0, fleet(pos), w).vel_ned_m_s
    np.testing.assert_allclose(vel, [[0, 0, 0], [5.0, 0, 0]], atol=1e-9)


def test_pressed_pair_distance_follows_the_seed_law_in_closed_form() -> None:
    """Two vehicles 1 m apart, each one's goal behind the other: the pair row is on and,
    the vehicles flying their commands (p += v dt), D_{k+1} = D_k + dt lambda_o (d - D_k),
    i.e. D_k = d - (d - D_0)(1 - lambda_o dt)^k, the discrete seed law, with no turn."""
    lam, d, dt = 5.0, 2.5, 0.04
    pos = np.array([[-0.5, 0.0, -5.0], [0.5, 0.0, -5.0]])
    w = own_goals(np.array([[20.0, 0.0, -5.0], [-20.0, 0.0, -5.0]]))
    planner = NsbPlanner(NsbParams(sidestep_gain=0.0))
    planner.reset(fleet(pos), w)
    D = [1.0]
    for k in range(100):
        pos = pos + planner.plan(k * dt, fleet(pos, k * dt), w).vel_ned_m_s * dt
        D.append(float(np.linalg.norm(pos[1] - pos[0])))
    k = np.arange(101)
    np.testing.assert_allclose(D, d - (d - 1.0) * (1.0 - lam * dt) ** k, rtol=0, atol=1e-9)


def head_on(prm: NsbParams, steps: int, lag_s: float | None = None, gap_m: float = 40.0,
            v_max: float = 5.0
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two vehicles on the north axis, each flying to the other's start, at 25 Hz.

    ``lag_s`` None: kinematic, p += v dt. Otherwise each vehicle follows its command through
    a first-order velocity loop with time constant lag_s and a 6.9 m/s^2 limit (35 deg
    tilt), integrated at 500 Hz. Returns (D (k,), allowed closing -h(D_k), closing rate of
    the commands, final positions, east coordinate of the south vehicle (k,))."""
    dt, sub = 0.04, 20
    start = np.array([[-gap_m / 2, 0.0, -5.0], [gap_m / 2, 0.0, -5.0]])
    w = own_goals(start[::-1], v_max=v_max)
    planner = NsbPlanner(prm)
    pos, vel = start.copy(), np.zeros((2, 3))
    planner.reset(fleet(pos), w)
    D, allowed, closing, east = [], [], [], []
    for k in range(steps):
        cmd = planner.plan(k * dt, fleet(pos, k * dt), w).vel_ned_m_s
        u = (pos[0] - pos[1]) / np.linalg.norm(pos[0] - pos[1])
        D.append(float(np.linalg.norm(pos[0] - pos[1])))
        allowed.append(-float(pair_rate(D[-1], 2.5, prm.lambda_o, 2 * prm.braking_m_s2,
                                        prm.reaction_s)))
        closing.append(-float(u @ (cmd[0] - cmd[1])))
        east.append(float(pos[0, 1]))
        for _ in range(sub):
            if lag_s is None:
                vel = cmd
            else:
                acc = (cmd - vel) / lag_s
                norm = np.maximum(np.linalg.norm(acc, axis=1), 1e-12)
                acc *= np.minimum(1.0, 6.9 / norm)[:, None]
                vel = vel + acc * dt / sub
            pos = pos + vel * dt / sub
    return np.array(D), np.array(allowed), np.array(closing), pos, np.array(east)


def test_head_on_pair_without_a_turn_approaches_d_safe_monotonically() -> None:
    # kinematic: the commands never close faster than the law, D never rises, and it
    # comes down to d_safe without passing it (the seed's first-order law, outside d_safe)
    D, allowed, closing, _, _ = head_on(NsbParams(sidestep_gain=0.0), 500)
    assert np.all(closing <= allowed + 1e-9)
    assert np.all(np.diff(D) <= 1e-12)  # monotone approach, no oscillation
    assert D.min() >= 2.5 - 1e-9  # no overshoot past d_safe
    assert D[-1] - 2.5 < 0.05  # ... and it gets there (the goals push on)
    assert closing.max() > 4.0  # the pair did close fast before braking


def test_head_on_pair_turns_round_and_passes_without_oscillation() -> None:
    D, allowed, closing, pos, east = head_on(NsbParams(), 600)
    assert np.all(closing <= allowed + 1e-9)
    assert D.min() >= 2.5 - 1e-9
    # D falls to one minimum and rises after it: dD/dt changes sign once
    k = int(np.argmin(D))
    assert np.all(np.diff(D[:k + 1]) <= 1e-12) and np.all(np.diff(D[k:]) >= -1e-12)
    # both reached each other's start; the one heading north passed to the east
    np.testing.assert_allclose(pos[:, :2], [[20.0, 0.0], [-20.0, 0.0]], atol=0.5)
    assert east.min() > -1e-9 and east.max() > 1.0


def test_head_on_pair_with_a_velocity_loop_keeps_0p9_d_safe_and_the_seed_rule_does_not() -> None:
    """The vehicles follow their commands with a lag (first-order velocity loop, 0.55 s,
    about the bundled simulator's 1/1.8 s velocity P gain, 6.9 m/s^2 limit): the
    anticipation of the closing-speed limit keeps the pair above 0.9 d_safe; seed 002's
    rule, which reacts at d_safe from 2 v_max, does not (measured 10.3 m turning, 2.50 m
    braking alone, 0.05 m)."""
    D, _, _, _, _ = head_on(NsbParams(), 600, lag_s=0.55)
    assert D.min() >= 0.9 * 2.5
    D, _, _, _, _ = head_on(NsbParams(sidestep_gain=0.0), 600, lag_s=0.55)  # braking alone
    assert D.min() >= 0.9 * 2.5
    D_seed, _, _, _, _ = head_on(SEED_RULE, 600, lag_s=0.55)
    assert D_seed.min() < 0.5 * 2.5


def test_roundabout_turns_each_vehicle_to_its_right() -> None:
    # vehicle 0 south of vehicle 1, heading north at it: it turns east, vehicle 1 west
    pos = np.array([[-2.0, 0.0, -5.0], [2.0, 0.0, -5.0]])
    act = np.array([True, True])
    ref, _ = neighbour_pairs(pos, act)
    turn = roundabout_sidestep(ref, np.array([2.0]), act, 2)
    np.testing.assert_allclose(turn, [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]], atol=1e-12)
    # it is added below the avoidance task: the pair's rate is still exactly h(D)
    res = reciprocal_avoidance(np.zeros((2, 0, 3)), np.zeros((2, 0)),
                               np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]]), ref, None, act,
                               2.5, 5.0, 2.0, 100.0, 1.0)
    h = float(pair_rate(4.0, 2.5, 5.0, 4.0, 1.0))
    assert ref.rate(res.vel_ned_m_s)[0] == pytest.approx(h, abs=1e-9)
    assert res.vel_ned_m_s[0, 1] > 0.0 and res.vel_ned_m_s[1, 1] < 0.0


def test_eight_vehicles_meeting_in_the_centre_circle_one_way_and_all_arrive() -> None:
    """Eight vehicles on a 10 m circle, each flying to the opposite point (every goal
    straight behind a neighbour): no deadlock, every pair kept at d_safe, every vehicle
    turning the same way round. Kinematic, p += v dt, 25 Hz."""
    dt, d = 0.04, 2.5
    pos = ring(8, 10.0)
    goals = ring(8, 10.0)[[4, 5, 6, 7, 0, 1, 2, 3]]
    w = own_goals(goals, d_veh=d)
    planner = NsbPlanner()
    planner.reset(fleet(pos), w)
    swept = np.zeros(8)
    min_gap = np.inf
    for k in range(int(30.0 / dt)):
        new = pos + planner.plan(k * dt, fleet(pos, k * dt), w).vel_ned_m_s * dt
        a0, a1 = np.arctan2(pos[:, 1], pos[:, 0]), np.arctan2(new[:, 1], new[:, 0])
        swept += np.angle(np.exp(1j * (a1 - a0)))
        pos = new
        min_gap = min(min_gap, float(pair_gaps(pos).min()))
    assert min_gap >= d - 1e-9
    np.testing.assert_allclose(pos, goals, atol=0.1)
    assert np.all(swept < -2.5) or np.all(swept > 2.5), swept  # all half way round, one way


def test_tracking_term_is_in_the_vehicle_pair_rows() -> None:
    """The references lead their vehicles towards each other (as when the vehicles lag on
    acceleration); the vehicles are sent v + k (p_ref - p), and that is what keeps the
    vehicle pair's law: u_p . (cmd_0 - cmd_1) >= h(D_p)."""
    pos = np.array([[-6.0, 0.0, -5.0], [6.0, 0.0, -5.0]])
    w = own_goals(pos[::-1])
    prm = NsbParams()
    planner = NsbPlanner(prm)
    planner.reset(fleet(pos), w)
    planner.reference_ned_m = pos + [[1.5, 0.0, 0.0], [-1.5, 0.0, 0.0]]
    planner._reference_vel = np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])
    cmd = planner.plan(0.04, fleet(pos, 0.04), w).vel_ned_m_s
    h = float(pair_rate(12.0, 2.5, prm.lambda_o, 2 * prm.braking_m_s2, prm.reaction_s))
    rate = float((cmd[0] - cmd[1]) @ [-1.0, 0.0, 0.0])
    assert rate >= h - 1e-9
    assert rate == pytest.approx(h, abs=1e-9)  # and it binds: the goals close faster
    # without the vehicle rows (references only) the command closes faster than allowed
    planner = NsbPlanner(NsbParams(avoid_closer_position=False))
    planner.reset(fleet(pos), w)
    planner.reference_ned_m = pos + [[1.5, 0.0, 0.0], [-1.5, 0.0, 0.0]]
    planner._reference_vel = np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])
    cmd = planner.plan(0.04, fleet(pos, 0.04), w).vel_ned_m_s
    assert float((cmd[0] - cmd[1]) @ [-1.0, 0.0, 0.0]) < h - 1.0


def test_least_distance_meets_the_kkt_conditions() -> None:
    rng = np.random.default_rng(900)
    for _ in range(200):
        p, q = int(rng.integers(1, 12)), int(rng.integers(1, 8))
        G = rng.standard_normal((p, q))
        f = rng.standard_normal(p)
        sol = least_distance(G, f)
        if sol is None:  # random rows may be inconsistent
            continue
        z, u = sol
        slack = G @ z - f
        assert np.all(slack >= -1e-8)  # feasible
        assert np.all(u >= 0.0)
        # z = G^T mu with mu >= 0 on the binding rows only (complementary slackness)
        mu = np.linalg.lstsq(G[u > 0].T, z, rcond=None)[0] if np.any(u > 0) else np.zeros(0)
        np.testing.assert_allclose(G[u > 0].T @ mu if mu.size else 0.0 * z, z, atol=1e-7)
        assert np.all(mu >= -1e-7)
        np.testing.assert_allclose(slack[u > 0], 0.0, atol=1e-7)
    assert least_distance(np.array([[1.0], [-1.0]]), np.array([1.0, 1.0])) is None  # z>=1, z<=-1


def nearest_feasible(w: np.ndarray, A: np.ndarray, h: np.ndarray, E: np.ndarray,
                     e: np.ndarray) -> np.ndarray:
    """argmin |v - w|^2 subject to A v >= h and E v = e, by a general solver (SLSQP)."""
    from scipy.optimize import minimize

    cons = [{"type": "ineq", "fun": lambda v: A @ v - h, "jac": lambda v: A}]
    if E.shape[0]:
        cons.append({"type": "eq", "fun": lambda v: E @ v - e, "jac": lambda v: E})
    sol = minimize(lambda v: 0.5 * np.sum((v - w) ** 2), w, jac=lambda v: v - w,
                   constraints=cons, method="SLSQP", options={"ftol": 1e-12, "maxiter": 500})
    assert sol.success, sol.message
    return np.asarray(sol.x)


def test_reciprocal_velocity_is_the_nearest_one_that_keeps_every_pair_law() -> None:
    """Against a general solver (SLSQP): v = argmin |v - w'|^2 subject to the obstacle rows
    (equalities) and every pair row u . (v_i - v_j) >= h(D); and it is the NSB fusion
    v_1 + N(J_1) w' of the rows that bind."""
    rng = np.random.default_rng(901)
    checked = 0
    for _ in range(40):
        n = int(rng.integers(3, 6))
        pos = rng.uniform(-4.0, 4.0, (n, 3)) * [1, 1, 0.3]
        act = rng.random(n) > 0.15
        obs = (sphere(0, tuple(rng.uniform(-4, 4, 3)), 1.0),)
        J_o, s_o = avoidance_task(pos, obs, np.zeros((n, n), dtype=bool), 2.0, 2.5, 5.0)
        w = rng.uniform(-5.0, 5.0, (n, 3))
        ref, _ = neighbour_pairs(pos, act)
        res = reciprocal_avoidance(J_o, s_o, w, ref, None, act, 2.5, 5.0, 2.0, 1e3, 1.0,
                                   sidestep_gain=0.0)
        if not res.feasible or not res.on.any():
            continue
        checked += 1
        h = res.floor_m_s
        A = pair_jacobian(res.pairs, act, n)
        own, slot = np.nonzero(np.any(J_o != 0.0, axis=2) & act[:, None])  # active rows
        E = np.zeros((own.size, n, 3))
        E[np.arange(own.size), own] = J_o[own, slot]
        E = E.reshape(-1, 3 * n)
        free = np.repeat(act, 3)  # inactive vehicles' velocities are 0, not planned
        x = nearest_feasible(w.ravel()[free], A[:, free], h, E[:, free], s_o[own, slot])
        np.testing.assert_allclose(res.unsaturated_ned_m_s.ravel()[free], x, atol=1e-5)
        assert np.all(A @ res.unsaturated_ned_m_s.ravel() >= h - 1e-9)
        # the NSB fusion of the binding rows: v = v_1 + N(J_1) w, J_1 v = sigma_dot_1
        J1 = np.concatenate([E, A[res.on]])
        v1 = np.linalg.pinv(J1) @ np.concatenate([s_o[own, slot], h[res.on]])
        np.testing.assert_allclose(res.v1_ned_m_s.ravel(), v1, atol=1e-9)
    assert checked >= 10


def test_group_saturation_keeps_every_pair_law_outside_d_safe() -> None:
    rng = np.random.default_rng(902)
    for _ in range(200):
        n = 6
        pos = rng.uniform(-10, 10, (n, 3))
        act = np.ones(n, dtype=bool)
        ref, _ = neighbour_pairs(pos, act)
        floor = -rng.uniform(0.0, 6.0, len(ref))  # pairs outside d_safe: h <= 0
        v = rng.uniform(-12, 12, (n, 3))
        out = saturate_groups(np.zeros_like(v), v, 5.0, ref, floor)
        assert np.all(np.linalg.norm(out, axis=1) <= 5.0 + 1e-9)
        met = ref.rate(v) >= floor
        assert np.all(ref.rate(out)[met] >= floor[met] - 1e-9)
        # one factor per vehicle or group, each <= 1: directions are kept
        cos = np.einsum("ni,ni->n", out, v) / (np.linalg.norm(out, axis=1)
                                                * np.linalg.norm(v, axis=1))
        np.testing.assert_allclose(cos, 1.0, atol=1e-9)


# ----------------------------------------------------------------------- 9. at fleet scale
#
# The reference below is the reciprocal rule's first formulation, slow but direct: every
# component of the considered rows (vehicles linked by any row, both ends active) that
# holds a late row is solved at once, by least distance (Lawson-Hanson NNLS) over all its
# rows, then fused with the pseudo-inverse of its binding rows. The planner's own solution
# visits only the rows that break, so its cost grows with the vehicles actually tied.


def _components(n: int, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    parent = list(range(n))

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in zip(first.tolist(), second.tolist()):
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[ra] = rb
    return np.array([root(x) for x in range(n)], dtype=np.intp)


def reference_reciprocal(J_o: np.ndarray, s_o: np.ndarray, lower: np.ndarray,
                         ref_pairs: NeighbourPairs, vehicle_pairs: NeighbourPairs | None,
                         act: np.ndarray, d_safe: float, lambda_o: float, braking: float,
                         v_max: float, reaction_s: float = 0.0, saturation: str = "scale",
                         sidestep_gain: float = 1.0, rcond: float = 1e-6,
                         late_with_inactive_obstacle_velocity: bool = False) -> dict:
    """The first formulation of :func:`reciprocal_avoidance`. With
    ``late_with_inactive_obstacle_velocity`` it reproduces its slip: an inactive vehicle's
    obstacle velocity J_o^+ sigma_dot_o (never flown) entered the test of which rows are
    late."""
    n = act.shape[0]
    w = np.where(act[:, None], lower, 0.0)

    def floor(rows: NeighbourPairs) -> np.ndarray:
        return pair_floor(rows, act, d_safe, lambda_o, braking, reaction_s)

    h_ref = floor(ref_pairs)
    blocked = np.maximum(np.minimum(h_ref, 0.0) - ref_pairs.rate(w), 0.0)
    turn_rows = ref_pairs
    if vehicle_pairs is not None:
        h_veh = floor(vehicle_pairs)
        blocked_veh = np.maximum(np.minimum(h_veh, 0.0) - vehicle_pairs.rate(w), 0.0)
        by_vehicle = blocked_veh > blocked
        turn_rows = NeighbourPairs(ref_pairs.first, ref_pairs.second,
                                   np.where(by_vehicle[:, None], vehicle_pairs.unit,
                                            ref_pairs.unit),
                                   ref_pairs.dist_m, ref_pairs.bias_m_s)
        blocked = np.maximum(blocked, blocked_veh)
        pairs = NeighbourPairs.concat([ref_pairs, vehicle_pairs])
        h = np.concatenate([h_ref, h_veh])
    else:
        pairs, h = ref_pairs, h_ref
    w = w + roundabout_sidestep(turn_rows, sidestep_gain * blocked, act, n)
    keep = h > -2.0 * v_max
    pairs, h = pairs.select(keep), h[keep]
    v1, rest = fuse_terms([(J_o, s_o), (EYE, w)], rcond)
    v1 = np.array(np.broadcast_to(v1, (n, 3)))
    rest = np.array(rest)
    if not late_with_inactive_obstacle_velocity:
        v1 = np.where(act[:, None], v1, 0.0)
    both = act[pairs.first] & act[pairs.second]
    labels = _components(n, pairs.first[both], pairs.second[both])
    row_label = np.where(act[pairs.first], labels[pairs.first], labels[pairs.second])
    late = pairs.rate(v1 + rest) < h - 1e-9
    on = np.zeros(len(pairs), dtype=bool)
    feasible = True
    if late.any():
        tied_labels = np.unique(row_label[late])
        idx = np.nonzero(np.isin(labels, tied_labels) & act)[0]
        cand = np.isin(row_label, tied_labels)
        m = idx.shape[0]
        own, slot = np.nonzero(np.any(J_o[idx] != 0.0, axis=2))
        E = np.zeros((own.shape[0], m, 3))
        E[np.arange(own.shape[0]), own] = J_o[idx[own], slot]
        E = E.reshape(-1, 3 * m)
        e = s_o[idx[own], slot]
        A = pair_jacobian(pairs.select(cand), act, n).reshape(-1, n, 3)[:, idx].reshape(-1, 3 * m)
        wt = w[idx].reshape(3 * m)
        if E.shape[0]:
            x_e = pinv_task(E, e - E @ wt, rcond)
            _, sv, vt = np.linalg.svd(E, full_matrices=True)
            Z = vt[int(np.count_nonzero(sv > rcond * sv[0])):].T
        else:
            x_e, Z = np.zeros(3 * m), np.eye(3 * m)
        sol = least_distance(A @ Z, h[cand] - A @ (wt + x_e))
        if sol is not None:
            u = sol[1]
            on[np.nonzero(cand)[0]] = u > 1e-12 * max(float(u.max()), 1e-300)
        else:
            feasible = False
            on = late.copy()
        J_p = pair_jacobian(pairs.select(on), act, n).reshape(-1, n, 3)[:, idx]
        J1 = np.concatenate([E, J_p.reshape(-1, 3 * m)], axis=0)
        Jp = np.linalg.pinv(J1, rcond=rcond)
        v1[idx] = (Jp @ np.concatenate([e, h[on]])).reshape(m, 3)
        rest[idx] = (wt - Jp @ (J1 @ wt)).reshape(m, 3)
    v1 = np.where(act[:, None], v1, 0.0)
    rest = np.where(act[:, None], rest, 0.0)
    vel = saturate_groups(v1, rest, v_max, pairs, h, saturation)
    return {"vel": vel, "unsaturated": v1 + rest, "v1": v1, "on": on, "feasible": feasible,
            "pairs": pairs, "h": h}


def random_fleet(rng: np.random.Generator, n: int, lagging: bool
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[ObstacleEstimate, ...]]:
    """(references (n, 3), vehicles (n, 3) or None-like copy, active (n,), obstacles):
    vehicles in a box sized for about 3 neighbours within 4 m, a few pushed into close
    pairs, some inactive, two obstacles among them."""
    side = 2.2 * n ** (1 / 3) + 2.0
    pos = rng.uniform(-side, side, (n, 3)) * [1.0, 1.0, 0.4]
    for i in rng.choice(n, size=max(1, n // 5), replace=False):  # close pairs
        j = int(rng.integers(n))
        if j != i:
            pos[i] = pos[j] + rng.normal(0.0, 0.6, 3)
    act = rng.random(n) > 0.15
    obs = (sphere(0, tuple(rng.uniform(-side, side, 3) * [1, 1, 0.4]), float(rng.uniform(0.5, 2))),
           ObstacleEstimate(1, "cylinder", np.array([*rng.uniform(-side, side, 2), 0.0]),
                            float(rng.uniform(0.5, 2.0)), height_m=float(rng.uniform(2, 20))))
    veh = pos + (rng.normal(0.0, 0.8, (n, 3)) if lagging else 0.0)
    return pos, veh, act, obs


def assert_same_as_reference(res, ref: dict) -> None:
    """Same rows, same rows on, the same velocities up to rounding. The saturated velocity
    is held to 1e-5 m/s only: under 'priority' saturation a vehicle whose v_1 is at v_max
    has room sqrt(v_max^2 - |v_1|^2) for the rest, and the square root turns a 1e-13
    difference in |v_1|^2 into 3e-7 (times |v_rest|)."""
    np.testing.assert_array_equal(res.pairs.first, ref["pairs"].first)
    np.testing.assert_array_equal(res.pairs.second, ref["pairs"].second)
    np.testing.assert_allclose(res.floor_m_s, ref["h"], rtol=0, atol=1e-12)
    assert res.feasible == ref["feasible"]
    np.testing.assert_array_equal(res.on, ref["on"])
    np.testing.assert_allclose(res.unsaturated_ned_m_s, ref["unsaturated"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.v1_ned_m_s, ref["v1"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.vel_ned_m_s, ref["vel"], rtol=0, atol=1e-5)


@pytest.mark.parametrize("seed", range(12))
def test_reciprocal_solution_equals_the_whole_component_reference(seed: int) -> None:
    """Seeded random fleets of 2-30 vehicles, obstacles, inactive vehicles, close pairs,
    reference and vehicle rows (vehicles lagging their references), with and without the
    turn, both saturations: the same rows on and the same velocities as the reference
    that solves every tied component at once."""
    rng = np.random.default_rng(4200 + seed)
    lam, d_veh, d_obs, brake, t_r = 5.0, 2.0, 2.5, 2.0, 1.0
    cases = on_cases = 0
    for _ in range(12):
        n = int(rng.integers(2, 31))
        lagging = bool(rng.random() < 0.6)
        pos, veh, act, obs = random_fleet(rng, n, lagging)
        J_o, s_o = avoidance_task(pos, obs, np.zeros((n, n), dtype=bool), d_obs, d_veh, lam)
        w = rng.uniform(-6.0, 6.0, (n, 3))
        k = 1.0 if lagging else 0.0
        ref_rows, veh_rows = neighbour_pairs(pos, act, veh if lagging else None, k)
        v_max = float(rng.choice([3.0, 5.0, 1e3]))
        saturation = str(rng.choice(["scale", "priority"]))
        turn = float(rng.choice([0.0, 1.0]))
        res = reciprocal_avoidance(J_o, s_o, w, ref_rows, veh_rows, act, d_veh, lam, brake,
                                   v_max, t_r, saturation, turn)
        ref = reference_reciprocal(J_o, s_o, w, ref_rows, veh_rows, act, d_veh, lam, brake,
                                   v_max, t_r, saturation, turn)
        assert_same_as_reference(res, ref)
        cases += 1
        on_cases += int(ref["on"].any())
        # where it starts does not change where it ends
        again = reciprocal_avoidance(J_o, s_o, w, ref_rows, veh_rows, act, d_veh, lam, brake,
                                     v_max, t_r, saturation, turn,
                                     start_keys=res.row_keys[rng.random(len(res.pairs)) < 0.3])
        np.testing.assert_array_equal(again.on, res.on)
        np.testing.assert_allclose(again.unsaturated_ned_m_s, res.unsaturated_ned_m_s, rtol=0,
                                   atol=1e-9)
        np.testing.assert_allclose(again.vel_ned_m_s, res.vel_ned_m_s, rtol=0, atol=1e-5)
    assert on_cases >= 4, on_cases


def test_reciprocal_solution_with_rows_that_cannot_all_be_met_is_the_reference() -> None:
    """A vehicle between two inactive ones, both inside d_safe, must move away from each
    along opposite directions: no velocity meets both rows; as the reference, the late rows
    are fused by least squares and the result says so. A separate pressed pair elsewhere
    is solved as usual."""
    pos = np.array([[0.0, 0.0, -5.0], [1.5, 0.0, -5.0], [-1.5, 0.0, -5.0],
                    [30.0, 0.0, -5.0], [31.0, 0.0, -5.0]])
    act = np.array([True, False, False, True, True])
    w = np.array([[0.0, 0.0, 0.0], [0, 0, 0], [0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]])
    no_obs = (np.zeros((5, 0, 3)), np.zeros((5, 0)))
    ref_rows, _ = neighbour_pairs(pos, act)
    res = reciprocal_avoidance(*no_obs, w, ref_rows, None, act, 2.0, 5.0, 2.0, 100.0, 1.0)
    ref = reference_reciprocal(*no_obs, w, ref_rows, None, act, 2.0, 5.0, 2.0, 100.0, 1.0)
    assert not res.feasible
    assert_same_as_reference(res, ref)
    np.testing.assert_allclose(res.vel_ned_m_s[0], 0.0, atol=1e-12)  # least squares: a draw


def test_an_inactive_vehicle_near_an_obstacle_does_not_hide_a_late_row() -> None:
    """An inactive vehicle inside an obstacle's shell gets J_o^+ sigma_dot_o from its
    obstacle row but flies nothing. That velocity must not count when judging the rows: the
    first formulation took it, found the pair opening and let the active neighbour close in
    faster than the law allows."""
    lam, d_veh, d_obs = 5.0, 2.0, 1.5
    pos = np.array([[0.0, 0.0, -5.0], [3.0, 0.0, -5.0]])  # 1 m outside d_safe_vehicle
    act = np.array([True, False])
    obs = (sphere(0, (2.4, -0.5, -5.0), 0.3),)  # 0.48 m from vehicle 1, 2.15 m from 0
    J_o, s_o = avoidance_task(pos, obs, np.zeros((2, 2), dtype=bool), d_obs, d_veh, lam)
    assert not np.any(J_o[0] != 0.0)
    phantom = pinv_task(J_o[1], s_o[1])
    assert phantom[0] > 3.0  # its row would push vehicle 1 north, away from vehicle 0
    w = np.array([[3.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # vehicle 0 flies at it
    ref_rows, _ = neighbour_pairs(pos, act)
    res = reciprocal_avoidance(J_o, s_o, w, ref_rows, None, act, d_veh, lam, 2.0, 100.0, 1.0)
    h = float(pair_rate(3.0, d_veh, lam, 2.0, 1.0))  # one vehicle active: a = braking
    rate = float(ref_rows.rate(res.vel_ned_m_s)[0])
    assert rate == pytest.approx(h, abs=1e-9) and res.on.all()
    np.testing.assert_allclose(res.vel_ned_m_s[1], 0.0)
    slip = reference_reciprocal(J_o, s_o, w, ref_rows, None, act, d_veh, lam, 2.0, 100.0, 1.0,
                                late_with_inactive_obstacle_velocity=True)
    assert float(ref_rows.rate(slip["vel"])[0]) < h - 1.0  # closing at 3 m/s, allowed ~0.9
    assert_same_as_reference(res, reference_reciprocal(J_o, s_o, w, ref_rows, None, act, d_veh,
                                                       lam, 2.0, 100.0, 1.0))


def test_a_packed_fleet_of_100_solves_only_the_vehicles_actually_tied() -> None:
    """100 vehicles 3 m apart on a ring (d_safe 2 m): every vehicle has rows to its
    neighbours, so the rows link the whole ring into one component, which the reference
    solves at once. Three places are pressed (2, 3 and 2 vehicles flying at each other);
    the solution works only on the rows among those vehicles, each group is the vehicles
    its binding rows tie, and the velocities and rows on are the reference's."""
    n, spacing = 100, 3.0
    pos = ring(n, spacing / (2.0 * math.sin(math.pi / n)))
    act = np.ones(n, dtype=bool)
    w = np.zeros((n, 3))
    clusters = [[10, 11], [50, 51, 52], [80, 81]]
    for c in clusters:
        mid = pos[c].mean(axis=0)
        w[c] = 1.5 * (mid - pos[c]) / np.linalg.norm(mid - pos[c] + 1e-12, axis=1)[:, None]
    w[51] = 0.0
    w[50], w[52] = 1.5 * (pos[51] - pos[50]) / 3.0, 1.5 * (pos[51] - pos[52]) / 3.0
    no_obs = (np.zeros((n, 0, 3)), np.zeros((n, 0)))
    ref_rows, _ = neighbour_pairs(pos, act, reach_m=pair_reach_m(10.0, 2.0, 5.0, 2.0, 1.0))
    # the rows considered link every vehicle
    assert np.unique(_components(n, ref_rows.first, ref_rows.second)).size == 1
    res = reciprocal_avoidance(*no_obs, w, ref_rows, None, act, 2.0, 5.0, 2.0, 4.0, 1.0,
                               sidestep_gain=0.0)
    ref = reference_reciprocal(*no_obs, w, ref_rows, None, act, 2.0, 5.0, 2.0, 4.0, 1.0,
                               sidestep_gain=0.0)
    assert_same_as_reference(res, ref)
    groups = sorted(sorted(g.tolist()) for g in res.groups())
    assert groups == sorted(clusters)
    on_rows = res.pairs.select(res.on)
    tied = _components(n, on_rows.first, on_rows.second)
    for g in res.groups():  # each group is one component of the rows that are on
        assert np.unique(tied[g]).size == 1
    assert int(res.worked.sum()) <= 2 * sum(len(c) for c in clusters)


def test_planner_with_and_without_the_last_ticks_rows_flies_the_same() -> None:
    """The planner starts each tick's solution from the rows that bound at the last one;
    the setpoints are those of a planner that starts from nothing (eight vehicles through
    one point, 25 Hz, kinematic)."""
    dt = 0.04
    pos = ring(8, 10.0)
    w = own_goals(ring(8, 10.0)[[4, 5, 6, 7, 0, 1, 2, 3]])
    warm, cold = NsbPlanner(), NsbPlanner()
    warm.reset(fleet(pos), w)
    cold.reset(fleet(pos), w)
    bound = 0
    for k in range(300):
        f = fleet(pos, k * dt)
        cold._binding_keys = np.zeros(0, dtype=np.int64)
        sp_cold = cold.plan(k * dt, f, w)
        sp_warm = warm.plan(k * dt, f, w)
        np.testing.assert_allclose(sp_warm.vel_ned_m_s, sp_cold.vel_ned_m_s, rtol=0, atol=1e-9)
        assert sp_warm.diagnostics == sp_cold.diagnostics
        bound += int(sp_warm.diagnostics["pair_rows"]) > 0
        pos = pos + sp_warm.vel_ned_m_s * dt
        for s in ("reference_ned_m", "_reference_vel", "_vehicle_wp"):
            setattr(cold, s, getattr(warm, s).copy())
    assert bound > 50


def test_starting_rows_that_depend_on_each_other_change_nothing() -> None:
    """With the references on their vehicles (as at reset) a pair's reference row and
    vehicle row are the same row; starting from both (they cannot be factored together)
    gives the answer of starting from nothing."""
    pos = np.array([[0.0, 0.0, -5.0], [1.5, 0.0, -5.0], [0.0, 1.6, -5.0], [9.0, 0.0, -5.0]])
    act = np.ones(4, dtype=bool)
    no_obs = (np.zeros((4, 0, 3)), np.zeros((4, 0)))
    w = np.array([[0.5, 0.2, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 0.0]])
    ref_rows, veh_rows = neighbour_pairs(pos, act, pos.copy(), 1.0)
    cold = reciprocal_avoidance(*no_obs, w, ref_rows, veh_rows, act, 2.5, 5.0, 2.0, 100.0, 1.0)
    assert cold.on.any()
    warm = reciprocal_avoidance(*no_obs, w, ref_rows, veh_rows, act, 2.5, 5.0, 2.0, 100.0, 1.0,
                                start_keys=cold.row_keys)  # every row, twins included
    np.testing.assert_allclose(warm.vel_ned_m_s, cold.vel_ned_m_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(warm.unsaturated_ned_m_s, cold.unsaturated_ned_m_s, rtol=0,
                               atol=1e-9)
    # each pair binds once: of two equal rows one is on, as the reference has it
    ref = reference_reciprocal(*no_obs, w, ref_rows, veh_rows, act, 2.5, 5.0, 2.0, 100.0, 1.0)
    assert int(warm.on.sum()) == int(cold.on.sum()) == int(ref["on"].sum())
    np.testing.assert_allclose(cold.vel_ned_m_s, ref["vel"], rtol=0, atol=1e-9)


def test_dependent_rows_are_solved_by_the_working_set_method(monkeypatch) -> None:
    """Vehicles hovering exactly on the border of a square grid (as the bundled simulator
    holds the benchmark's fleet at the start of its mission), each pair's reference and
    vehicle rows identical, all flying towards the middle: the rows along each side are
    collinear, and the rows that bind depend on each other. The working-set method takes
    a dependent row in by a partial step instead of handing the fleet to the
    least-distance fallback (~90 ms for the first tick at 100 vehicles), and reaches the
    velocity the least-distance reference gives: unique even where the multipliers are
    not."""
    k = 3
    cells = [((r - 1) * 4.0, (c - 1) * 4.0) for r in range(k) for c in range(k)
             if r in (0, k - 1) or c in (0, k - 1)]
    n = len(cells)
    pos = np.array([[north, east, -4.0] for north, east in cells])
    act = np.ones(n, dtype=bool)
    w = -0.5 * pos * [1.0, 1.0, 0.0]
    no_obs = (np.zeros((n, 0, 3)), np.zeros((n, 0)))
    ref_rows, veh_rows = neighbour_pairs(pos, act, pos.copy(), 1.0, reach_m=12.0)
    args = (*no_obs, w, ref_rows, veh_rows, act, 2.0, 1.0, 2.0, 4.0, 1.0, "scale", 0.0)

    def no_fallback(*_a, **_k):
        raise AssertionError("fell back to the whole-component least-distance solution")

    monkeypatch.setattr(nsb.reciprocal, "_tied_components", no_fallback)
    res = reciprocal_avoidance(*args)
    monkeypatch.undo()
    ref = reference_reciprocal(*args)
    assert res.feasible and ref["feasible"]
    assert res.on.any()
    np.testing.assert_allclose(res.unsaturated_ned_m_s, ref["unsaturated"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.vel_ned_m_s, ref["vel"], rtol=0, atol=1e-8)
    rates = res.pairs.rate(res.unsaturated_ned_m_s)
    assert np.all(rates >= res.floor_m_s - 1e-9)


def test_planner_kernels_release_the_gil() -> None:
    """The planner runs on its own thread and the tick waits for it at most its budget;
    a compiled kernel that held the interpreter lock would hold the tick past that budget
    (a 100-vehicle first tick waited 92 ms on a 20 ms budget)."""
    modules = [importlib.import_module(f"{nsb.__name__}.{m.name}")
               for m in pkgutil.iter_modules(nsb.__path__)]
    kernels = list({id(v): v for m in modules for v in vars(m).values()
                    if hasattr(v, "targetoptions")}.values())
    assert len(kernels) >= 10
    assert all(k.targetoptions.get("nogil") for k in kernels), [
        k.__name__ for k in kernels if not k.targetoptions.get("nogil")]


@pytest.mark.parametrize("seed", range(3))
def test_working_set_factor_is_the_gram_matrix_of_its_rows(seed: int) -> None:
    """The kernel keeps the factor of Q_WW from each row's first nonzero column through
    appends, removals and rebuilds; after a solve with many of them (60-80 vehicles, a
    random start), R^T R is Q_WW computed densely, the multipliers solve Q_WW lam = lack,
    and no row outside W is broken."""
    rng = np.random.default_rng(77 + seed)
    n = int(rng.integers(60, 81))
    pos, veh, act, _ = random_fleet(rng, n, True)
    act[:] = True
    ref_rows, veh_rows = neighbour_pairs(pos, act, veh, 1.0)
    pairs = nsb.NeighbourPairs.concat([ref_rows, veh_rows])
    proj = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    system = nsb.solver.PairSystem(pairs.first, pairs.second, pairs.unit, -pairs.unit, proj, n,
                                   nsb.RCOND)
    v0 = rng.uniform(-3.0, 3.0, (n, 3))
    h = nsb.pair_floor(pairs, act, 2.0, 5.0, 2.0, 1.0)
    lack0 = h - system.rate(v0)
    start = np.nonzero(rng.random(len(pairs)) < 0.2)[0]
    found = nsb.solver._binding_rows(system, lack0, start, 1e-9, 4 * len(pairs) + 8)
    assert found is not None
    work, lam, upper, _ = found
    assert len(work) > 20
    q = system.gram(work, work)
    np.testing.assert_allclose(upper.T @ upper, q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(q @ lam, lack0[work], rtol=0, atol=1e-8)
    assert np.all(lam > 0.0)
    dv = np.zeros((n, 3))
    np.add.at(dv, system.first[work], lam[:, None] * system.pg_first[work])
    np.add.at(dv, system.second[work], lam[:, None] * system.pg_second[work])
    assert np.all(system.rate(v0 + dv) >= h - 1e-8)


def test_a_goal_inside_d_safe_of_an_obstacle_is_reached_not_held_off() -> None:
    """The goal lies 1.5 m from a sphere's surface, d_safe is 3 m: each row comes on no
    farther out than the goal is (goal_aware_d_safe), so the vehicle gets there; with
    seed 002's rule the row holds it at d_safe, 1.5 m short."""
    sph = sphere(0, (10.0, 0.0, -5.0), 1.0)
    goal = np.array([[7.5, 0.0, -5.0]])  # 1.5 m from the surface
    for aware, reached in ((True, True), (False, False)):
        w = world(np.zeros((1, 3)), (sph,), goal=goal, v_max=3.0, d_obs=3.0)
        planner = NsbPlanner(NsbParams(goal_aware_d_safe=aware, integrate_reference=False))
        pos = np.array([[0.0, 0.0, -5.0]])
        planner.reset(fleet(pos), w)
        for k in range(600):
            pos = pos + planner.plan(k * 0.05, fleet(pos, k * 0.05), w).vel_ned_m_s * 0.05
        assert (float(np.linalg.norm(pos[0] - goal[0])) < 0.3) == reached, (aware, pos)
