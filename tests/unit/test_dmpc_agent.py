"""The distributed MPC decided by agents: each solves its own vehicle against the others'
given plans (``solve`` / ``fixed``), and two agents that split the same pair of plans
come out R apart, as the Jacobi iteration does in one process."""

from __future__ import annotations

import math

import numpy as np

from offboard.agents.agent import sample
from offboard.agents.messages import Trajectory
from offboard.planning.dmpc import seed000
from offboard.planning.dmpc.model import NX, POS, VEL, linear_model
from offboard.planning.dmpc.nash import DistributedMPC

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
