"""Seed 000's formulation (offboard.planning.dmpc): the model and its prediction matrices
against a step-by-step simulation, the half-plane against the circle, and the QP and
its fallback."""

from __future__ import annotations

import math

import numpy as np

from offboard.planning.dmpc import seed000
from offboard.planning.dmpc.model import (
    NU,
    NX,
    POS,
    continuous,
    linear_model,
    prediction_matrices,
    simulate,
)
from offboard.planning.dmpc.nash import DistributedMPC
from offboard.planning.dmpc.qp import VehicleQP


def test_the_model_is_seed_000s_equation_3() -> None:
    Ab, Bb, Cb = continuous(9.81)
    assert Ab[1, 8] == 9.81 and Ab[3, 6] == -9.81  # vx' = g theta, vy' = -g phi
    assert Bb[5, 0] == 1.0 and Cb[5] == -9.81  # vz' = u_z - g
    assert [Bb[7, 1], Bb[9, 2], Bb[11, 3]] == [1.0, 1.0, 1.0]
    assert np.count_nonzero(Ab) == 8 and np.count_nonzero(Bb) == 4


def test_prediction_matrices_match_a_step_by_step_simulation() -> None:
    rng = np.random.default_rng(0)
    m = linear_model(0.5)
    n = 40
    E, F, G = prediction_matrices(m, n)
    for _ in range(5):
        s0 = rng.normal(size=NX)
        u = rng.normal(scale=0.1, size=(n, NU))
        stacked = E @ s0 + F @ u.reshape(-1) + G
        assert np.abs(stacked - simulate(m, s0, u).reshape(-1)).max() <= 1e-9


def test_a_half_plane_implies_the_circle_about_its_linearisation_point() -> None:
    rng = np.random.default_rng(1)
    R = 25.0
    for _ in range(200):
        p, q = rng.normal(scale=40.0, size=3), rng.normal(scale=40.0, size=3)
        nrm = (p - q) / np.linalg.norm(p - q)
        x = rng.normal(scale=60.0, size=(500, 3)) + q
        inside = (x - q) @ nrm >= R  # the half-plane n' (x - q) >= R
        assert np.all(np.linalg.norm(x[inside] - q, axis=1) >= R - 1e-9)


def _qp(n: int = 40, eps: float = 1e-6) -> VehicleQP:
    return VehicleQP(linear_model(0.5), n, seed000.limits(), (1.0, 0.1, 0.1, 0.1),
                     max_neighbours=1, eps=eps, max_iter=50000)


def test_the_qp_flies_its_own_prediction_and_keeps_off_a_fixed_plan() -> None:
    m = linear_model(0.5)
    E, F, G = prediction_matrices(m, 40)
    qp = _qp()
    s0 = seed000.INITIAL[0]
    target = (seed000.TARGET + seed000.OFFSETS)[0]
    qp.set_state(s0)
    qp.set_terminal(40, target, seed000.TERMINAL_VEL)
    qp.set_separation(np.zeros((40, 3)), [])
    free = qp.solve(40)
    assert free.ok
    pred = (E @ s0 + F @ free.inputs.reshape(-1) + G).reshape(40, NX)
    assert np.abs(pred - free.states).max() < 1e-3  # the states are equation 8's
    assert np.linalg.norm(free.states[-1, POS] - target) < 1e-3
    # another vehicle parked on the straight path: its half-planes keep R from it
    other = np.repeat(free.states[20, POS][None], 40, axis=0)
    own = free.states[:, POS] + np.array([0.0, 0.0, 1e-3])
    qp.solver.update_settings(eps_abs=1e-4, eps_rel=1e-4)
    for _ in range(6):  # re-linearised about each solution, as the Nash iteration does
        qp.set_separation(own, [(other, 25.0)])
        res = qp.solve(40)
        assert res.ok
        own = res.states[:, POS]
    assert np.linalg.norm(own - other, axis=1).min() >= 25.0 - 0.05
    assert res.slack_m < 0.05


def test_an_infeasible_problem_falls_back_and_says_so() -> None:
    """A vehicle already faster than v_max breaks the speed polygon at its first step
    whatever it does (s(1) has s(0)'s velocity): OSQP finds the QP infeasible, and the
    vehicle falls back, to its last plan moved on, or, with none, to braking."""
    mpc = DistributedMPC(linear_model(0.5), 40, 2, seed000.limits(),
                         seed000.settings(max_iterations=2))
    s = seed000.INITIAL[:2].copy()
    targets = seed000.TARGET + seed000.OFFSETS[:2]
    vel = np.tile(seed000.TERMINAL_VEL, (2, 1))
    ok = mpc.decide(s, 40, targets, vel)
    assert ok.fallbacks == []
    fast = s.copy()
    fast[0, 1] = 40.0  # 40 m/s north, v_max 25
    bad = mpc.decide(fast, 40, targets, vel)
    assert len(bad.fallbacks) == 1, bad.fallbacks
    assert bad.fallbacks[0].startswith("vehicle 1: primal infeasible"), bad.fallbacks
    assert bad.fallbacks[0].endswith("last plan")  # the plan before, moved on
    assert np.allclose(bad.plans[0][:-2], ok.plans[0][2:])
    assert math.isnan(bad.costs[0]) and mpc.fallback_count == 1
    fresh = DistributedMPC(linear_model(0.5), 40, 2, seed000.limits(), seed000.settings())
    first = fresh.decide(fast, 40, targets, vel)
    assert first.fallbacks[0].endswith("brake")  # nothing before: it brakes
    v = first.plans[0][:, [1, 3, 5]]
    assert np.linalg.norm(v[-1]) < 1e-6 < np.linalg.norm(v[0])
