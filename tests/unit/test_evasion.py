"""The last-resort evasion (offboard.safety.evasion), against straight-line kinematics
and a closed loop flown step by step with its own integrator."""

from __future__ import annotations

import numpy as np

from offboard.domain import ObstacleEstimate
from offboard.safety.evasion import Evasion, EvasionParams, rollout_clearance

V = 5.0


def _track(c, v, sigma_v: float = 0.3) -> ObstacleEstimate:
    return ObstacleEstimate(7, "sphere", np.asarray(c, float), 0.5, np.asarray(v, float),
                            position_cov_m2=np.eye(3) * 0.04,
                            velocity_cov_m2_s2=np.eye(3) * sigma_v**2, source="track")


def test_rollout_of_the_current_velocity_is_the_straight_line_closest_approach() -> None:
    # commanded what it flies: no acceleration, both straight: |r + c t| minimised
    p0, v0 = np.zeros(3), np.array([4.0, 0.0, 0.0])
    c, vo = np.array([20.0, 3.0, -1.0]), np.array([-3.0, 0.5, 0.0])
    got = rollout_clearance(v0[None], p0, v0, c[None], vo[None], np.array([0.5]),
                            np.array([False]), 10.0, 0.55, 0.25, 6.0, 0.0, dt_s=0.001)[0, 0]
    r, rel = c - p0, vo - v0
    t = -float(r @ rel) / float(rel @ rel)
    assert abs(got - (float(np.linalg.norm(r + rel * t)) - 0.5)) < 1e-3


def test_a_clear_command_and_a_static_obstacle_are_left_alone() -> None:
    ev = Evasion(EvasionParams())
    pos, vel = np.zeros((1, 3)), np.array([[V, 0.0, 0.0]])
    far_side = _track([8.0, 6.0, 0.0], [-V, 0.0, 0.0])  # passes 5.5 m from the surface
    out, n = ev.apply(vel, pos, vel, [True], [far_side], 3.0, V)
    assert n == 0 and np.array_equal(out, vel)
    wall = ObstacleEstimate(1, "sphere", np.array([6.0, 0.0, 0.0]), 0.5)  # declared, static
    out, n = ev.apply(vel, pos, vel, [True], [wall], 3.0, V)
    assert n == 0 and np.array_equal(out, vel)  # static ones are the planner's
    drift = _track([6.0, 0.0, 0.0], [-1.0, 0.3, 0.0])  # a static one's track, drifting
    out, n = ev.apply(vel, pos, vel, [True], [drift], 3.0, V)
    assert n == 0 and np.array_equal(out, vel)


def test_head_on_escape_within_the_speed_limit_and_better_than_the_command() -> None:
    ev = Evasion(EvasionParams())
    pos, vel = np.zeros((1, 3)), np.array([[V, 0.0, 0.0]])
    tr = _track([9.0, 0.0, 0.0], [-V, 0.0, 0.0])
    out, n = ev.apply(vel, pos, vel, [True], [tr], 3.0, V)
    assert n == 1
    assert np.linalg.norm(out[0]) <= V + 1e-9
    assert out[0, 2] < 0.0  # it climbs: the sphere is met at its own height
    args = (pos[0], vel[0], np.array([tr.center_ned_m]), np.array([tr.velocity_ned_m_s]),
            np.array([0.5]), np.array([False]), 3.0, 0.55, 0.25, 6.0, 0.1)
    assert rollout_clearance(out, *args)[0, 0] > rollout_clearance(vel, *args)[0, 0] + 1.0
    # an idle vehicle is not commanded
    out, n = ev.apply(vel, pos, vel, [False], [tr], 3.0, V)
    assert n == 0


def test_a_new_track_of_unknown_velocity_is_taken_as_coming_straight_on() -> None:
    ev = Evasion(EvasionParams())
    pos, vel = np.zeros((1, 3)), np.array([[V, 0.0, 0.0]])
    born = _track([9.5, 0.0, 0.0], [0.0, 0.0, 0.0], sigma_v=10.0)  # one detection
    _out, n = ev.apply(vel, pos, vel, [True], [born], 3.0, V)
    assert n == 1
    known = _track([9.5, 0.0, 0.0], [0.0, 0.0, 0.0], sigma_v=0.3)  # known to stand still
    _out, n = ev.apply(vel, pos, vel, [True], [known], 3.0, V)
    assert n == 0


def test_closed_loop_head_on_does_as_well_as_the_best_escape_known_in_hindsight() -> None:
    """A vehicle flown step by step (first-order velocity response, 6.9 m/s^2 of tilt,
    0.1 s latency) meets an obstacle head-on at 5 + 5 m/s, sensed from 9 m. Evading, it
    keeps as far as the best constant escape that a brute-force sweep finds."""

    def fly(evade: bool | None, fixed: np.ndarray | None = None) -> float:
        ev = Evasion(EvasionParams(evade=bool(evade)))
        dt, p, v = 0.01, np.zeros(3), np.array([V, 0.0, 0.0])
        c, vo = np.array([9.0, 0.0, 0.0]), np.array([-V, 0.0, 0.0])
        pending = [np.array([V, 0.0, 0.0])] * 10  # 0.1 s of latency
        closest = np.inf
        target = np.array([V, 0.0, 0.0])
        for k in range(300):
            if fixed is not None:
                target = fixed
            elif k % 4 == 0:  # 25 Hz planner
                cmd, _ = ev.apply(np.array([[V, 0.0, 0.0]]), p[None], v[None], [True],
                                  [_track(c, vo)], 3.0, V)
                target = cmd[0]
            pending.append(target)
            u = pending.pop(0)
            a = np.array([1 / 0.55, 1 / 0.55, 1 / 0.25]) * (u - v)
            ah = np.hypot(a[0], a[1])
            if ah > 6.9:
                a[:2] *= 6.9 / ah
            v = v + a * dt
            p = p + v * dt
            c = c + vo * dt
            closest = min(closest, float(np.linalg.norm(p - c)))
        return closest

    best = 0.0
    for vz in (0.0, -3.0):
        vh = float(np.sqrt(V * V - vz * vz))
        for h in np.radians(np.arange(0.0, 360.0, 5.0)):
            best = max(best, fly(None, np.array([vh * np.cos(h), vh * np.sin(h), vz])))
    assert fly(False) < 0.1  # the command flies into it
    got = fly(True)
    assert got >= best - 0.05, (got, best)
    assert got > 2.5


def test_an_escape_does_not_fly_into_a_neighbour() -> None:
    """Head-on: the escape chosen against the obstacle alone is found first; a fleet
    mate then hovers on that escape, 3 m out. With the mate counted, the escape changes
    and keeps clear of it over the roll-out; the first one would not."""
    pos = np.array([[0.0, 0.0, -5.0], [0.0, 0.0, -50.0]])  # the mate far away first
    vel = np.array([[V, 0.0, 0.0], [0.0, 0.0, 0.0]])
    tr = _track([9.0, 0.0, -5.0], [-V, 0.0, 0.0])
    params = EvasionParams(evade_climb_m_s=0.0)  # level: the sides are the choice
    alone, n = Evasion(params).apply(vel.copy(), pos, vel, [True, False], [tr], 3.0, V,
                                     d_safe_vehicle_m=2.0)
    assert n == 1
    pos[1] = pos[0] + np.array([3.0, 0.0, 0.0]) + 0.5 * alone[0]  # where that escape goes
    out, n = Evasion(params).apply(vel.copy(), pos, vel, [True, False], [tr], 3.0, V,
                                   d_safe_vehicle_m=2.0)
    assert n == 1 and not np.allclose(out[0], alone[0])
    args = (pos[0], vel[0], pos[1:], vel[1:], np.array([0.6]), np.array([False]), 3.0, 0.55,
            0.25, 6.0, 0.1)
    assert rollout_clearance(alone[:1], *args)[0, 0] < 0.5  # the first escape: into it
    assert rollout_clearance(out[:1], *args)[0, 0] > 1.0


def _rollout_numpy(cmd, p0, v0, centre, vel, radius, column, horizon_s, response_s,  # type: ignore[no-untyped-def]
                   response_z_s, accel_m_s2, latency_s, dt_s=0.05):
    """The response model of evasion.py's module doc, stepped with numpy arrays: the
    reference the compiled roll-out must match."""
    def clear(pos, c):  # type: ignore[no-untyped-def]
        d = pos - c
        return np.where(column, np.hypot(d[..., 0], d[..., 1]),
                        np.sqrt(np.einsum("...i,...i->...", d, d))) - radius
    c = np.asarray(cmd, dtype=float)
    p = np.broadcast_to(p0, c.shape).copy()
    v = np.broadcast_to(v0, c.shape).copy()
    best = clear(p[:, None, :], centre[None])
    k = np.array([1.0 / response_s, 1.0 / response_s, 1.0 / response_z_s])
    for step in range(1, int(np.ceil(horizon_s / dt_s)) + 1):
        t = step * dt_s
        if t > latency_s:
            a = k * (c - v)
            ah = np.hypot(a[:, 0], a[:, 1])
            a[:, :2] *= np.where(ah > accel_m_s2, accel_m_s2 / np.maximum(ah, 1e-12), 1.0)[:, None]
            v = v + a * dt_s
        p = p + v * dt_s
        best = np.minimum(best, clear(p[:, None, :], (centre + vel * t)[None]))
    return best


def test_the_compiled_rollout_is_the_response_model_stepped_in_numpy() -> None:
    rng = np.random.default_rng(3)
    for _ in range(100):
        n_c, n_m = int(rng.integers(1, 40)), int(rng.integers(1, 5))
        args = (rng.normal(0, 3, (n_c, 3)), rng.normal(0, 5, 3), rng.normal(0, 2, 3),
                rng.normal(0, 8, (n_m, 3)), rng.normal(0, 2, (n_m, 3)),
                rng.uniform(0.2, 2, n_m), rng.random(n_m) < 0.3, 3.0, 0.55, 0.25, 6.0,
                float(rng.choice([0.0, 0.1, 0.3])))
        np.testing.assert_allclose(rollout_clearance(*args), _rollout_numpy(*args),
                                   rtol=0, atol=1e-12)
