"""Dynamics against the seeds' equations and analytic solutions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.common.airframe import GRAVITY_M_S2, load_airframe
from sitl_sim.dynamics import DynamicsParams, derivative, rotation_body_to_ned, step

AIRFRAMES = ["seed002_1p4kg", "seed003_0p625kg", "seed004_0p5kg"]


@pytest.fixture(params=AIRFRAMES)
def af(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    return load_airframe(request.param)


def test_hover_rotor_speed_gives_m_g_of_thrust_and_zero_acceleration(af) -> None:  # type: ignore[no-untyped-def]
    p = DynamicsParams.from_airframe(af)
    w_h = af.hover_rotor_speed_rad_s
    w = np.full((1, 4), w_h)
    thrust = (w * w) @ p.mixer[0]
    assert thrust[0] == pytest.approx(af.mass_kg * GRAVITY_M_S2, rel=1e-12)
    dx, dw = derivative(np.zeros((1, 12)), w, w, p, np.zeros((1, 3)))
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)
    np.testing.assert_allclose(dw, 0.0, atol=1e-12)


def test_translational_acceleration_matches_seed002_newton_euler(af) -> None:  # type: ignore[no-untyped-def]
    """m a = R(Theta)[0,0,-U1] + m g e_z - K v: seed 002's eqs. in NED, with seed 001 drag."""
    p = DynamicsParams.from_airframe(af)
    rng = np.random.default_rng(2)
    x = np.zeros((5, 12))
    x[:, 3:6] = rng.normal(0, 3, (5, 3))
    x[:, 6:9] = rng.uniform(-0.5, 0.5, (5, 3))
    w = rng.uniform(300, af.rotor_speed_max_rad_s, (5, 4))
    wind = rng.normal(0, 2, (5, 3))
    dx, _ = derivative(x, w, w, p, wind)
    u1 = af.thrust_coeff_N_s2 * (w**2).sum(axis=1)
    for i in range(5):
        phi, theta, psi = x[i, 6:9]
        m = af.mass_kg
        k = np.asarray(af.drag_lin_N_s_m)
        rel = x[i, 3:6] - wind[i]
        ax = -(math.cos(phi) * math.sin(theta) * math.cos(psi) + math.sin(phi) * math.sin(psi)) * u1[i] / m
        ay = -(math.cos(phi) * math.sin(theta) * math.sin(psi) - math.sin(phi) * math.cos(psi)) * u1[i] / m
        az = GRAVITY_M_S2 - math.cos(phi) * math.cos(theta) * u1[i] / m
        expected = np.array([ax, ay, az]) - k * rel / m
        np.testing.assert_allclose(dx[i, 3:6], expected, rtol=1e-12, atol=1e-12)


def test_rotational_coupling_and_gyroscopic_terms_match_seed002(af) -> None:  # type: ignore[no-untyped-def]
    """Ix p' = q r (Iy - Iz) - Jr q Omega_r + U2 - l K4 p, and likewise for q, r."""
    p = DynamicsParams.from_airframe(af)
    x = np.zeros((1, 12))
    x[0, 9:12] = [0.7, -1.1, 0.4]
    w = np.array([[600.0, 450.0, 610.0, 430.0]])
    dx, _ = derivative(x, w, w, p, np.zeros((1, 3)))
    ix, iy, iz = af.inertia_kg_m2
    pr, qr, rr = x[0, 9:12]
    omega_r = w[0, 0] - w[0, 1] + w[0, 2] - w[0, 3]
    u = af.mixer @ (w[0] ** 2)
    jr, arm = af.rotor_inertia_kg_m2, af.arm_length_m
    k4, k5, k6 = af.drag_rot
    np.testing.assert_allclose(dx[0, 9], (qr * rr * (iy - iz) - jr * qr * omega_r + u[1] - arm * k4 * pr) / ix, rtol=1e-12)
    np.testing.assert_allclose(dx[0, 10], (pr * rr * (iz - ix) + jr * pr * omega_r + u[2] - arm * k5 * qr) / iy, rtol=1e-12)
    np.testing.assert_allclose(dx[0, 11], (pr * qr * (ix - iy) + u[3] - k6 * rr) / iz, rtol=1e-12)


def test_mixer_is_seed003_plus_configuration() -> None:
    af = load_airframe("seed003_0p625kg")
    kf, km, arm = 2.103e-6, 2.091e-8, 0.1275
    expected = np.array([[kf, kf, kf, kf], [0, -kf * arm, 0, kf * arm],
                         [kf * arm, 0, -kf * arm, 0], [km, -km, km, -km]])
    np.testing.assert_allclose(af.mixer, expected, rtol=1e-15)


def test_free_fall_with_motors_off_matches_analytic_solution_with_linear_drag(af) -> None:  # type: ignore[no-untyped-def]
    """z(t) = z0 + (m g / K)(t - (m / K)(1 - exp(-K t / m))) for rotors at rest."""
    p = DynamicsParams.from_airframe(af)
    x = np.zeros((1, 12))
    x[0, 2] = -100.0
    w = np.zeros((1, 4))
    dt, t_end = 0.002, 3.0
    for _ in range(int(round(t_end / dt))):
        x, w = step(x, w, np.zeros((1, 4)), p, dt, np.zeros((1, 3)))
    m, k = af.mass_kg, af.drag_lin_N_s_m[2]
    tau = m / k
    v = GRAVITY_M_S2 * tau * (1 - math.exp(-t_end / tau))
    z = -100.0 + GRAVITY_M_S2 * tau * (t_end - tau * (1 - math.exp(-t_end / tau)))
    assert x[0, 5] == pytest.approx(v, rel=1e-9)
    assert x[0, 2] == pytest.approx(z, rel=1e-9)
    np.testing.assert_allclose(x[0, [0, 1, 3, 4]], 0.0, atol=1e-12)


def test_batched_vehicles_equal_a_per_vehicle_loop_to_1e9() -> None:
    af = load_airframe("seed002_1p4kg")
    p = DynamicsParams.from_airframe(af)
    rng = np.random.default_rng(7)
    n = 9
    x = np.column_stack([rng.normal(0, 10, (n, 3)), rng.normal(0, 3, (n, 3)),
                         rng.uniform(-0.6, 0.6, (n, 3)), rng.normal(0, 1, (n, 3))])
    w = rng.uniform(100, 1000, (n, 4))
    cmd = rng.uniform(0, 1100, (n, 4))
    wind = rng.normal(0, 3, (n, 3))
    xb, wb = x, w
    for _ in range(200):
        xb, wb = step(xb, wb, cmd, p, 0.002, wind)
    for i in range(n):
        xi, wi = x[i:i + 1], w[i:i + 1]
        for _ in range(200):
            xi, wi = step(xi, wi, cmd[i:i + 1], p, 0.002, wind[i:i + 1])
        np.testing.assert_allclose(xb[i], xi[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(wb[i], wi[0], rtol=1e-9, atol=1e-9)


def test_rotor_speed_lag_and_upper_limit() -> None:
    """First-order lag w' = (w_cmd - w)/tau, with commands above w_max clipped."""
    af = load_airframe("seed002_1p4kg")
    p = DynamicsParams.from_airframe(af)
    x = np.zeros((1, 12))
    x[0, 2] = -50
    w = np.full((1, 4), 500.0)
    cmd = np.full((1, 4), 700.0)
    tau = af.motor_time_constant_s
    xs, ws = x, w
    for _ in range(15):  # 0.03 s = one time constant
        xs, ws = step(xs, ws, cmd, p, 0.002, np.zeros((1, 3)))
    assert ws[0, 0] == pytest.approx(700 - 200 * math.exp(-0.03 / tau), rel=1e-6)
    xs, ws = x, w
    for _ in range(500):
        xs, ws = step(xs, ws, np.full((1, 4), 5000.0), p, 0.002, np.zeros((1, 3)))
    assert ws.max() <= af.rotor_speed_max_rad_s
    assert ws[0, 0] == pytest.approx(af.rotor_speed_max_rad_s, rel=1e-6)


def test_rotation_matrix_is_orthonormal_and_zyx() -> None:
    rng = np.random.default_rng(3)
    e = rng.uniform(-1, 1, (4, 3))
    r = rotation_body_to_ned(e)
    for i in range(4):
        np.testing.assert_allclose(r[i] @ r[i].T, np.eye(3), atol=1e-12)
        phi, th, psi = e[i]
        rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
        ry = np.array([[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]])
        rx = np.array([[1, 0, 0], [0, math.cos(phi), -math.sin(phi)], [0, math.sin(phi), math.cos(phi)]])
        np.testing.assert_allclose(r[i], rz @ ry @ rx, atol=1e-12)
