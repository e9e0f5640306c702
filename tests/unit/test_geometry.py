"""The one signed surface distance of offboard.common.geometry, against a closed-form
reference written here, and its former implementations (copied below from the code
before they were made to call it) against it: the same numbers, to round-off."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest
from numpy.typing import NDArray

from offboard.common.geometry import (
    NoFlyZone,
    Obstacle,
    capsule_points,
    nearest_points,
    no_fly_clearance_m,
    obstacle_clearance_m,
    point_clearance_m,
    signed_distance,
    signed_distance_rows,
    surface_distance,
)
from offboard.domain import ObstacleEstimate

Array = NDArray[np.float64]
UP = np.array([0.0, 0.0, -1.0])
NORTH = np.array([1.0, 0.0, 0.0])
TOL = 1e-12

BODIES = (
    ObstacleEstimate(1, "sphere", np.array([3.0, -2.0, -4.0]), 1.5),
    ObstacleEstimate(2, "cylinder", np.array([-2.0, 4.0, 0.0]), 1.2, height_m=6.0),
    ObstacleEstimate(3, "cylinder", np.array([1.0, 1.0, -3.0]), 2.0),  # infinite; down ignored
    ObstacleEstimate(4, "cylinder", np.array([0.5, -3.0, 7.0]), 0.8, height_m=2.5),
)


def reference(p: Array, body: ObstacleEstimate) -> tuple[Array, Array, Array]:
    """(D (N,), grad (N, 3), the nearest surface point (N, 3)), from the nearest point:
    for a sphere the point at r along the ray from the centre; for a cylinder the point
    of its side at the point's height (level with the side or below it), the point of
    the top disc beneath it, or the rim point nearest to it. Inside (a cylinder: below
    its top) D is minus the depth and the gradient points out."""
    c = np.asarray(body.center_ned_m, dtype=float)
    r = body.radius_m
    if body.kind == "sphere":
        v = p - c
        n = np.linalg.norm(v, axis=1)
        u = np.where(n[:, None] > 1e-12, v / np.maximum(n, 1e-300)[:, None], UP)
        q = c + r * u
        return n - r, u, q
    top = -body.height_m
    h = p[:, :2] - c[:2]
    rho = np.linalg.norm(h, axis=1)
    u_h = np.where(rho[:, None] > 1e-12, h / np.maximum(rho, 1e-300)[:, None], NORTH[:2])
    above = p[:, 2] < top
    side = np.column_stack([c[:2] + r * u_h, p[:, 2]])  # on the side, level with p
    # the top's nearest point: p's own position over the disc, the rim beyond it
    cap = np.column_stack([c[:2] + np.minimum(rho, r)[:, None] * u_h,
                           np.full(len(p), top if math.isfinite(top) else 0.0)])
    q = np.where(above[:, None], cap, side)
    gap = np.linalg.norm(p - q, axis=1)
    inside = ~above & (rho < r)
    d = np.where(inside, -gap, gap)
    level = np.column_stack([u_h, np.zeros(len(p))])
    over_disc = above & (rho <= r)
    toward = (p - q) / np.maximum(gap, 1e-300)[:, None]
    grad = np.where(~above[:, None], level, np.where(over_disc[:, None], UP, toward))
    return d, grad, q


def samples(body: ObstacleEstimate, rng: np.random.Generator, k: int = 400) -> Array:
    """Points round a body: a box about it, and inside it, above its top (over the disc,
    over the rim), on its axis (and a sphere's centre)."""
    c = np.asarray(body.center_ned_m, dtype=float)
    r = body.radius_m
    box = c + rng.uniform(-3.0 * r - 2.0, 3.0 * r + 2.0, size=(k, 3))
    if body.kind == "sphere":
        inner = c + rng.uniform(-0.5, 0.5, size=(k // 4, 3)) * r
        return np.vstack([box, inner, c[None]])
    top = -body.height_m if math.isfinite(body.height_m) else -10.0
    box[:, 2] = rng.uniform(top - 3.0 * r, 2.0, size=k)
    ang = rng.uniform(0.0, 2.0 * np.pi, size=k // 4)
    ring = np.column_stack([np.cos(ang), np.sin(ang)])
    inside = np.column_stack([c[:2] + ring * rng.uniform(0.0, 0.99 * r, (k // 4, 1)),
                              rng.uniform(top + 0.1, 0.0, k // 4)])
    disc = np.column_stack([c[:2] + ring * rng.uniform(0.0, r, (k // 4, 1)),
                            top - rng.uniform(0.01, 3.0, k // 4)])
    rim = np.column_stack([c[:2] + ring * rng.uniform(1.01 * r, 3.0 * r, (k // 4, 1)),
                           top - rng.uniform(0.01, 3.0, k // 4)])
    axis = np.column_stack([np.tile(c[:2], (6, 1)), [top + 1.0, top - 1.0, 0.0, 1.0, top,
                                                        top - 1e-3]])
    return np.vstack([box, inside, disc, rim, axis])


@pytest.mark.parametrize("body", BODIES, ids=lambda b: f"{b.kind}{b.obstacle_id}")
def test_signed_distance_and_gradient_match_the_nearest_point_reference(
        body: ObstacleEstimate) -> None:
    p = samples(body, np.random.default_rng(body.obstacle_id))
    d_ref, g_ref, q_ref = reference(p, body)
    d, g = surface_distance(p, body)
    np.testing.assert_allclose(d, d_ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=TOL)
    # the nearest surface point, p - D grad, is the reference's (inside: the side's)
    rel, clear = nearest_points(p, (body,), np.asarray(body.center_ned_m)[None])
    np.testing.assert_allclose(p + rel[:, 0], q_ref, rtol=0, atol=1e-11)
    np.testing.assert_allclose(clear[:, 0], d_ref, rtol=0, atol=TOL)


def test_the_gradient_is_the_distances_derivative_away_from_edges_and_axes() -> None:
    rng = np.random.default_rng(11)
    h = 1e-6
    for body in BODIES:
        p = samples(body, rng, 200)
        d, g = surface_distance(p, body)
        c = np.asarray(body.center_ned_m)
        rho = np.hypot(p[:, 0] - c[0], p[:, 1] - c[1])
        far_off = (rho > 1e-3) if body.kind == "cylinder" else (np.linalg.norm(p - c, axis=1) > 1e-3)
        if body.kind == "cylinder" and math.isfinite(body.height_m):
            far_off &= (np.abs(p[:, 2] + body.height_m) > 1e-3) & (np.abs(rho - body.radius_m) > 1e-3)
        fd = np.stack([(surface_distance(p + h * e, body)[0]
                        - surface_distance(p - h * e, body)[0]) / (2 * h) for e in np.eye(3)], 1)
        np.testing.assert_allclose(g[far_off], fd[far_off], atol=1e-6)


def test_singular_points_get_the_fixed_gradient() -> None:
    sphere, column = BODIES[0], BODIES[1]
    d, g = surface_distance(np.asarray(sphere.center_ned_m)[None], sphere)
    assert d[0] == -sphere.radius_m and g[0].tolist() == UP.tolist()
    c = np.asarray(column.center_ned_m)
    on_axis = np.array([[c[0], c[1], -2.0], [c[0], c[1], -7.0]])  # below, above the top
    d, g = surface_distance(on_axis, column)
    assert d.tolist() == [-column.radius_m, 1.0]
    assert g.tolist() == [NORTH.tolist(), UP.tolist()]


def test_an_unknown_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown obstacle kind 'cube'"):
        surface_distance(np.zeros((1, 3)), ObstacleEstimate(1, "cube", np.zeros(3), 1.0))


def test_arrays_that_do_not_match_are_refused_before_the_compiled_loop() -> None:
    rows = np.array([[1.0, 1.0, -np.inf], [0.0, 1.0, -5.0]])
    with pytest.raises(ValueError, match="do not match"):
        signed_distance_rows(np.zeros((4, 3)), np.zeros((3, 3)), rows)  # 3 centres, 2 rows
    with pytest.raises(ValueError, match="do not match"):
        signed_distance_rows(np.zeros((4, 3)), np.zeros((3, 2, 3)), rows)  # 3 sets, 4 points


def test_signed_distance_of_many_bodies_is_each_bodys_column() -> None:
    p = np.random.default_rng(2).uniform(-8.0, 8.0, size=(50, 3))
    centres = np.array([b.center_ned_m for b in BODIES])
    d, g = signed_distance(p, BODIES, centres)
    assert d.shape == (50, 4) and g.shape == (50, 4, 3)
    for j, body in enumerate(BODIES):
        dj, gj = surface_distance(p, body)
        np.testing.assert_array_equal(d[:, j], dj)
        np.testing.assert_array_equal(g[:, j], gj)
    # a centre per point and body: each point's own
    per_point = np.broadcast_to(centres, (50, 4, 3)) + p[:, None, :] * 0.1
    rows = np.array([[1.0, 1.5, -np.inf], [0.0, 1.2, -6.0], [0.0, 2.0, -np.inf],
                     [0.0, 0.8, -2.5]])
    d2, _ = signed_distance_rows(p, per_point, rows)
    for i in (0, 17, 49):
        np.testing.assert_array_equal(d2[i], signed_distance(p[i:i + 1], BODIES, per_point[i])[0][0])


# --- the former implementations, as they were (main, 294ae53), copied -------------------


def old_nearest_kernel(pos: Array, centres: Array, shape: Array, rel: Array,
                       clear: Array) -> None:
    """offboard/common/geometry_kernels.py: nearest_kernel (run uncompiled)."""
    for i in range(pos.shape[0]):
        for j in range(centres.shape[0]):
            r = shape[j, 1]
            if shape[j, 0] > 0.5:  # sphere
                d0 = centres[j, 0] - pos[i, 0]
                d1 = centres[j, 1] - pos[i, 1]
                d2 = centres[j, 2] - pos[i, 2]
                dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                k = r / max(dist, 1e-9)
                rel[i, j, 0] = d0 - k * d0
                rel[i, j, 1] = d1 - k * d1
                rel[i, j, 2] = d2 - k * d2
                clear[i, j] = dist - r
                continue
            d0 = centres[j, 0] - pos[i, 0]
            d1 = centres[j, 1] - pos[i, 1]
            dist_h = math.sqrt(d0 * d0 + d1 * d1)
            k = r / max(dist_h, 1e-9)
            top_d = shape[j, 2]
            above = pos[i, 2] < top_d
            dz = top_d - pos[i, 2] if above else 0.0
            inside_h = dist_h < r
            if inside_h and above:
                rel[i, j, 0] = 0.0
                rel[i, j, 1] = 0.0
            else:
                rel[i, j, 0] = d0 - k * d0
                rel[i, j, 1] = d1 - k * d1
            rel[i, j, 2] = dz
            clear_h = dist_h - r
            if not above:
                clear[i, j] = clear_h
            elif inside_h:
                clear[i, j] = dz
            else:
                clear[i, j] = math.hypot(max(clear_h, 0.0), dz)


def old_nearest_points(pos: Array, obstacles: Sequence[ObstacleEstimate], centres: Array
                       ) -> tuple[Array, Array]:
    m = len(obstacles)
    rel = np.zeros((pos.shape[0], m, 3))
    clear = np.zeros((pos.shape[0], m))
    shape = np.array([[1.0 if o.kind == "sphere" else 0.0, o.radius_m, -o.height_m]
                      for o in obstacles])
    old_nearest_kernel(pos, centres, shape, rel, clear)
    return rel, clear


def old_point_clearance_m(point: Sequence[float], shape: ObstacleEstimate,
                          centre: Sequence[float]) -> float:
    p = [float(x) for x in point]
    c = [float(x) for x in centre]
    r = float(shape.radius_m)
    if shape.kind == "sphere":
        return float(np.sqrt(sum((p[k] - c[k]) ** 2 for k in range(3)))) - r
    horizontal = float(np.hypot(p[0] - c[0], p[1] - c[1])) - r
    top = -float(shape.height_m)
    if p[2] >= top:
        return horizontal
    return float(np.hypot(max(horizontal, 0.0), top - p[2]))


def old_capsule_points(pos: Array, ends_a: Array, ends_b: Array, radius_m: Array,
                       column: NDArray[np.bool_], height_m: Array) -> tuple[Array, Array]:
    p = np.asarray(pos, dtype=float)[:, None, :]
    a = np.asarray(ends_a, dtype=float)[None]
    d = np.asarray(ends_b, dtype=float)[None] - a
    col = np.asarray(column, dtype=bool)[None]
    d = np.where(col[..., None], d * np.array([1.0, 1.0, 0.0]), d)
    w = p - a
    w_dot = np.where(col, w[..., 0] * d[..., 0] + w[..., 1] * d[..., 1],
                     np.einsum("nbk,nbk->nb", w, np.broadcast_to(d, w.shape)))
    t = np.clip(w_dot / np.maximum(np.einsum("nbk,nbk->nb", d, d), 1e-18), 0.0, 1.0)
    s = a + t[..., None] * d
    r = np.asarray(radius_m, dtype=float)[None]
    diff = s - p
    dist = np.linalg.norm(diff, axis=2)
    k = r / np.maximum(dist, 1e-9)
    rel_s = diff - k[..., None] * diff
    clear_s = dist - r
    dist_h = np.hypot(diff[..., 0], diff[..., 1])
    k_h = r / np.maximum(dist_h, 1e-9)
    top_d = -np.asarray(height_m, dtype=float)[None]
    above = p[..., 2] < top_d
    dz = np.where(above, top_d - p[..., 2], 0.0)
    inside_h = dist_h < r
    flat = inside_h & above
    rel_c = np.stack([np.where(flat, 0.0, diff[..., 0] - k_h * diff[..., 0]),
                      np.where(flat, 0.0, diff[..., 1] - k_h * diff[..., 1]), dz], axis=2)
    clear_h = dist_h - r
    clear_c = np.where(~above, clear_h,
                       np.where(inside_h, dz, np.hypot(np.maximum(clear_h, 0.0), dz)))
    rel = np.where(col[..., None], rel_c, rel_s)
    clear = np.where(col, clear_c, clear_s)
    return rel, clear


def old_nsb_surface_distance(pos_ned_m: Array, obstacle: ObstacleEstimate
                             ) -> tuple[Array, Array]:
    """offboard/planning/nsb.py: surface_distance."""
    p = np.asarray(pos_ned_m, dtype=float)
    c = np.asarray(obstacle.center_ned_m, dtype=float)
    r = float(obstacle.radius_m)
    if obstacle.kind == "sphere":
        d = p - c
        dist = np.sqrt(np.einsum("ni,ni->n", d, d))
        safe = dist > 1e-12
        grad = np.where(safe[:, None], d / np.where(safe, dist, 1.0)[:, None], UP)
        return dist - r, grad
    dh = p[:, :2] - c[:2]
    dist_h = np.hypot(dh[:, 0], dh[:, 1])
    safe = dist_h > 1e-12
    uh = np.where(safe[:, None], dh / np.where(safe, dist_h, 1.0)[:, None], np.array([1.0, 0.0]))
    clear_h = dist_h - r
    top_down = -float(obstacle.height_m)
    above = p[:, 2] < top_down
    dz = np.where(above, top_down - p[:, 2], 0.0)
    over_disc = above & (clear_h <= 0.0)
    rim = above & ~over_disc
    D = np.where(over_disc, dz, np.where(rim, np.hypot(clear_h, dz), clear_h))
    grad = np.zeros_like(p)
    grad[:, :2] = uh
    grad[over_disc] = UP
    if rim.any():
        Dr = D[rim]
        grad[rim, :2] = uh[rim] * (clear_h[rim] / Dr)[:, None]
        grad[rim, 2] = -dz[rim] / Dr
    return D, grad


def _all_samples(seed: int) -> Array:
    rng = np.random.default_rng(seed)
    return np.vstack([samples(b, rng, 200) for b in BODIES])


def _off_singular(p: Array) -> NDArray[np.bool_]:
    """The points not within 1e-9 m of a sphere's centre or a cylinder's axis, where the
    former nearest point was not on the surface (its vector was scaled by 1e-9, not the
    distance: a zero vector at the centre)."""
    ok = np.ones(len(p), dtype=bool)
    for b in BODIES:
        c = np.asarray(b.center_ned_m)
        if b.kind == "sphere":
            ok &= np.linalg.norm(p - c, axis=1) > 1e-9
        else:
            ok &= np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) > 1e-9
    return ok


def test_nearest_points_and_clearances_give_the_former_numbers() -> None:
    p = _all_samples(21)
    centres = np.array([b.center_ned_m for b in BODIES])
    rel, clear = nearest_points(p, BODIES, centres)
    rel0, clear0 = old_nearest_points(p, BODIES, centres)
    np.testing.assert_allclose(clear, clear0, rtol=0, atol=TOL)
    ok = _off_singular(p)
    assert np.count_nonzero(~ok) >= 5  # the axes and the centre are sampled
    np.testing.assert_allclose(rel[ok], rel0[ok], rtol=0, atol=TOL)
    for i in np.flatnonzero(ok)[::7]:
        for j, b in enumerate(BODIES):
            assert point_clearance_m(p[i], b, b.center_ned_m) == pytest.approx(
                old_point_clearance_m(p[i], b, b.center_ned_m), abs=TOL)
            assert point_clearance_m(p[i], b, b.center_ned_m) == pytest.approx(
                clear0[i, j], abs=TOL)
    obstacles = tuple(Obstacle(b.obstacle_id, b.kind, tuple(b.center_ned_m), b.radius_m,
                               b.height_m, velocity_ned_m_s=(0.5, -0.25, 0.0)) for b in BODIES)
    moved = centres + 3.0 * np.array([0.5, -0.25, 0.0])
    np.testing.assert_allclose(obstacle_clearance_m(p, obstacles, 3.0),
                               old_nearest_points(p, BODIES, moved)[1], rtol=0, atol=TOL)
    zones = (NoFlyZone(1, (1.0, 2.0), 3.0), NoFlyZone(2, (-4.0, 0.0), 1.5, height_m=4.0))
    as_bodies = [ObstacleEstimate(z.zone_id, "cylinder", np.array([*z.center_ne_m, 0.0]),
                                  z.radius_m, height_m=z.height_m) for z in zones]
    np.testing.assert_allclose(
        no_fly_clearance_m(p, zones),
        old_nearest_points(p, as_bodies, np.array([b.center_ned_m for b in as_bodies]))[1],
        rtol=0, atol=TOL)


def test_capsule_points_give_the_former_numbers() -> None:
    rng = np.random.default_rng(5)
    a = np.array([[0.0, 0.0, -4.0], [-3.0, 2.0, 0.0], [1.0, 1.0, 0.0], [2.0, 2.0, -1.0]])
    b = np.array([[4.0, 3.0, -6.0], [3.0, -1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 2.0, -1.0]])
    radius = np.array([1.0, 0.8, 1.5, 0.5])
    column = np.array([False, True, True, False])
    height = np.array([np.inf, 5.0, np.inf, np.inf])
    pos = rng.uniform([-6, -6, -9], [7, 7, 1], size=(400, 3))
    rel, clear = capsule_points(pos, a, b, radius, column, height)
    rel0, clear0 = old_capsule_points(pos, a, b, radius, column, height)
    np.testing.assert_allclose(clear, clear0, rtol=0, atol=TOL)
    np.testing.assert_allclose(rel, rel0, rtol=0, atol=TOL)


@pytest.mark.parametrize("body", BODIES, ids=lambda b: f"{b.kind}{b.obstacle_id}")
def test_surface_distance_gives_nsbs_numbers(body: ObstacleEstimate) -> None:
    """nsb.surface_distance can be this function: the same numbers, the singular points'
    gradients included."""
    from offboard.planning.nsb import surface_distance as nsb_surface_distance

    p = samples(body, np.random.default_rng(30 + body.obstacle_id))
    d, g = surface_distance(p, body)
    for d0, g0 in (old_nsb_surface_distance(p, body), nsb_surface_distance(p, body)):
        np.testing.assert_allclose(d, d0, rtol=0, atol=TOL)
        np.testing.assert_allclose(g, g0, rtol=0, atol=TOL)


def test_the_simulators_sensor_sees_the_other_vehicles_where_it_did() -> None:
    """sitl_sim.world.detect: each other vehicle's nearest surface point (a sphere of the
    vehicle radius) as the former formula gave it, ``d - d / |d| r``, in body FRD."""
    from sitl_sim.dynamics import rotation_body_to_ned
    from sitl_sim.world import SensorConfig, detect

    rng = np.random.default_rng(8)
    pos = rng.uniform(-6.0, 6.0, size=(6, 3))
    euler = rng.uniform(-0.4, 0.4, size=(6, 3))
    cfg = SensorConfig(noise_std_m=0.0, range_m=100.0, fov_deg=360.0, detect_vehicles=True)
    seen = detect(pos, euler, (), 0.0, cfg, np.random.default_rng(0), vehicle_radius_m=0.4)
    assert len(seen) == 6 * 5
    rot = rotation_body_to_ned(euler)
    for i in range(6):  # vehicle i's detections, in the order of the others' indices
        mine = [s for s in seen if s.vehicle == i]
        for s, j in zip(mine, [k for k in range(6) if k != i], strict=True):
            d = pos[j] - pos[i]
            near = d - d / np.linalg.norm(d) * 0.4
            np.testing.assert_allclose(s.rel_frd_m, rot[i].T @ near, rtol=0, atol=TOL)


def old_relative(centre: Array, radius: Array, cylinder: NDArray[np.bool_], top: Array,
                 p: Array) -> tuple[Array, Array]:
    """offboard/planning/reactive/common.py: ObstacleArrays.relative."""
    rel = centre - p
    if cylinder.any():
        z = np.where(p[2] < top, top, p[2])
        rel[cylinder, 2] = z[cylinder] - p[2]
    return rel, np.linalg.norm(rel, axis=1) - radius


def test_the_reactive_planners_obstacle_distances_are_the_surface_distance() -> None:
    """ObstacleArrays.relative: its vectors to the nearest axis points as they were, its
    distances the shared surface distance. These are the former numbers except above a
    finite cylinder's top, where the former distance was the one from a sphere of the
    cylinder's radius centred on the top (a vehicle 1 m over a column of radius 1.2 m
    was 0.2 m inside it)."""
    from offboard.planning.reactive.common import obstacle_arrays

    arr = obstacle_arrays(BODIES)
    p = _all_samples(40)
    above = np.zeros((len(p), len(BODIES)), dtype=bool)
    for j, b in enumerate(BODIES):
        above[:, j] = (b.kind == "cylinder") & (p[:, 2] < -b.height_m)
    assert above[:, 1].sum() > 100 and above[:, 3].sum() > 100  # the two finite columns
    d_ref = np.column_stack([reference(p, b)[0] for b in BODIES])
    for i, q in enumerate(p):
        rel, dist = arr.relative(q)
        rel0, dist0 = old_relative(arr.centre, arr.radius, arr.cylinder, arr.top, q)
        np.testing.assert_array_equal(rel, rel0)
        np.testing.assert_allclose(dist, d_ref[i], rtol=0, atol=TOL)
        np.testing.assert_allclose(dist[~above[i]], dist0[~above[i]], rtol=0, atol=TOL)
        assert np.all(dist0[above[i]] <= dist[above[i]] + TOL)  # the former: never more
    c = BODIES[1].center_ned_m
    over = np.array([c[0], c[1], -BODIES[1].height_m - 1.0])
    assert arr.relative(over)[1][1] == pytest.approx(1.0, abs=TOL)
    assert old_relative(arr.centre, arr.radius, arr.cylinder, arr.top, over)[1][1] == \
        pytest.approx(1.0 - BODIES[1].radius_m, abs=TOL)


def test_obstacle_centres_kept_from_the_last_call_are_a_new_array_each_time() -> None:
    """The last call's centres are kept for the same world at the same instant: each call
    still gets an array of its own (one a caller changes leaves the next as it was), and
    another instant or another world is computed, not kept."""
    from offboard.common.geometry import obstacle_centres

    world = (Obstacle(1, "sphere", (10.0, 0.0, -5.0), 1.0, velocity_ned_m_s=(2.0, 0.0, 0.0)),
             Obstacle(2, "cylinder", (0.0, 5.0, 0.0), 1.0))
    first = obstacle_centres(world, 1.5)
    np.testing.assert_allclose(first, [[13.0, 0.0, -5.0], [0.0, 5.0, 0.0]])
    first[0, 0] = -99.0
    np.testing.assert_allclose(obstacle_centres(world, 1.5)[0], [13.0, 0.0, -5.0])
    np.testing.assert_allclose(obstacle_centres(world, 2.0)[0], [14.0, 0.0, -5.0])
    other = (Obstacle(1, "sphere", (10.0, 0.0, -5.0), 1.0),)
    np.testing.assert_allclose(obstacle_centres(other, 2.0), [[10.0, 0.0, -5.0]])
