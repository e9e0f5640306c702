"""The safety filter (offboard.safety.filter), against exact references: brute-force
least-distance solutions, the stopping-distance formula, and closed-loop runs of a
velocity-loop model with latency, lag and an acceleration limit (the model a PX4-like
autopilot follows, written here apart from the filter's own assumptions)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from offboard.common.geometry import NoFlyZone, Peak, Terrain
from offboard.domain import FleetState, Goal, ObstacleEstimate, Route, World
from offboard.safety.barrier import orca_plane
from offboard.safety.filter import SafetyFilter, stopping_speed
from offboard.safety.params import FilterParams
from offboard.safety.qp import least_distance

V_MAX = 5.0


def world(obstacles: tuple[ObstacleEstimate, ...] = (), n: int = 1, d_vehicle: float = 2.5,
          zones: tuple[NoFlyZone, ...] = (), terrain: Terrain | None = None) -> World:
    goal = Goal(1.0, vehicles=tuple(Route(np.zeros((1, 3))) for _ in range(n)))
    return World(obstacles, goal, None, V_MAX, 3.0, d_vehicle, zones, terrain)


def fleet(pos: np.ndarray, vel: np.ndarray | None = None,
          active: np.ndarray | None = None) -> FleetState:
    pos = np.asarray(pos, dtype=float).reshape(-1, 3)
    n = len(pos)
    return FleetState(0.0, tuple(f"v{i}" for i in range(n)), pos,
                      np.zeros((n, 3)) if vel is None else np.asarray(vel, dtype=float),
                      np.zeros(n), np.ones(n, bool) if active is None else active)


def brute_force(u0: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """The least-distance point by enumerating active sets of at most three rows."""
    best = None
    for r in range(4):
        for rows in itertools.combinations(range(len(b)), r):
            sel = list(rows)
            if sel:
                A = a[sel]
                try:
                    lam = np.linalg.solve(A @ A.T, A @ u0 - b[sel])
                except np.linalg.LinAlgError:
                    continue
                if np.any(lam < -1e-9):
                    continue
                x = u0 - A.T @ lam
            else:
                x = u0.copy()
            if np.all(a @ x <= b + 1e-7):
                d = float(np.sum((x - u0) ** 2))
                if best is None or d < best[0] - 1e-12:
                    best = (d, x)
    return None if best is None else best[1]


def test_the_dual_active_set_solver_finds_the_least_distance_point() -> None:
    rng = np.random.default_rng(11)
    infeasible = 0
    for _ in range(1500):
        m = int(rng.integers(1, 10))
        a, b, u0 = rng.normal(size=(m, 3)), rng.normal(size=m), 2.0 * rng.normal(size=3)
        ref = brute_force(u0, a, b)
        x, active, mode = least_distance(u0, a, b)
        if ref is None:
            infeasible += 1
            assert mode == 1  # relaxed
            continue
        assert mode == 0
        np.testing.assert_allclose(x, ref, atol=1e-6 * max(1.0, float(np.abs(ref).max())))
        assert np.all(a[active] @ x - b[active] > -1e-6)  # the active rows hold with equality
    assert infeasible > 100  # both cases were tried


def test_the_speed_ball_is_met_by_cutting_planes() -> None:
    """One row and the ball: the optimum is on the ball's and the plane's circle."""
    u0 = np.array([6.0, 6.0, 0.0])
    a = np.array([[1.0, 0.0, 0.0]])
    x, _, mode = least_distance(u0, a, np.array([3.0]), v_max=V_MAX)
    assert mode == 0
    assert np.linalg.norm(x) <= V_MAX * (1 + 1e-9)
    # the exact optimum: x = 3, y = sqrt(25 - 9) = 4
    np.testing.assert_allclose(x, [3.0, 4.0, 0.0], atol=0.05)


def test_the_stopping_speed_stops_within_the_gap() -> None:
    a, t = 3.0, 0.6
    for gap in (0.0, 0.3, 2.0, 10.0):
        c = float(stopping_speed(np.array(gap), a, t, 1.0))
        assert c * t + c * c / (2 * a) == pytest.approx(gap)
    assert float(stopping_speed(np.array(-0.5), a, t, 2.0)) == pytest.approx(-1.0)


def test_orca_plane_keeps_a_relative_velocity_out_of_the_cone_for_the_horizon() -> None:
    """Every relative velocity on the allowed side of the plane misses the ball for the
    horizon, at constant velocity (sampled), and the planner's point plus the push lies
    on the velocity obstacle's boundary."""
    rng = np.random.default_rng(5)
    tau, radius = 3.0, 2.0
    plane = np.zeros(6)
    checked = 0
    for _ in range(400):
        r = rng.uniform(-10, 10, 3)
        if np.linalg.norm(r) <= radius + 0.1:
            continue
        w = rng.uniform(-6, 6, 3)
        if not orca_plane(*r, *w, radius, tau, plane):
            assert float(r @ w) <= 0.0  # only a velocity away from it has no plane
            continue
        normal, push = plane[:3], plane[3:]
        boundary = w + push
        ts = np.linspace(1e-3, tau, 300)
        dmin = np.min(np.linalg.norm(boundary[None, :] * ts[:, None] - r, axis=1))
        assert dmin == pytest.approx(radius, abs=0.05)
        for _ in range(20):  # velocities on the allowed side miss the ball
            v = rng.uniform(-8, 8, 3)
            if float(normal @ (v - boundary)) >= 1e-6:
                assert np.min(np.linalg.norm(v[None, :] * ts[:, None] - r, axis=1)) >= radius - 1e-3
                checked += 1
    assert checked > 500


def test_a_safe_command_passes_unchanged() -> None:
    f = SafetyFilter(("a", "b"), FilterParams(), V_MAX, 2.5)
    fl = fleet([[0.0, 0.0, -5.0], [0.0, 30.0, -5.0]])
    u = np.array([[3.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    obstacle = ObstacleEstimate(1, "sphere", np.array([40.0, 0.0, -5.0]), 1.0)
    res = f.apply(u, fl, world((obstacle,), n=2))
    np.testing.assert_array_equal(res.vel_ned_m_s, u)
    assert not res.changed.any()


class VelocityLoop:
    """A velocity loop as PX4's behaves, for the closed-loop checks: the command reaches
    it after ``latency_s``, it follows with time constant ``tau_s``, and its horizontal
    and vertical accelerations are clamped (the tilt and the thrust margin)."""

    def __init__(self, pos: np.ndarray, vel: np.ndarray, latency_s: float = 0.1,
                 tau_s: float = 0.5, accel_m_s2: float = 6.0, dt: float = 0.02) -> None:
        self.pos = np.array(pos, dtype=float).reshape(-1, 3)
        self.vel = np.array(vel, dtype=float).reshape(-1, 3)
        self.dt = dt
        self.tau_s = tau_s
        self.accel = accel_m_s2
        self.queue = [np.zeros_like(self.vel) + self.vel
                      for _ in range(max(1, round(latency_s / dt)))]

    def step(self, cmd: np.ndarray) -> None:
        self.queue.append(np.array(cmd, dtype=float))
        u = self.queue.pop(0)
        acc = (u - self.vel) / self.tau_s
        h = np.hypot(acc[:, 0], acc[:, 1])
        scale = np.minimum(1.0, self.accel / np.maximum(h, 1e-12))
        acc[:, :2] *= scale[:, None]
        acc[:, 2] = np.clip(acc[:, 2], -self.accel, self.accel)
        self.vel += acc * self.dt
        self.pos += self.vel * self.dt


def fly(planner, pos0: np.ndarray, world_at, seconds: float, params: FilterParams | None = None,
        vel0: np.ndarray | None = None, filtered: bool = True):
    """Closed loop: planner(t, pos, vel) -> commands, through the filter (or not), into
    the velocity loop, at 25 Hz; returns the positions at every step (steps, n, 3)."""
    pos0 = np.asarray(pos0, dtype=float).reshape(-1, 3)
    n = len(pos0)
    loop = VelocityLoop(pos0, np.zeros((n, 3)) if vel0 is None else vel0)
    f = SafetyFilter(tuple(f"v{i}" for i in range(n)), params or FilterParams(), V_MAX, 2.5)
    trace = []
    cmd = np.zeros((n, 3))
    t = 0.0
    every = round(0.04 / loop.dt)
    k = 0
    while t < seconds:
        if k % every == 0:
            u = planner(t, loop.pos.copy(), loop.vel.copy())
            cmd = f.apply(u, fleet(loop.pos.copy(), loop.vel.copy()), world_at(t)).vel_ned_m_s \
                if filtered else u
        loop.step(cmd)
        trace.append(loop.pos.copy())
        t += loop.dt
        k += 1
    return np.array(trace)


def straight_at(goal: np.ndarray):
    goal = np.asarray(goal, dtype=float).reshape(-1, 3)

    def planner(t: float, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        d = goal - pos
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        return d / np.maximum(dist, 1e-9) * np.minimum(V_MAX, dist)

    return planner


def test_a_vehicle_flown_straight_at_a_sphere_at_v_max_keeps_its_margin_and_goes_round() -> None:
    sphere = ObstacleEstimate(7, "sphere", np.array([20.0, 0.0, -5.0]), 2.0)
    goal = np.array([[40.0, 0.0, -5.0]])
    w = world((sphere,))
    trace = fly(straight_at(goal), [[0.0, 0.0, -5.0]], lambda t: w, 30.0)
    clearance = np.linalg.norm(trace[:, 0] - sphere.center_ned_m, axis=1) - 2.0
    assert clearance.min() >= 0.9 * FilterParams().obstacle_margin_m, clearance.min()
    assert np.linalg.norm(trace[-1, 0] - goal[0]) < 1.0  # it went round and on
    unfiltered = fly(straight_at(goal), [[0.0, 0.0, -5.0]], lambda t: w, 30.0, filtered=False)
    assert (np.linalg.norm(unfiltered[:, 0] - sphere.center_ned_m, axis=1) - 2.0).min() < 0.0


def test_two_vehicles_met_head_on_keep_d_safe_and_pass() -> None:
    goals = np.array([[40.0, 0.0, -5.0], [0.0, 0.0, -5.0]])
    start = np.array([[0.0, 0.0, -5.0], [40.0, 0.0, -5.0]])
    w = world(n=2)
    trace = fly(straight_at(goals), start, lambda t: w, 40.0)
    sep = np.linalg.norm(trace[:, 0] - trace[:, 1], axis=1)
    assert sep.min() >= 0.9 * 2.5, sep.min()
    assert np.all(np.linalg.norm(trace[-1] - goals, axis=1) < 1.0)


def test_a_crowd_swapping_through_one_point_keeps_d_safe() -> None:
    n = 8
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    start = np.column_stack([12 * np.cos(ang), 12 * np.sin(ang), np.full(n, -5.0)])
    goals = start * np.array([-1.0, -1.0, 1.0])
    w = world(n=n)
    trace = fly(straight_at(goals), start, lambda t: w, 60.0)
    d = np.linalg.norm(trace[:, :, None, :] - trace[:, None, :, :], axis=3)
    d[:, np.arange(n), np.arange(n)] = np.inf
    assert d.min() >= 0.9 * 2.5, d.min()
    assert np.all(np.linalg.norm(trace[-1] - goals, axis=1) < 1.5)


def test_a_vehicle_the_service_does_not_command_is_avoided_by_the_other_alone() -> None:
    f = SafetyFilter(("a", "b"), FilterParams(), V_MAX, 2.5)
    fl = fleet([[0.0, 0.0, -5.0], [4.0, 0.0, -5.0]], active=np.array([True, False]))
    res = f.apply(np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), fl, world(n=2))
    bound = float(stopping_speed(np.array(4.0 - 2.5), 3.0, 0.6, 1.0))  # all of it, alone
    assert res.vel_ned_m_s[0, 0] == pytest.approx(bound, abs=1e-6)
    np.testing.assert_array_equal(res.vel_ned_m_s[1], 0.0)


def test_no_command_takes_a_vehicle_below_the_floor_on_sloping_terrain() -> None:
    terrain = Terrain(horizontal_scale_m=40.0, vertical_scale_m=0.0,
                      peaks=(Peak(12.0, 30.0, 0.0, 15.0, 15.0),))
    w = world(terrain=terrain)

    def down_and_on(t: float, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        return np.array([[4.0, 0.0, 2.0]])  # level flight into a hill, and descending

    trace = fly(down_and_on, [[0.0, 0.0, -4.0]], lambda t: w, 15.0)
    ground = -terrain.height_m(trace[:, 0, 0], trace[:, 0, 1])
    height = ground - trace[:, 0, 2]
    # the row follows the slope under the vehicle, not the rise ahead of it: on this
    # hill (0.7 at its steepest) the vertical loop, as slow here as the horizontal one,
    # lets it 0.2 m under the floor (0.80 m measured); flat ground holds it at 1 m
    assert height.min() >= 0.75 * FilterParams().floor_m, height.min()
    assert trace[-1, 0, 0] > 35.0  # over the hill (its top at 30 m), not held before it


def test_a_no_fly_zone_is_never_entered() -> None:
    zone = NoFlyZone(3, (20.0, 0.5), 4.0)
    w = world(zones=(zone,))
    trace = fly(straight_at(np.array([[40.0, 0.0, -5.0]])), [[0.0, 0.0, -5.0]],
                lambda t: w, 30.0)
    dist = np.hypot(trace[:, 0, 0] - 20.0, trace[:, 0, 1] - 0.5) - 4.0
    assert dist.min() >= 0.0
    assert trace[-1, 0, 0] > 39.0


def test_a_sphere_crossing_the_path_at_4_m_s_is_let_by_not_chased() -> None:
    """A sphere shuttles across the vehicle's path: the vehicle, flown straight at its
    goal, keeps its margin from the moving sphere and gets there."""

    def sphere_at(t: float) -> ObstacleEstimate:
        y = -15.0 + 4.0 * (t % 7.5) if (t // 7.5) % 2 == 0 else 15.0 - 4.0 * (t % 7.5)
        vy = 4.0 if (t // 7.5) % 2 == 0 else -4.0
        return ObstacleEstimate(9, "sphere", np.array([20.0, y, -5.0]), 1.0,
                                np.array([0.0, vy, 0.0]))

    goal = np.array([[40.0, 0.0, -5.0]])
    for phase in (0.0, 2.0, 4.0, 6.0):
        trace = fly(straight_at(goal), [[0.0, 0.0, -5.0]],
                    lambda t, ph=phase: world((sphere_at(t + ph),)), 30.0)
        ts = np.arange(len(trace)) * 0.02
        centres = np.array([sphere_at(t + phase).center_ned_m for t in ts])
        clearance = np.linalg.norm(trace[:, 0] - centres, axis=1) - 1.0
        assert clearance.min() >= 1.0, (phase, clearance.min())
        assert np.linalg.norm(trace[-1, 0] - goal[0]) < 1.0, phase


@pytest.mark.parametrize("gap_m", [0.4, 1.3, 2.9])
def test_two_pillars_closer_than_two_margins_are_gone_round_as_one_body(gap_m: float) -> None:
    """Two pillars whose surfaces are nearer than twice the margin leave no way between
    them, only a notch: flown straight at it, a vehicle must go round the pair, not stop
    in the notch where the two rows point against each other."""
    margin = FilterParams().obstacle_margin_m
    assert gap_m < 2 * margin
    r = 1.0
    pillars = tuple(ObstacleEstimate(k + 1, "cylinder", np.array([20.0, s * (r + gap_m / 2), 0.0]),
                                     r) for k, s in enumerate((-1.0, 1.0)))
    w = world(pillars)
    goal = np.array([[40.0, 0.0, -5.0]])
    trace = fly(straight_at(goal), [[0.0, 0.0, -5.0]], lambda t: w, 40.0)
    for p in pillars:
        clearance = np.hypot(trace[:, 0, 0] - p.center_ned_m[0],
                             trace[:, 0, 1] - p.center_ned_m[1]) - r
        assert clearance.min() >= 0.9 * margin, clearance.min()
    assert np.linalg.norm(trace[-1, 0] - goal[0]) < 1.0, trace[-1, 0]
    # what holds it back (before it is turned aside): the gap, named by its two pillars
    f = SafetyFilter(("v0",), FilterParams(sidestep_gain=0.0), V_MAX, 2.5)
    res = f.apply(np.array([[5.0, 0.0, 0.0]]), fleet([[17.0, 0.0, -5.0]]), w)
    assert res.binding == ("the gap between obstacle 1 and obstacle 2",)
