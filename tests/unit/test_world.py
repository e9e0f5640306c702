"""World geometry, sensing and collisions against hand-computed references."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sitl_sim.core import Simulation
from sitl_sim.scenario import default_scenario
from sitl_sim.world import (
    Obstacle,
    Peak,
    SensorConfig,
    Terrain,
    Wind,
    WindState,
    detect,
    find_collisions,
    ground_down_m,
    obstacle_clearance_m,
)

SPHERE = Obstacle(7, "sphere", (5.0, 0.0, -2.0), 1.0)
NOISELESS = SensorConfig(noise_std_m=0.0, range_m=10.0, fov_deg=180.0, report_ids=True)


def test_sensor_reports_nearest_surface_point_in_body_frd() -> None:
    pos = np.array([[0.0, 0.0, -2.0]])
    rng = np.random.default_rng(0)
    (d,) = detect(pos, np.zeros((1, 3)), (SPHERE,), 0.0, NOISELESS, rng)
    assert d.obstacle_id == 7
    np.testing.assert_allclose(d.rel_frd_m, (4.0, 0.0, 0.0), atol=1e-12)
    # yawed 90 deg right (facing east): the obstacle to the north is on the left (-y)
    # and outside a 180 deg front field of view only if behind; here it is at 90 deg -> edge
    (d,) = detect(pos, np.array([[0.0, 0.0, math.radians(60)]]), (SPHERE,), 0.0, NOISELESS, rng)
    np.testing.assert_allclose(d.rel_frd_m, (4 * math.cos(math.radians(60)),
                                             -4 * math.sin(math.radians(60)), 0.0), atol=1e-12)


def test_sensor_ignores_obstacles_behind_or_out_of_range_and_hides_ids() -> None:
    rng = np.random.default_rng(0)
    behind = np.array([[0.0, 0.0, -2.0]])
    facing_south = np.array([[0.0, 0.0, math.pi]])
    assert detect(behind, facing_south, (SPHERE,), 0.0, NOISELESS, rng) == []
    far = np.array([[-10.0, 0.0, -2.0]])
    assert detect(far, np.zeros((1, 3)), (SPHERE,), 0.0, NOISELESS, rng) == []
    cfg = SensorConfig(noise_std_m=0.1)
    dets = [detect(behind, np.zeros((1, 3)), (SPHERE,), 0.0, cfg, rng)[0] for _ in range(400)]
    assert {d.obstacle_id for d in dets} == {65535}
    xs = np.array([d.rel_frd_m for d in dets])
    np.testing.assert_allclose(xs.mean(axis=0), (4.0, 0.0, 0.0), atol=0.03)
    np.testing.assert_allclose(xs.std(axis=0), 0.1, rtol=0.15)


def test_cylinder_clearance_is_horizontal_below_the_top_and_slant_above() -> None:
    cyl = Obstacle(1, "cylinder", (0.0, 0.0, 0.0), 2.0, height_m=10.0)
    pos = np.array([[5.0, 0.0, -3.0], [0.0, 0.0, -14.0], [6.0, 0.0, -13.0]])
    clear = obstacle_clearance_m(pos, (cyl,), 0.0)[:, 0]
    np.testing.assert_allclose(clear, [3.0, 4.0, 5.0], atol=1e-12)


def _surface_samples(ob: Obstacle, k: int = 400) -> np.ndarray:
    """Points densely covering an obstacle's surface (the cylinder: side and top)."""
    c = np.asarray(ob.center_ned_m)
    if ob.kind == "sphere":
        th, ph = np.meshgrid(np.linspace(0, np.pi, k), np.linspace(0, 2 * np.pi, 2 * k))
        return c + ob.radius_m * np.stack(
            [np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    ph = np.linspace(0, 2 * np.pi, 2 * k)
    ring = np.stack([np.cos(ph), np.sin(ph)], -1) * ob.radius_m + c[:2]
    side = [np.column_stack([ring, np.full(len(ring), -z)])
            for z in np.linspace(0.0, ob.height_m, k)]
    rr = np.linspace(0.0, ob.radius_m, k // 4)
    top = [np.column_stack([np.cos(ph) * r + c[0], np.sin(ph) * r + c[1],
                            np.full(len(ph), -ob.height_m)]) for r in rr]
    return np.concatenate(side + top)


def test_nearest_points_match_a_dense_sampling_of_each_surface() -> None:
    """Clearance and the vector to the nearest surface point, against brute force."""
    from offboard.common.geometry import nearest_points, obstacle_centres

    obstacles = (Obstacle(1, "sphere", (3.0, -2.0, -4.0), 1.5),
                 Obstacle(2, "cylinder", (-2.0, 4.0, 0.0), 1.2, height_m=6.0))
    rng = np.random.default_rng(3)
    pos = rng.uniform([-6, -6, -10], [6, 6, 0], size=(40, 3))
    pos = np.vstack([pos, [[3.0, -2.0, -4.5], [-2.0, 4.0, -7.0], [-2.5, 4.2, -3.0]]])
    rel, clear = nearest_points(pos, obstacles, obstacle_centres(obstacles, 0.0))
    for j, ob in enumerate(obstacles):
        surf = _surface_samples(ob)
        for i, p in enumerate(pos):
            dist = np.linalg.norm(surf - p, axis=1)
            k = int(np.argmin(dist))
            inside = clear[i, j] < 0.0
            assert abs(abs(clear[i, j]) - dist[k]) < 0.03, (ob.kind, p)
            if not inside:
                np.testing.assert_allclose(p + rel[i, j], surf[k], atol=0.06)
            assert np.linalg.norm(rel[i, j]) == pytest.approx(abs(clear[i, j]), abs=1e-9)


def test_capsule_points_are_the_nearest_of_the_bodies_along_the_segment() -> None:
    """A capsule is the body swept along a segment: its clearance and nearest point are
    those of the nearest of many copies of the body placed along it."""
    from offboard.common.geometry import capsule_points, nearest_points

    a = np.array([[0.0, 0.0, -4.0], [-3.0, 2.0, 0.0]])
    b = np.array([[4.0, 3.0, -6.0], [3.0, -1.0, 0.0]])
    radius = np.array([1.0, 0.8])
    column = np.array([False, True])
    height = np.array([np.inf, 5.0])
    rng = np.random.default_rng(5)
    pos = rng.uniform([-6, -6, -9], [7, 7, 0], size=(60, 3))
    pos = np.vstack([pos, [[2.0, 1.5, -5.0], [0.0, 0.5, -7.0], [0.0, 0.5, -3.0]]])
    rel, clear = capsule_points(pos, a, b, radius, column, height)
    t = np.linspace(0.0, 1.0, 2001)
    for j in range(2):
        copies = [Obstacle(j, "cylinder" if column[j] else "sphere", tuple(c), radius[j],
                           height_m=height[j]) for c in a[j] + t[:, None] * (b[j] - a[j])]
        centres = np.array([c.center_ned_m for c in copies])
        r_all, c_all = nearest_points(pos, copies, centres)
        k = np.argmin(c_all, axis=1)
        np.testing.assert_allclose(clear[:, j], c_all[np.arange(len(pos)), k], atol=2e-3)
        np.testing.assert_allclose(rel[:, j], r_all[np.arange(len(pos)), k], atol=2e-2)


def test_moving_obstacles_follow_velocity_and_looped_paths() -> None:
    mover = Obstacle(1, "sphere", (0.0, 0.0, -5.0), 1.0, velocity_ned_m_s=(1.0, 2.0, 0.0))
    np.testing.assert_allclose(mover.centre_at(3.0), (3.0, 6.0, -5.0))
    loop = Obstacle(2, "sphere", (0.0, 0.0, 0.0), 1.0, path_ned_m=((10.0, 0.0, 0.0),),
                    path_speed_m_s=2.0)
    np.testing.assert_allclose(loop.centre_at(2.5), (5.0, 0.0, 0.0))  # out leg
    np.testing.assert_allclose(loop.centre_at(7.5), (5.0, 0.0, 0.0))  # back leg
    np.testing.assert_allclose(loop.centre_at(10.0), (0.0, 0.0, 0.0))  # looped


def test_terrain_is_seed001_formula() -> None:
    t = Terrain(a=0.5, b=0.6, e=0.4, f=0.3, g=0.8, horizontal_scale_m=10.0, vertical_scale_m=2.0,
                peaks=(Peak(20.0, 30.0, 10.0, 5.0, 8.0),))
    n, e = 27.0, 13.0
    x, y = n / 10.0, e / 10.0
    ref = 2.0 * abs(math.sin(y + 0.5) + 0.6 * math.sin(x) + 0.4 * math.cos(y)
                    + 0.3 * math.sin(0.8 * math.hypot(x, y)))
    ref += 20.0 * math.exp(-((n - 30.0) / 5.0) ** 2 - ((e - 10.0) / 8.0) ** 2)
    assert float(t.height_m(np.array(n), np.array(e))) == pytest.approx(ref, rel=1e-12)
    assert float(ground_down_m(t, np.array(n), np.array(e))) == pytest.approx(-ref, rel=1e-12)


def test_collisions_between_vehicles_and_with_obstacles_are_detected() -> None:
    pos = np.array([[0.0, 0.0, -5.0], [0.0, 0.5, -5.0], [4.2, 0.0, -2.0]])
    c = find_collisions(0.0, pos, np.zeros((3, 3)), np.zeros(3, dtype=bool), np.zeros(3),
                        (SPHERE,), vehicle_radius_m=0.3)
    assert c == {("vehicle", 0, 1), ("obstacle", 2, 7)}


def test_simulation_reports_collision_onsets_once() -> None:
    sc = default_scenario(1)
    sc = replace(sc, obstacles=(Obstacle(3, "sphere", (-3.0, 0.0, -0.5), 1.0,
                                         velocity_ned_m_s=(1.0, 0.0, 0.0)),))
    sim = Simulation(sc)
    sim.step(int(6.0 / sim.dt_s))  # the sphere sweeps through the parked vehicle
    kinds = [(e.kind, e.vehicle, e.other) for e in sim.collisions]
    assert kinds == [("obstacle", 0, 3)]
    assert 1.5 < sim.collisions[0].t_s < 2.0  # surface reaches 0.3 m from the centre at 1.7 s


def test_wind_gusts_are_seeded_and_have_the_configured_spread() -> None:
    a = WindState.create(Wind(mean_ned_m_s=(2.0, 0.0, 0.0), gust_std_m_s=1.0, seed=5))
    b = WindState.create(Wind(mean_ned_m_s=(2.0, 0.0, 0.0), gust_std_m_s=1.0, seed=5))
    xs = np.array([a.advance(0.01) for _ in range(40000)])
    ys = np.array([b.advance(0.01) for _ in range(40000)])
    np.testing.assert_array_equal(xs, ys)
    assert xs[:, 0].mean() == pytest.approx(2.0, abs=0.25)
    assert xs[:, 1].std() == pytest.approx(1.0, rel=0.25)
    # the simulator draws a run of steps at once: the same numbers as step by step
    c = WindState.create(Wind(mean_ned_m_s=(2.0, 0.0, 0.0), gust_std_m_s=1.0, seed=5))
    runs = np.zeros((40000, 3))
    for k in range(0, 40000, 5):
        c.fill(0.01, runs[k:k + 5])
    np.testing.assert_array_equal(runs, xs)


def test_position_hold_rejects_steady_wind_with_the_drag_balancing_tilt() -> None:
    sc = replace(default_scenario(1), wind=Wind(mean_ned_m_s=(3.0, 0.0, 0.0)))
    sim = Simulation(sc)
    ap = sim.autopilots[0]
    ap.arm(True)
    ap.takeoff(math.nan, sim.origin.alt_m)
    sim.step(int(15 / sim.dt_s))
    assert abs(sim.x[0, 0]) < 0.1  # position hold rejects a steady 3 m/s wind
    # leaning into it: nose up (wind blows north), by atan(K v / (m g)) of seed 001's drag
    af = sc.airframe
    expected = math.atan(af.drag_lin_N_s_m[0] * 3.0 / (af.mass_kg * 9.81))
    assert sim.x[0, 7] == pytest.approx(expected, rel=0.05)
