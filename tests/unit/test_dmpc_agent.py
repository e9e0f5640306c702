"""The distributed MPC decided by agents: each solves its own vehicle against the others'
given plans (``solve`` / ``fixed``), and two agents that split the same pair of plans
come out R apart, as the Jacobi iteration does in one process."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from offboard.agents.agent import sample
from offboard.agents.messages import Trajectory
from offboard.planning.dmpc import seed000
from offboard.planning.dmpc.model import NX, POS, VEL, linear_model
from offboard.planning.dmpc.nash import DistributedMPC

SEED000 = Path(__file__).resolve().parents[2] / "config" / "missions" / "seed000_formation.toml"
R = 4.0
N = 20
DT = 0.5


def _mpc() -> DistributedMPC:
    return DistributedMPC(linear_model(DT), N, 2, seed000.limits(),
                          seed000.settings(separation_m=R, split=True, max_iterations=1,
                                           terminal_weight=100.0))


def _straight(start: np.ndarray, vel: np.ndarray) -> np.ndarray:
    plan = np.zeros((N, NX))
    plan[:, POS] = start + vel * (np.arange(N)[:, None] + 1.0) * DT
    plan[:, VEL] = vel
    return plan


def test_a_vehicle_solved_alone_keeps_off_the_others_given_plan() -> None:
    states = np.zeros((2, NX))
    states[0, POS], states[1, POS] = [-20.0, 0.3, 10.0], [20.0, -0.3, 10.0]
    target = np.array([[20.0, 0.3, 10.0], [-20.0, -0.3, 10.0]])
    fixed = np.zeros((2, N, NX))
    fixed[1] = _straight(states[1, POS], np.array([-4.0, 0.0, 0.0]))
    mpc = _mpc()
    solve = np.array([True, False])
    dec = mpc.decide(states, N, target, np.zeros((2, 3)))  # (the first: both, no rows)
    dec = mpc.decide_steps(states, N, target, np.zeros((2, 3)), solve=solve, fixed=fixed,
                           t_shift_steps=1, initial=dec.plans)
    while True:
        try:
            next(dec)
        except StopIteration as done:
            out = done.value
            break
    # the other's plan is what was given, untouched; this one's keeps R / 2 off the
    # plane through the midpoint of its linearisation and the given plan, so (the
    # given plan on its own side) it passes it
    np.testing.assert_array_equal(out.plans[1], fixed[1])
    assert out.solves >= 1 and out.fallbacks == []
    assert np.isfinite(out.plans[0]).all()


def test_two_agents_that_split_the_same_plans_come_out_R_apart() -> None:
    """Agent A solves vehicle 0 against B's last plan, agent B vehicle 1 against A's, both
    about the same two last plans (head on): the new plans are R apart at every step past
    the first (the rows start at step 1), though neither saw the other's new one."""
    start = np.array([[-20.0, 0.2, 10.0], [20.0, -0.2, 10.0]])
    target = np.array([[20.0, 0.2, 10.0], [-20.0, -0.2, 10.0]])
    states = np.zeros((2, NX))
    states[:, POS] = start
    states[0, VEL], states[1, VEL] = [3.0, 0.0, 0.0], [-3.0, 0.0, 0.0]
    last = np.stack([_straight(start[0], np.array([3.0, 0.0, 0.0])),
                     _straight(start[1], np.array([-3.0, 0.0, 0.0]))])
    new = []
    for me in (0, 1):
        mpc = _mpc()
        mpc.decide(states, N, target, np.zeros((2, 3)))  # a last decision to start from
        solve = np.arange(2) == me
        gen = mpc.decide_steps(states, N, target, np.zeros((2, 3)), solve=solve,
                               fixed=last, initial=last, t_shift_steps=1)
        while True:
            try:
                next(gen)
            except StopIteration as done:
                new.append(done.value.plans[me][:, POS])
                break
    gap = np.linalg.norm(new[0] - new[1], axis=1)
    # the straight plans would meet: 40 m closed at 6 m/s
    assert float(np.linalg.norm(last[0, :, POS] - last[1, :, POS], axis=1).min()) < 1.0
    assert float(gap.min()) >= R - 1e-3, gap.min()


def test_a_plan_is_sampled_on_the_shared_clock_and_rests_past_its_end() -> None:
    pos = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    vel = np.array([[2.0, 0.0, 0.0]] * 3)
    traj = Trajectory(0.5, pos, vel)
    out = sample(traj, np.array([-1.0, 0.0, 0.25, 0.75, 1.0, 3.0]))
    np.testing.assert_allclose(out[:, 0], [0.0, 0.0, 0.5, 1.5, 2.0, 2.0])
    np.testing.assert_allclose(out[:, 3], [2.0, 2.0, 2.0, 2.0, 0.0, 0.0])
    assert math.isclose(float(out[2, 0]), 0.5)


def test_a_plan_of_another_round_is_kept_R_off_not_split() -> None:
    """A neighbour whose given plan is not of this decision's round (its agent split
    another pair of plans) shares no plane: its row is R about its plan, not R / 2
    about the pair's midpoint."""
    mpc = _mpc()
    plans = np.zeros((2, N, NX))
    plans[0][:, POS] = [0.0, 0.0, 10.0]
    plans[1][:, POS] = [6.0, 0.0, 10.0]
    active = np.ones(2, dtype=bool)
    (split,) = mpc._others(0, plans, active)
    np.testing.assert_allclose(split[0], 0.5 * (plans[0][:, POS] + plans[1][:, POS]))
    assert split[1] == R / 2
    mpc.stale = np.array([False, True])
    (whole,) = mpc._others(0, plans, active)
    np.testing.assert_allclose(whole[0], plans[1][:, POS])
    assert whole[1] == R and len(whole) == 2


def test_a_decision_the_agents_check_refuses_is_not_committed_and_the_last_plan_flies_on(
) -> None:
    """An agent's planner asks, before it commits a decision, whether it keeps clear of
    the neighbours' latest committed plans (``check``): a refused decision is neither
    committed nor published, and the tick goes on following the plan committed before,
    which is what the neighbours planned against."""
    from offboard.domain import FleetState
    from offboard.fleet.core import mission_world
    from offboard.mission import load_mission
    from offboard.planning.dmpc.planner import DmpcPlanner

    mission = load_mission(SEED000)
    world = mission_world(mission)
    n = len(mission.vehicles)
    names = tuple(v.name for v in mission.vehicles)
    planner = DmpcPlanner(mission.planner.params)  # type: ignore[arg-type]
    published: list[tuple[float, np.ndarray]] = []
    checked: list[tuple[float, np.ndarray, str]] = []
    refuse = {2, 3}  # the second and third decisions

    def others(t_s: float, times: np.ndarray, round_t0: float) -> tuple[np.ndarray, np.ndarray]:
        return np.full((n, len(times), 6), np.nan), np.ones(n, dtype=bool)

    def check(t0: float, dt: float, track: np.ndarray) -> str:
        why = "1.00 m from uav2's committed plan (test)" if len(checked) + 1 in refuse else ""
        checked.append((t0, track.copy(), why))
        return why

    planner.bind_agent(0, others, lambda t0, dt, tr: published.append((t0, tr.copy())),
                       check=check)
    slots = mission.final_slots_ned_m()
    pos = slots + np.array([[8.0, 0, 0], [0, -8.0, 0], [0, 0, 8.0]])
    vel = np.zeros((n, 3))
    dt = 0.05
    followed = []
    for k in range(int(6.0 / dt)):
        fleet = FleetState(k * dt, names, pos.copy(), vel.copy(), np.zeros(n),
                           np.ones(n, dtype=bool))
        sp = planner.plan(k * dt, fleet, world)
        followed.append((len(checked), sp.diagnostics["following"], planner._decided_at))
        vel = sp.vel_ned_m_s.copy()
        pos = pos + vel * dt
    assert len(checked) >= 4
    # what was published is exactly what the check passed, in order
    passed = [(t0, tr) for t0, tr, why in checked if not why]
    assert len(published) == len(passed) == planner.decisions
    for (t_pub, tr_pub), (t_ok, tr_ok) in zip(published, passed, strict=True):
        assert t_pub == t_ok
        np.testing.assert_array_equal(tr_pub, tr_ok)
    assert planner.refused == 2
    diag = planner.plan(6.0, FleetState(6.0, names, pos, vel, np.zeros(n),
                                        np.ones(n, dtype=bool)), world).diagnostics
    assert diag["refused"] == 2 and diag["refusal"] == checked[2][2]
    # while the second and third were refused, the first decision's plan was flown on
    first_t0 = checked[0][0]
    during = [(f, at) for c, f, at in followed if 2 <= c <= 3]
    assert during and all(at == first_t0 for _f, at in during)
    assert all(f in ("plan", "plan, decision late") for f, _at in during)


def test_an_agents_check_ages_each_neighbours_plan_by_its_stamp() -> None:
    """``Agent.plan_conflict`` puts the candidate and each neighbour's latest committed
    plan on the agents' shared clock. Both fly +x at 2 m/s on one line, the candidate
    from x = 5 m at 10.5 s: the neighbour's plan, stamped 1.5 s earlier from x = 0.5 m,
    has it 1.5 m behind (under the 2.25 m bound); the same plan stamped at 10.5 s would
    have it 4.5 m behind; a plan that ended before the candidate starts is not checked."""
    from types import SimpleNamespace

    from offboard.agents.agent import Agent, Picture
    from offboard.agents.commit import CommitCheck

    def line(x0: float, n: int) -> Trajectory:
        t = np.arange(n) * 0.1
        pos = np.stack([x0 + 2.0 * t, np.zeros(n), np.full(n, -5.0)], axis=1)
        return Trajectory(0.1, pos, np.tile([2.0, 0.0, 0.0], (n, 1)))

    cand = np.concatenate([line(5.0, 61).pos_ned_m, line(5.0, 61).vel_ned_m_s], axis=1)
    mission = SimpleNamespace(vehicles=[SimpleNamespace(name="uav1"),
                                        SimpleNamespace(name="uav2")])

    def verdict(stamp_s: float, traj: Trajectory) -> str:
        pic = Picture(10.0, 10_000_000_000, 1.0, plans={1: (int(stamp_s * 1e9), traj)})
        me = SimpleNamespace(picture=pic, mission=mission,
                             _commit_check=CommitCheck(2.25, 5.0, 0.0))
        return Agent.plan_conflict(me, 10.5, 0.1, cand)  # type: ignore[arg-type]

    why = verdict(9.0, line(0.5, 61))
    assert why.startswith("1.50 m from uav2's committed plan"), why
    assert verdict(10.5, line(0.5, 61)) == ""
    # ended at 10.0 s, where the candidate will pass (at rest at x = 5 m)
    assert verdict(5.0, line(-5.0, 51)) == ""
