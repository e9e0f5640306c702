"""The live dmpc planner's parts: its reference's speed profile against the analytic one,
the tracking QP against a dense KKT solve, and the closed loop about a lagging vehicle."""

from __future__ import annotations

import collections
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from offboard.domain import FleetState, World
from offboard.fleet.core import mission_world
from offboard.mission import Mission, load_mission
from offboard.planning.dmpc import seed000
from offboard.planning.dmpc.model import NU, NX, POS, VEL, linear_model, prediction_matrices
from offboard.planning.dmpc.planner import DmpcPlanner, _Reference
from offboard.planning.dmpc.qp import VehicleQP

REPO = Path(__file__).resolve().parents[2]
SEED000 = REPO / "config" / "missions" / "seed000_formation.toml"


def test_the_reference_speeds_up_cruises_and_stops_as_a_trapezoid() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [60.0, 0.0, 0.0], [60.0, 40.0, 0.0]])  # 100 m
    v, a = 8.0, 1.0
    ref = _Reference(pts, v, a, L_max=100.0)
    t1 = v / a  # 8 s to cruise, 32 m each way, 36 m at cruise
    assert ref.arrival_s() == pytest.approx(2 * t1 + 36.0 / v)
    for t in (0.0, 3.0, t1, 10.0, ref.arrival_s() - 2.0, ref.arrival_s(), 99.0):
        if t <= t1:
            s, sd = 0.5 * a * t * t, a * t
        elif t >= ref.arrival_s() - t1:
            r = max(ref.arrival_s() - t, 0.0)
            s, sd = 100.0 - 0.5 * a * r * r, a * r
        else:
            s, sd = 32.0 + v * (t - t1), v
        p, vel = ref.at(t)
        want = pts[0] + [s, 0, 0] if s <= 60.0 else pts[1] + [0, s - 60.0, 0]
        np.testing.assert_allclose(p, want, atol=1e-9)
        assert np.linalg.norm(vel) == pytest.approx(sd, abs=1e-9)
        assert ref.time_at(s) == pytest.approx(min(t, ref.arrival_s()), abs=1e-6)
    # a shorter route is the same profile scaled: it arrives at the same time
    short = _Reference(pts * 0.5, v, a, L_max=100.0)
    assert short.arrival_s() == ref.arrival_s()
    np.testing.assert_allclose(short.at(10.0)[0], ref.at(10.0)[0] * 0.5, atol=1e-9)
    # too short to reach the speed: a triangle
    tri = _Reference(pts[:2] * 0.1, v, a, L_max=6.0)
    assert tri.arrival_s() == pytest.approx(2.0 * math.sqrt(6.0 / a))


def test_the_tracking_qp_is_the_dense_kkt_solution() -> None:
    """With no inequality active, the OSQP solution of the tracking problem (energy +
    tracking, terminal rows) is the one the condensed equality-constrained QP gives."""
    m = linear_model(0.5)
    n, wp, wv, reg = 20, 0.1, 0.5, 1e-6
    weights = np.array([1.0, 0.1, 0.1, 0.1])
    qp = VehicleQP(m, n, seed000.limits(), tuple(weights), reg, max_neighbours=1, eps=1e-7,
                   max_iter=200000, polish=True, tracking_weights=(wp, wv))
    s0 = np.zeros(NX)
    s0[POS] = [301.0, 269.0, 51.0]
    s0[VEL] = [0.4, -0.2, 0.0]
    goal = np.array([300.0, 270.0, 50.0])
    ref_p = np.repeat(goal[None], n, axis=0)
    ref_v = np.zeros((n, 3))
    qp.set_state(s0)
    qp.set_terminal(n, goal, np.zeros(3))
    qp.set_reference(ref_p, ref_v)
    qp.set_separation(np.zeros((n, 3)), [])
    res = qp.solve(n)
    assert res.ok, res.status
    # the dense problem, posed in the same frame (about s0's position)
    E, F, G = prediction_matrices(m, n)
    o = s0[POS].copy()
    s_loc = s0.copy()
    s_loc[POS] = 0.0
    free = E @ s_loc + G
    W = np.zeros(NX * n)
    target = np.zeros(NX * n)
    for k in range(n):
        W[NX * k + POS], W[NX * k + VEL] = wp, wv
        target[NX * k + POS] = ref_p[k] - o
    H = np.diag(np.tile(weights, n) + reg) + F.T @ np.diag(W + reg) @ F
    f = F.T @ (np.diag(W + reg) @ free - W * target)
    C = np.zeros((6, NX * n))
    for j, i in enumerate(list(POS) + list(VEL)):
        C[j, NX * (n - 1) + i] = 1.0
    b = np.concatenate([goal - o, np.zeros(3)]) - C @ free
    A = C @ F
    kkt = np.block([[2 * H, A.T], [A, np.zeros((6, 6))]])
    sol = np.linalg.solve(kkt, np.concatenate([-2 * f, b]))
    u = sol[:NU * n].reshape(n, NU)
    states = (free + F @ u.reshape(-1)).reshape(n, NX)
    states[:, POS] += o
    # the terminal rows are soft in the QP (a 1e4 price on a miss): a hair off the hard ones
    np.testing.assert_allclose(res.inputs, u, atol=2e-3)
    np.testing.assert_allclose(res.states[:, POS], states[:, POS], atol=2e-3)
    np.testing.assert_allclose(res.states[:, VEL], states[:, VEL], atol=2e-3)


@pytest.mark.parametrize("lag_ticks", [0, 2, 4])
def test_the_fleet_settles_on_its_slots_behind_a_lagging_autopilot(lag_ticks: int) -> None:
    """Seed 000's three vehicles, 4 m off their slots at rest, flown by a first-order
    velocity response (0.4 s) behind a link of ``lag_ticks`` ticks each way. A decision
    that starts from telemetry's velocity with the plan's attitude fed back on itself in
    an oscillation of the decision period that grew to metres; they must settle."""
    mission = load_mission(SEED000)
    world = mission_world(mission)
    planner = DmpcPlanner(mission.planner.params)  # type: ignore[arg-type]
    n = len(mission.vehicles)
    slots = mission.final_slots_ned_m()
    pos = slots + np.array([[4.0, 0, 0], [0, -4.0, 0], [0, 0, 4.0]])
    vel = np.zeros((n, 3))
    dt = 0.05
    seen = collections.deque([(pos.copy(), vel.copy())] * (lag_ticks + 1), maxlen=lag_ticks + 1)
    sent = collections.deque([np.zeros((n, 3))] * (lag_ticks + 1), maxlen=lag_ticks + 1)
    err = []
    names = tuple(v.name for v in mission.vehicles)
    for k in range(int(30.0 / dt)):
        p_seen, v_seen = seen[0]
        fleet = FleetState(k * dt, names, p_seen.copy(), v_seen.copy(), np.zeros(n),
                           np.ones(n, dtype=bool))
        sp = planner.plan(k * dt, fleet, world)
        sent.append(sp.vel_ned_m_s.copy())
        vel = vel + (sent[0] - vel) * (dt / 0.4)
        pos = pos + vel * dt
        seen.append((pos.copy(), vel.copy()))
        err.append(np.linalg.norm(pos - slots, axis=1).max())
    late = np.array(err[int(15.0 / dt):])
    assert late.max() <= 0.8 * mission.goal.radius_m, late.max()
    assert planner.fallbacks == 0


def test_a_pair_that_keeps_to_its_turned_split_planes_is_R_apart() -> None:
    """Split separation: each vehicle of a pair keeps R/2 to its side of the plane
    through the midpoint of the pair's plans, turned by give_way_rad about the vertical
    for both (the pair's normals stay opposite), so that any two positions that keep
    to their sides are R apart (the guarantee of every Jacobi iteration)."""
    from offboard.planning.dmpc.model import linear_model
    from offboard.planning.dmpc.nash import DistributedMPC, NashSettings

    R = 4.0
    mpc = DistributedMPC(linear_model(0.5), 4, 2, seed000.limits(),
                         NashSettings(separation_m=R, split=True,
                                      give_way_rad=math.radians(15.0)))
    rng = np.random.default_rng(3)
    for _ in range(200):
        p = rng.normal(scale=10.0, size=(2, 4, 3))
        plans = np.zeros((2, 4, NX))
        plans[:, :, POS] = p
        rows_a = mpc._others(0, plans, np.ones(2, dtype=bool))
        rows_b = mpc._others(1, plans, np.ones(2, dtype=bool))
        (ma, da, na), (mb, db, nb) = rows_a[0], rows_b[0]
        assert da == db == R / 2
        np.testing.assert_allclose(ma, mb)
        np.testing.assert_allclose(na, -nb)
        # the turn is about the vertical: horizontal normals turn by 15 deg to the right
        d = p[0] - p[1]
        h = np.linalg.norm(d[:, :2], axis=1) > 1e-6
        ang = np.arctan2(na[h, 1], na[h, 0]) - np.arctan2(d[h, 1], d[h, 0])
        np.testing.assert_allclose(np.cos(ang + math.radians(15.0)), 1.0, atol=1e-9)
        # positions keeping to their sides are R apart
        xa = ma + na * (R / 2 + rng.uniform(0, 3, size=(4, 1)))
        xb = mb + nb * (R / 2 + rng.uniform(0, 3, size=(4, 1)))
        assert np.all(np.einsum("ij,ij->i", na, xa - xb) >= R - 1e-9)
        assert np.all(np.linalg.norm(xa - xb, axis=1) >= R - 1e-9)



def _hovering(mission_name: str) -> tuple[Mission, World, DmpcPlanner, NDArray[np.float64],
                                        tuple[str, ...]]:
    """A mission's fleet hovering over its spawn points at take-off height, and a dmpc
    planner with the mission's parameters: (mission, world, planner, pos, names)."""
    mission = load_mission(REPO / "config" / "missions" / f"{mission_name}.toml")
    planner = DmpcPlanner(mission.planner.params)  # type: ignore[arg-type]
    pos = np.array([v.spawn_ned_m for v in mission.vehicles], dtype=float)
    pos[:, 2] = -mission.takeoff_alt_m
    return (mission, mission_world(mission), planner, pos,
            tuple(v.name for v in mission.vehicles))


def test_a_vehicle_that_cannot_move_holds_back_no_reference_but_its_own() -> None:
    """swap_10's fleet flown by a perfect velocity response for 20 s, but uav1 never
    moves from its spawn point. Each reference keeps its own time, so the others reach
    their goals (all but uav6, whose goal is uav1's spawn point). One clock for the
    fleet, held back by its slowest vehicle, kept them all near their starts."""
    mission, world, planner, pos, names = _hovering("swap_10")
    n = len(names)
    vel = np.zeros((n, 3))
    dt = 1.0 / mission.planner.rate_hz
    for k in range(int(20.0 / dt)):
        fleet = FleetState(k * dt, names, pos.copy(), vel.copy(), np.zeros(n),
                           np.ones(n, dtype=bool))
        vel = planner.plan(k * dt, fleet, world).vel_ned_m_s.copy()
        vel[0] = 0.0
        pos = pos + vel * dt
    to_goal = np.linalg.norm(pos - mission.final_slots_ned_m(), axis=1)
    free = [i for i in range(1, n) if i != n // 2]
    assert to_goal[free].max() <= mission.goal.radius_m, to_goal


def test_decisions_behind_a_lagging_velocity_response_do_not_alternate() -> None:
    """swap_25's fleet behind a first-order velocity response (0.5 s, about the bundled
    autopilot's), 12 s. A decision is planned ahead, from the flown plan at the time it
    will be ready (about 1 s later at 25 vehicles). Its start was reset to telemetry when
    telemetry *now* differed from the plan *then* by more than state_reset_m_s: behind an
    accelerating plan that was every other decision, the plans alternated between cruise
    and brake, and vehicles stopped in the open (least speed 0.02 m/s, 34 resets). Now
    telemetry is compared with the plan at the same time."""
    mission, world, planner, pos, names = _hovering("swap_25")
    n = len(names)
    vel = np.zeros((n, 3))
    dt = 1.0 / mission.planner.rate_hz
    lag_s = 0.5
    speeds = []
    for k in range(int(12.0 / dt)):
        fleet = FleetState(k * dt, names, pos.copy(), vel.copy(), np.zeros(n),
                           np.ones(n, dtype=bool))
        cmd = planner.plan(k * dt, fleet, world).vel_ned_m_s
        vel = vel + (cmd - vel) * (dt / lag_s)
        pos = pos + vel * dt
        speeds.append(np.linalg.norm(vel[:, :2], axis=1))
    cruise = np.array(speeds)[int(3.0 / dt):int(5.0 / dt)]  # on the way in, apart
    assert cruise.min() >= 1.0, cruise.min()  # measured 1.58 m/s (before: 0.02)
    assert planner.resets == 0  # before: 34


def test_a_start_faster_than_the_plans_may_fly_is_brought_within_their_limits() -> None:
    """The setpoints, with the position feedback, fly up to v_max; the plans at most
    speed_fraction of it. A decision started from such a telemetry velocity, level, was
    infeasible (the model cannot slow within a step from level: OSQP ran to its cap, or
    found it primal infeasible), and in swap_50 most of the fleet's QPs were, each
    decision: they kept their old plans. The start is now brought within the plans'
    speed polygon and climb limits."""
    mission, world, planner, pos, names = _hovering("swap_10")
    n = len(names)
    vel = np.zeros((n, 3))
    vel[0] = [0.0, -world.v_max_m_s, -3.0]  # v_max across, climbing faster than the plans
    fleet = FleetState(0.0, names, pos, vel, np.zeros(n), np.ones(n, dtype=bool))
    for k in range(100):
        planner.plan(k * 0.05, fleet, world)
        if planner.decisions:
            break
    engine = planner.engine
    assert engine is not None and engine.dec is not None
    dec = engine.dec
    assert not any("infeasible" in s for s in dec.status), dec.status
    assert not dec.fallbacks, dec.fallbacks  # every QP kept (at the cap: its rows met)
    start = engine.track[0, 0]
    v_plan = engine.limits_v[0]
    assert math.hypot(start[1], start[3]) <= v_plan + 1e-9
    assert start[5] <= mission.planner.params.climb_max_m_s + 1e-9  # type: ignore[attr-defined]


def test_a_plan_that_passes_at_the_distance_it_keeps_is_giving_way() -> None:
    """``avoiding`` (the formation bound waits while it holds): the committed plan comes
    within GIVE_WAY_BAND_M of the distance it keeps from an obstacle's predicted centre
    (a column's axis), or of R from another vehicle."""
    from offboard.planning.dmpc.engine import Request, Result
    from offboard.planning.dmpc.planner import GIVE_WAY_BAND_M

    planner = DmpcPlanner()
    planner._separation_m = 3.0
    steps, dt = 10, planner.params.dt_s
    # two vehicles flying north side by side, 10 m apart, at 2 m/s
    t = np.arange(steps + 1) * dt
    track = np.zeros((2, steps + 1, 6))
    track[:, :, 0] = 2.0 * t
    track[1, :, 1] = 10.0
    track[:, :, 3] = 2.0

    def gives_way(obstacles: tuple, active: tuple[bool, bool] = (True, True),
                  y1: float = 10.0) -> bool:
        tr = track.copy()
        tr[1, :, 1] = y1
        req = Request(1, 0.0, 0.0, tr[:, 0, :3], tr[:, 0, 3:], np.array(active), obstacles,
                      np.zeros(2), True, math.nan)
        return planner._gives_way(req, Result(1, 0.0, tr))

    assert not gives_way(())
    # a column 4 m east of the first vehicle's line: the plan passes its axis at 4 m,
    # kept at just under (not giving way) or just over (giving way) 4 m less the band
    far = (np.array([5.0, 4.0, -50.0]), np.zeros(3), 4.0 - GIVE_WAY_BAND_M - 0.1, True)
    near = (np.array([5.0, 4.0, -50.0]), np.zeros(3), 4.0 - GIVE_WAY_BAND_M + 0.1, True)
    assert not gives_way((far,))
    assert gives_way((near,))  # level distance: the column's height does not count
    # a sphere crossing the way: where it will be when the plan gets there
    crossing = (np.array([2.0 * t[-1], -2.0 * t[-1], 0.0]), np.array([0.0, 2.0, 0.0]), 1.0, False)
    assert gives_way((crossing,))
    # the other vehicle within R + band, unless it is not commanded
    assert gives_way((), y1=3.0 + GIVE_WAY_BAND_M - 0.1)
    assert not gives_way((), y1=3.0 + GIVE_WAY_BAND_M + 0.1)
    assert not gives_way((), active=(True, False), y1=3.0)


def test_the_qp_form_is_chosen_in_the_parameters_and_a_sparse_daqp_is_refused() -> None:
    from offboard.planning.dmpc.condensed import CondensedVehicleQP
    from offboard.planning.dmpc.nash import DistributedMPC, NashSettings
    from offboard.planning.dmpc.params import DmpcParams

    assert (DmpcParams().formulation, DmpcParams().qp_solver) == ("sparse", "osqp")
    with pytest.raises(ValueError, match="sparse formulation is solved by 'osqp'"):
        DmpcParams(formulation="sparse", qp_solver="daqp")
    with pytest.raises(ValueError, match="formulation must be"):
        DmpcParams(formulation="dense")
    model = linear_model(seed000.DT_S, seed000.G)
    for form, kind in (("condensed", CondensedVehicleQP), ("sparse", VehicleQP)):
        mpc = DistributedMPC(model, 10, 2, seed000.limits(),
                             NashSettings(separation_m=5.0, formulation=form,
                                          qp_solver="daqp" if form == "condensed" else "osqp"))
        assert all(type(q) is kind for q in mpc.qps)
