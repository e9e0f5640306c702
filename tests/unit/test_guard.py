"""The guard between planner and link: what a planner returns is checked before it is sent."""

from __future__ import annotations

import gc
import math
import threading
import time

import numpy as np
import pytest

from offboard.domain import FleetState, Setpoints
from offboard.safety.guard import SetpointGuard
from offboard.safety.runner import InlineRunner, PlannerFault, PlannerRunner, PlanOutcome

NAMES = ("a", "b", "c")


def fleet(active: tuple[bool, ...] = (True, True, True)) -> FleetState:
    n = len(active)
    return FleetState(0.0, NAMES[:n], np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n),
                      np.array(active))


def outcome(vel: list[list[float]], yaw: list[float] | None = None) -> PlanOutcome:
    v = np.array(vel, dtype=float)
    return PlanOutcome(Setpoints(v, np.full(len(v), math.nan) if yaw is None
                                 else np.array(yaw)), None, 1e-4)


def guard(max_step: float = 10.0, max_consecutive: int = 3) -> SetpointGuard:
    return SetpointGuard(NAMES, v_max_m_s=4.0, max_step_m_s=max_step,
                         max_consecutive=max_consecutive)


def test_a_good_setpoint_goes_out_unchanged() -> None:
    g = guard()
    r = g.check(0.0, outcome([[1.0, 2.0, 0.5], [0.0, 0.0, 0.0], [-3.0, 0.0, 1.0]]), fleet())
    assert not r.fallback and r.limited == 0
    np.testing.assert_array_equal(r.vel_ned_m_s, [[1.0, 2.0, 0.5], [0, 0, 0], [-3.0, 0.0, 1.0]])


@pytest.mark.parametrize("vel,words", [
    ([[1.0, 0.0, 0.0], [math.nan, 0.0, 0.0], [0.0, 0.0, 0.0]], "non-finite velocity for b"),
    ([[1.0, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, 0.0]], "non-finite velocity for b"),
    ([[3.0, 3.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], "4.24 m/s to a, above v_max"),
])
def test_non_finite_or_too_fast_setpoints_get_the_brake_fallback(vel: list[list[float]],
                                                                 words: str) -> None:
    g = guard()
    r = g.check(1.0, outcome(vel), fleet())
    assert r.fallback and words in r.reason
    np.testing.assert_array_equal(r.vel_ned_m_s, np.zeros((3, 3)))  # brake, in offboard
    assert np.all(np.isnan(r.yaw_rad))  # hold heading
    assert g.stats.fallbacks == 1 and g.stats.first_fallback_t_s == 1.0


def test_an_inactive_vehicle_is_not_judged_and_gets_zero() -> None:
    g = guard()
    r = g.check(0.0, outcome([[1.0, 0.0, 0.0], [math.nan, 9.0, 0.0], [0.0, 0.0, 0.0]]),
                fleet((True, False, True)))
    assert not r.fallback
    np.testing.assert_array_equal(r.vel_ned_m_s[1], [0.0, 0.0, 0.0])


def test_wrong_shapes_and_missing_setpoints_fall_back_naming_the_cause() -> None:
    g = guard()
    assert "expected (3, 3)" in g.check(0.0, outcome([[0.0, 0.0, 0.0]]), fleet()).reason
    late = PlanOutcome(None, "planner overran its 20 ms budget", math.nan)
    assert g.check(0.0, late, fleet()).reason == "planner overran its 20 ms budget"


def test_a_step_beyond_the_limit_is_slew_limited_not_a_fault() -> None:
    g = guard(max_step=1.0)
    r = g.check(0.0, outcome([[3.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.0]]), fleet())
    assert not r.fallback and r.limited == 1
    np.testing.assert_allclose(r.vel_ned_m_s[0], [1.0, 0.0, 0.0])  # moved by the limit
    np.testing.assert_allclose(r.vel_ned_m_s[1], [0.0, 0.5, 0.0])  # within it: as asked
    r = g.check(0.04, outcome([[3.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.0]]), fleet())
    np.testing.assert_allclose(r.vel_ned_m_s[0], [2.0, 0.0, 0.0])  # from what was sent


def test_consecutive_fallbacks_abort_and_a_good_tick_resets_the_count() -> None:
    g = guard(max_consecutive=3)
    bad = outcome([[math.nan, 0.0, 0.0]] * 3)
    good = outcome([[0.0, 0.0, 0.0]] * 3)
    g.check(0.0, bad, fleet())
    g.check(0.1, bad, fleet())
    g.check(0.2, good, fleet())
    g.check(0.3, bad, fleet())
    g.check(0.4, bad, fleet())
    with pytest.raises(PlannerFault, match="3 fallbacks in a row, the last: planner returned a "
                                           "non-finite velocity for a"):
        g.check(0.5, bad, fleet())
    assert g.stats.fallbacks == 5


class Planner:
    name = "test"

    def __init__(self, fn):  # type: ignore[no-untyped-def]
        self.fn = fn
        self.calls = 0

    def reset(self, fleet, world) -> None:  # type: ignore[no-untyped-def]
        pass

    def plan(self, t_s, fleet, world):  # type: ignore[no-untyped-def]
        self.calls += 1
        return self.fn(t_s)


def test_the_runner_returns_the_planners_setpoints_and_its_exceptions() -> None:
    sp = Setpoints(np.zeros((3, 3)), np.zeros(3), {"iterations": 4})
    r = PlannerRunner(Planner(lambda t: sp if t < 1.0 else 1 / 0), 0.5, time.perf_counter)
    try:
        ok = r.plan(0.0, fleet(), None)  # type: ignore[arg-type]
        assert ok.setpoints is sp and ok.error is None and ok.compute_s >= 0.0
        bad = r.plan(2.0, fleet(), None)  # type: ignore[arg-type]
        assert bad.setpoints is None
        assert bad.error == "planner raised ZeroDivisionError: division by zero"
        wrong = PlannerRunner(Planner(lambda t: "nope"), 0.5, time.perf_counter)
        assert "returned str, not Setpoints" in (wrong.plan(0.0, fleet(), None).error or "")  # type: ignore[arg-type]
        wrong.close()
    finally:
        r.close()


def test_a_late_planner_is_not_waited_for_and_its_answer_is_discarded() -> None:
    release = threading.Event()
    sp = Setpoints(np.zeros((3, 3)), np.zeros(3))

    def slow(t: float) -> Setpoints:
        if t == 0.0:
            release.wait(30.0)  # this call outlives its budget, by far
        return sp

    planner = Planner(slow)
    r = PlannerRunner(planner, 0.05, time.perf_counter)
    try:
        t0 = time.perf_counter()
        late = r.plan(0.0, fleet(), None)  # type: ignore[arg-type]
        waited = time.perf_counter() - t0
        assert late.setpoints is None and "overran its 50 ms budget" in (late.error or "")
        # the budget, not the planner (30 s), decided when the tick went on; with room
        # for a loaded machine's thread scheduling
        assert waited < 10.0
        busy = r.plan(0.04, fleet(), None)  # type: ignore[arg-type]
        assert busy.setpoints is None and "still running" in (busy.error or "")
        assert planner.calls == 1  # never called twice at once
        release.set()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # once it has returned, the next tick plans again
            again = r.plan(0.08, fleet(), None)  # type: ignore[arg-type]
            if again.setpoints is not None:
                break
            time.sleep(0.01)
        assert again.setpoints is sp and planner.calls == 2  # the late answer was dropped
    finally:
        release.set()
        r.close()


def test_on_a_clock_that_waits_a_late_call_is_used_and_counted() -> None:
    """In lockstep the simulation stands still while the service works: the budget, in
    vehicle time, is never overrun, so a call that took longer than it on the machine's
    clock is used all the same (the flight does not depend on the machine's load), and
    counted."""
    sp = Setpoints(np.zeros((3, 3)), np.zeros(3))
    planner = Planner(lambda t: (time.sleep(0.12), sp)[1] if t == 0.0 else sp)
    r = InlineRunner(planner, 0.05, time.perf_counter)
    late = r.plan(0.0, fleet(), None)  # type: ignore[arg-type]
    assert late.setpoints is sp and late.error is None
    assert late.compute_s >= 0.12 and r.over_budget == 1
    nxt = r.plan(0.04, fleet(), None)  # type: ignore[arg-type]
    assert nxt.setpoints is sp and planner.calls == 2 and r.over_budget == 1
    r.close()


def test_on_a_clock_that_waits_an_enforced_budget_makes_one_late_call_one_fallback() -> None:
    """``enforce=True``: the budget is judged on the machine's clock; a late call is
    discarded for the fallback, and the next tick plans again."""
    sp = Setpoints(np.zeros((3, 3)), np.zeros(3))
    planner = Planner(lambda t: (time.sleep(0.12), sp)[1] if t == 0.0 else sp)
    r = InlineRunner(planner, 0.05, time.perf_counter, enforce=True)
    late = r.plan(0.0, fleet(), None)  # type: ignore[arg-type]
    assert late.setpoints is None and "overran its 50 ms budget" in (late.error or "")
    assert late.compute_s >= 0.12 and r.over_budget == 1
    nxt = r.plan(0.04, fleet(), None)  # type: ignore[arg-type]
    assert nxt.setpoints is sp and planner.calls == 2
    r.close()


def test_inline_runner_does_not_count_the_interpreters_garbage_collection() -> None:
    """A full collection during the call (here forced, over cyclic garbage that takes
    longer than the budget to collect) is the process's pause, not the planner's work."""
    sp = Setpoints(np.zeros((3, 3)), np.zeros(3))

    def collects(t: float) -> Setpoints:
        t0 = time.perf_counter()
        gc.collect()
        assert time.perf_counter() - t0 > 0.005  # the collection alone overran the budget
        return sp

    gc.disable()  # the garbage waits for the collection in the call
    try:
        for _ in range(300_000):
            a: list[object] = []
            a.append(a)
        del a
        r = InlineRunner(Planner(collects), 0.005, time.perf_counter, enforce=True)
        out = r.plan(0.0, fleet(), None)  # type: ignore[arg-type]
    finally:
        gc.enable()
    assert out.setpoints is sp and out.error is None, out.error
    assert r.over_budget == 0
    r.close()


def test_inline_runner_reports_what_the_planner_raised_and_lets_ctrl_c_through() -> None:
    def boom(t: float) -> Setpoints:
        raise ValueError("bad matrix")

    r = InlineRunner(Planner(boom), 0.05, time.perf_counter)
    out = r.plan(0.0, fleet(), None)  # type: ignore[arg-type]
    assert out.setpoints is None and out.error == "planner raised ValueError: bad matrix"

    def interrupted(t: float) -> Setpoints:
        raise KeyboardInterrupt

    r = InlineRunner(Planner(interrupted), 0.05, time.perf_counter)
    with pytest.raises(KeyboardInterrupt):
        r.plan(0.0, fleet(), None)  # type: ignore[arg-type]
    wrong = InlineRunner(Planner(lambda t: "fast"), 0.05, time.perf_counter)  # type: ignore[arg-type,return-value]
    assert "not Setpoints" in (wrong.plan(0.0, fleet(), None).error or "")  # type: ignore[arg-type]


def test_closing_the_inline_runners_removes_their_garbage_collection_hook() -> None:
    before = list(gc.callbacks)  # (an open runner of another test may have the hook in)
    planner = Planner(lambda t: Setpoints(np.zeros((3, 3)), np.zeros(3)))
    a = InlineRunner(planner, 0.5, time.perf_counter)
    b = InlineRunner(planner, 0.5, time.perf_counter)
    hooks = [cb for cb in gc.callbacks if cb not in before or before.count(cb)]
    assert len(gc.callbacks) - len(before) in (0, 1) and len(hooks) >= 1  # one hook at most
    a.close()
    a.close()  # twice is once
    assert len(gc.callbacks) >= len(before)  # b still counts the pauses
    b.close()
    assert gc.callbacks == before


def test_closing_the_runner_ends_its_thread_after_the_call_it_is_in() -> None:
    release = threading.Event()

    def slow(t: float) -> Setpoints:
        release.wait(5.0)
        return Setpoints(np.zeros((3, 3)), np.zeros(3))

    r = PlannerRunner(Planner(slow), 0.05, time.perf_counter)
    assert "overran" in (r.plan(0.0, fleet(), None).error or "")  # type: ignore[arg-type]
    threading.Timer(0.8, release.set).start()  # the call ends 0.8 s from now
    assert r.close() is None  # waited for it, and the thread is gone
    assert not r._thread.is_alive()


def test_a_runner_whose_planner_never_returns_says_so_when_closed() -> None:
    release = threading.Event()
    r = PlannerRunner(Planner(lambda t: release.wait(30.0)), 0.05, time.perf_counter)
    try:
        r.plan(0.0, fleet(), None)  # type: ignore[arg-type]
        left = r.close(wait_s=0.2)
        assert left is not None and "still in a call" in left
    finally:
        release.set()
