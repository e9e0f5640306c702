"""The delay check (offboard/agents/commit.py): the exact least distance of two piecewise
linear plans, and, on the in-memory network with up to 300 ms of delay and 30 % loss,
two agents that keep proposing random plans never fly committed plans closer than the
separation, judged on what each actually flew. Without the delay check they do."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.agents.bus import LinkModel, MemoryNetwork
from offboard.agents.commit import CommitCheck, TimedPlan, hold, knowledge_of, separation
from offboard.agents.messages import Kind, Trajectory
from offboard.agents.network import AgentNetwork

T0 = 1_767_225_600_000_000_000
S = 1_000_000_000


def _line(p0: tuple[float, float, float], p1: tuple[float, float, float], n: int,
          dt: float = 1.0) -> Trajectory:
    pos = np.linspace(p0, p1, n)
    vel = np.gradient(pos, dt, axis=0)
    vel[-1] = 0.0
    return Trajectory(dt, pos, vel)


def test_the_least_distance_between_samples_is_exact() -> None:
    # crossing at right angles between their only two samples: 7.07 m apart at both,
    # through the same point halfway
    a = TimedPlan(T0, _line((-5, 0, 0), (5, 0, 0), 2))
    b = TimedPlan(T0, _line((0, -5, 0), (0, 5, 0), 2))
    assert separation(a, b, 1.0) == pytest.approx(0.0, abs=1e-12)
    # c's samples between a's; before its first, c is on a plan of its own (checked
    # too), after its last at rest: its ends are held
    c = TimedPlan(T0 + S // 2, _line((0, 3, 0), (0, 1, 0), 2))
    t = np.linspace(0.0, 3.0, 300_001)  # brute force, on a 10 us grid
    pa = np.stack([np.clip(-5 + 10 * t, -5, 5), 0 * t, 0 * t], axis=1)
    pc = np.stack([0 * t, 3 - 2 * np.clip(t - 0.5, 0, 1), 0 * t], axis=1)
    brute = np.linalg.norm(pa - pc, axis=1).min()
    assert separation(a, c, 1.0) == pytest.approx(brute, abs=1e-6)
    # after a's end it is at rest at (5, 0, 0) while c flies on: c's end counts too
    late = TimedPlan(T0 + 2 * S, _line((0, 3, 0), (5, 1, 0), 2))
    assert separation(a, late, 1.0) == pytest.approx(1.0)
    # known from a state only, it may have come 1 m/s closer in the 0.5 s before
    c_state = hold(np.array([0.0, 3.0, 0.0]), T0 + S // 2)
    assert separation(a, c_state, 1.0) == pytest.approx(3.0 - 0.5)


def test_outside_a_plan_the_neighbour_may_be_anywhere_it_can_reach() -> None:
    a = TimedPlan(T0, _line((0, 0, 0), (0, 10, 0), 11))  # 1 m/s east for 10 s
    still = hold(np.array([0.0, 12.0, 0.0]), T0)  # known at T0 only
    # at t = 10 s a is 2 m from where the neighbour was, which it may have left at 0.1 m/s
    assert separation(a, still, 0.1) == pytest.approx(2.0 - 0.1 * 10.0)
    late_state = np.array([50.0, 0.0, 0.0])
    plan = TimedPlan(T0, _line((0, 0, 0), (1, 0, 0), 2))
    assert knowledge_of(plan, late_state, T0 + 5 * S).trajectory.pos_ned_m[0, 0] == 50.0
    assert knowledge_of(plan, late_state, T0) is plan
    assert knowledge_of(None, None, T0) is None


class Agent:
    """An agent that keeps proposing random plans, by the delay check's rules."""

    STEP_S = 0.05
    DT_S = 0.1
    SPEED = 2.0

    def __init__(self, name: str, net: MemoryNetwork, start: tuple[float, float, float],
                 max_delay_s: float, rng: np.random.Generator, clock: list[int]) -> None:
        self.name, self.rng, self.clock = name, rng, clock
        self.net = AgentNetwork(net.join(name), lambda: clock[0])
        self.check = CommitCheck(d_min_m=2.0, v_max_m_s=self.SPEED, max_delay_s=max_delay_s)
        first = TimedPlan(T0, Trajectory(self.DT_S, np.array([start]), np.zeros((1, 3))))
        self.check.committed = first
        self.flown: list[TimedPlan] = [first]  # each committed plan, from its start on
        self.known: dict[str, TimedPlan] = {}
        self.delay_ns = int(max_delay_s * 1e9) + int(2 * self.STEP_S * 1e9)

    def _candidate(self, now: int) -> TimedPlan:
        start_ns = now + self.delay_ns  # a point of the committed plan, after the check
        assert self.check.committed is not None
        p0, _ = self.check.committed.position_at(np.array([float(start_ns)]))
        goal = np.append(self.rng.uniform(-4.0, 4.0, 2), -5.0)  # both in one 8 m square
        n = max(2, int(np.linalg.norm(goal - p0[0]) / self.SPEED / self.DT_S) + 1)
        pos = np.linspace(p0[0], goal, n)
        vel = np.gradient(pos, self.DT_S, axis=0)
        vel[-1] = 0.0
        return TimedPlan(start_ns, Trajectory(self.DT_S, pos, vel))

    def step(self) -> None:
        now = self.clock[0]
        arrived = {}
        for r in self.net.poll():
            if r.header.kind in (Kind.PLAN, Kind.PREDICTION):
                assert isinstance(r.body, Trajectory)
                key = f"{r.header.vehicle}/{'plan' if r.header.kind == Kind.PLAN else 'cand'}"
                arrived[key] = TimedPlan(r.header.stamp_ns, r.body)
        self.known.update(arrived)
        for key in [k for k in self.known if k.endswith("/cand")]:
            plan = self.known.get(key.replace("/cand", "/plan"))
            cand = self.known[key]
            # resolved: its owner has committed it or a later plan, or its check is over
            if (plan is not None and plan.start_ns >= cand.start_ns) or \
                    now > cand.start_ns + self.delay_ns:
                del self.known[key]
        d = self.check.step(arrived, now)
        if d.committed is not None:
            self.flown.append(d.committed)
        if self.check.pending is None and self.rng.random() < 0.3:
            c = self._candidate(now)
            self.check.propose(c, self.known, now)
        # every tick: the committed plan and the candidate again (a lost copy is late)
        assert self.check.committed is not None
        self.net.send_plan(self.check.committed.trajectory, self.check.committed.start_ns)
        if self.check.pending is not None:
            self.net.send_prediction(self.check.pending.trajectory,
                                     self.check.pending.start_ns)

    def position_at(self, t_ns: np.ndarray) -> np.ndarray:
        """Where it flew: each committed plan from its start until the next one's."""
        out = np.zeros((len(t_ns), 3))
        for k, plan in enumerate(self.flown):
            end = self.flown[k + 1].start_ns if k + 1 < len(self.flown) else np.inf
            sel = (t_ns >= (plan.start_ns if k else -np.inf)) & (t_ns < end)
            out[sel] = plan.position_at(t_ns[sel])[0]
        return out


def _fly(seed: int, delay_s: float, loss: float, max_delay_s: float) -> tuple[float, int]:
    """Two agents 3 m apart proposing plans in one 8 m square for 40 s: their least distance as flown (on a
    10 ms grid), and the plans committed."""
    clock = [T0]
    rng = np.random.default_rng(seed)
    net = MemoryNetwork("m", lambda: clock[0],
                        LinkModel(delay_s=delay_s * 0.5, jitter_s=delay_s * 0.5, loss=loss,
                                  seed=seed))
    a = Agent("a", net, (0.0, 0.0, -5.0), max_delay_s, rng, clock)
    b = Agent("b", net, (3.0, 0.0, -5.0), max_delay_s, rng, clock)
    for _ in range(int(40.0 / Agent.STEP_S)):
        clock[0] += int(Agent.STEP_S * 1e9)
        a.step()
        b.step()
    t = T0 + np.arange(0.0, 50.0, 0.01) * 1e9
    d = np.linalg.norm(a.position_at(t) - b.position_at(t), axis=1)
    return float(d.min()), len(a.flown) + len(b.flown)


@pytest.mark.parametrize("delay_s, loss", [(0.0, 0.0), (0.1, 0.0), (0.3, 0.0), (0.3, 0.3)])
def test_committed_plans_keep_apart_under_delay_and_loss(delay_s: float, loss: float) -> None:
    for seed in range(4):
        # every copy is sent again at the next tick (50 ms): under 30 % loss the bound
        # covers ten copies lost in a row (0.3^10, 6e-6)
        bound = delay_s + (0.5 if loss else 0.0)
        least, commits = _fly(seed, delay_s, loss, max_delay_s=bound)
        assert least >= 2.0 - 1e-9, (seed, least)
        assert commits >= 10, commits  # they moved: the check does not freeze them


def test_without_the_delay_check_late_plans_collide() -> None:
    worst = min(_fly(seed, 0.3, 0.0, max_delay_s=0.0)[0] for seed in range(4))
    assert worst < 2.0, worst
