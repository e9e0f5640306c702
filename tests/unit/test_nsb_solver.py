"""The least-distance backends of the reciprocal rule agree (offboard/planning/nsb/solver.py).

``min 1/2 |x|^2`` subject to ``G x >= f``, ``G = A P``: the pair rows of a fleet, each
vehicle free only in the null space of its obstacle rows. The compiled dual active-set
method (the default) and DAQP must find the same x, meet the KKT conditions (``x = G^T u``,
``u >= 0``, ``u_p > 0`` only on rows that hold with equality) and agree with Lawson and
Hanson's NNLS reduction on the dense G; and all three must call the same problems
infeasible.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from offboard.domain import FleetState, Goal, Route, World
from offboard.planning.nsb import (
    RCOND,
    Daqp,
    DualActiveSet,
    LeastDistanceSolver,
    NeighbourPairs,
    NsbParams,
    NsbPlanner,
    PairSystem,
    least_distance,
    neighbour_pairs,
    pair_floor,
)

BACKENDS: tuple[LeastDistanceSolver, ...] = (DualActiveSet(), Daqp())
NO_START = np.zeros(0, dtype=np.intp)


def random_problem(rng: np.random.Generator, n: int, pinned_share: float,
                   inactive_share: float = 0.0) -> tuple[PairSystem, np.ndarray]:
    """A fleet's pair rows at random positions (and vehicles 0.3 m off them), some
    vehicles held by one obstacle row (P = I - m m^T), some inactive, v_0 random:
    ``(G, f = h - A v_0)``."""
    pos = rng.uniform(-6.0, 6.0, (n, 3)) * [1.0, 1.0, 0.3]
    act = rng.random(n) >= inactive_share
    act[:2] = True
    veh = pos + rng.normal(0.0, 0.3, pos.shape)
    ref_rows, veh_rows = neighbour_pairs(pos, act, veh, 1.0)
    assert veh_rows is not None
    pairs = NeighbourPairs.concat([ref_rows, veh_rows])
    proj = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    for i in np.nonzero(rng.random(n) < pinned_share)[0]:
        m = rng.normal(size=3)
        m /= np.linalg.norm(m)
        proj[i] = np.eye(3) - np.outer(m, m)
    G = PairSystem(pairs.first, pairs.second, pairs.unit * act[pairs.first, None],
                   -pairs.unit * act[pairs.second, None], proj, n, RCOND)
    v0 = rng.uniform(-3.0, 3.0, (n, 3)) * act[:, None]
    h = pair_floor(pairs, act, 2.0, 5.0, 2.0, 1.0)
    return G, h - G.rate(v0)


@pytest.mark.parametrize("seed", range(8))
def test_backends_agree_on_random_feasible_problems(seed: int) -> None:
    """Random fleets of 6-40 vehicles, all active, a quarter of them held by an obstacle
    row, started from no rows and from a random fifth of them: one x, within 1e-9 m/s."""
    rng = np.random.default_rng(300 + seed)
    G, f = random_problem(rng, int(rng.integers(6, 41)), 0.25)
    dense = G.matrix()
    ref = least_distance(dense, f)
    assert ref is not None
    x_ref = ref[0].reshape(-1, 3)
    assert np.count_nonzero(dense @ ref[0] < f + 1e-9) > 0  # some rows bind
    for start in (NO_START, np.nonzero(rng.random(len(G)) < 0.2)[0]):
        for solver in BACKENDS:
            sol = solver(G, f, start)
            assert sol is not None, solver.name
            x = sol.x(G)
            np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9, err_msg=solver.name)
            # KKT: G x >= f, u >= 0 on the rows it names, which hold with equality
            assert np.all(dense @ x.ravel() >= f - 1e-9), solver.name
            assert np.all(sol.multipliers >= 0.0), solver.name
            held = sol.multipliers > 1e-9
            np.testing.assert_allclose((dense @ x.ravel())[sol.rows[held]], f[sol.rows[held]],
                                       rtol=0, atol=1e-8, err_msg=solver.name)


@pytest.mark.parametrize("seed", range(12))
def test_backends_agree_on_which_random_problems_have_a_solution(seed: int) -> None:
    """A tenth of the vehicles inactive too: a vehicle held by an obstacle row may then
    be unable to give way to an inactive neighbour, and some of these have no x. All
    three solvers say the same of each, and agree on x where there is one."""
    rng = np.random.default_rng(500 + seed)
    G, f = random_problem(rng, int(rng.integers(6, 41)), 0.25, 0.1)
    ref = least_distance(G.matrix(), f)
    for solver in BACKENDS:
        sol = solver(G, f, NO_START)
        assert (sol is None) == (ref is None), solver.name
        if sol is not None and ref is not None:
            np.testing.assert_allclose(sol.x(G), ref[0].reshape(-1, 3), rtol=0, atol=1e-9)


def test_backends_agree_that_contradicting_rows_are_infeasible() -> None:
    """One pair asked both to open and to close at 1 m/s (``u . (v_0 - v_1) >= 1`` and
    ``-u . (v_0 - v_1) >= 1``): no x, and every backend says so."""
    unit = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    pairs = NeighbourPairs(np.array([0, 0]), np.array([1, 1]), unit, np.ones(2), np.zeros(2))
    G = PairSystem(pairs.first, pairs.second, pairs.unit, -pairs.unit,
                   np.broadcast_to(np.eye(3), (2, 3, 3)).copy(), 2, RCOND)
    f = np.ones(2)
    assert least_distance(G.matrix(), f) is None
    for solver in BACKENDS:
        assert solver(G, f, NO_START) is None, solver.name
        assert solver(G, f, np.array([0, 1])) is None, solver.name


def test_backends_agree_that_a_pinned_vehicle_cannot_give_way() -> None:
    """Vehicle 0 held in every direction by obstacle rows (P = 0), its neighbour inactive
    (its block of the row zero): a row that needs them apart has an all-zero G row and a
    positive f, among feasible rows of other pairs."""
    rng = np.random.default_rng(7)
    G_ok, f_ok = random_problem(rng, 10, 0.0)
    n = 12
    first = np.concatenate([G_ok.first, [10]])
    second = np.concatenate([G_ok.second, [11]])
    g_first = np.concatenate([G_ok.g_first, [[1.0, 0.0, 0.0]]])
    g_second = np.concatenate([G_ok.g_second, [[0.0, 0.0, 0.0]]])
    proj = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    proj[10] = 0.0
    G = PairSystem(first, second, g_first, g_second, proj, n, RCOND)
    f = np.concatenate([f_ok, [0.5]])
    assert least_distance(G.matrix(), f) is None
    for solver in BACKENDS:
        assert solver(G, f, NO_START) is None, solver.name


def test_the_planner_flies_the_same_with_either_backend() -> None:
    """Eight vehicles on a circle exchanging places (the reciprocal rule's pair rows bind
    at every tick near the middle): 60 ticks planned with DAQP are the default's, within
    1e-6 m/s, as the vehicles follow the default's setpoints."""
    n = 8
    ang = 2.0 * np.pi * np.arange(n) / n
    pos = np.stack([5.0 * np.cos(ang), 5.0 * np.sin(ang), np.full(n, -5.0)], axis=1)
    names = tuple(f"uav{i}" for i in range(n))
    act = np.ones(n, dtype=bool)
    goal = Goal(radius_m=0.5, vehicles=tuple(Route(np.array([p * [-1.0, -1.0, 1.0]]))
                                             for p in pos))
    world = World(obstacles=(), goal=goal, formation_offsets_ned_m=None, v_max_m_s=4.0,
                  d_safe_obstacle_m=3.0, d_safe_vehicle_m=2.5)
    default, other = NsbPlanner(NsbParams()), NsbPlanner(NsbParams(), Daqp())
    vel = np.zeros((n, 3))
    rows = 0
    for k in range(60):
        fleet = FleetState(0.04 * k, names, pos.copy(), vel.copy(), np.zeros(n), act)
        a = default.plan(fleet.t_s, fleet, world)
        b = other.plan(fleet.t_s, fleet, world)
        np.testing.assert_allclose(b.vel_ned_m_s, a.vel_ned_m_s, rtol=0, atol=1e-6)
        rows += int(a.diagnostics["pair_rows"])
        vel = a.vel_ned_m_s
        pos = pos + vel * 0.04
    assert rows > 0


def test_daqp_missing_is_said_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "daqp", None)  # import daqp raises ImportError
    G, f = random_problem(np.random.default_rng(0), 6, 0.0)
    with pytest.raises(ImportError, match="pip install daqp"):
        Daqp()(G, f, NO_START)
