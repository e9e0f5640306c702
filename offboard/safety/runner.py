"""Running a planner within its budget: nothing a planner does can hold up a tick.

:class:`PlannerRunner` calls ``plan()`` on a worker thread and waits at most the tick
budget. A late answer is not waited for: the tick goes out on time with the guard's
fallback, and the late result is discarded when it comes. While a call is still running,
later ticks get the fallback too (a planner keeps state; it is never called twice at
once). :class:`InlineRunner` is its counterpart on a clock that stands still while the
service works (lockstep): the call runs on the fleet's thread. There the budget is judged
in vehicle time, in which a call takes none (the simulation waits for it), so no call
overruns and a flight does not depend on the machine's load; the call's own time is
measured on the machine's clock and counted against the budget (``over_budget``), as
``offboard evaluate`` counts ``ticks_over_budget``. ``enforce=True`` judges it on the
machine's clock instead: a call longer than the budget is discarded for the fallback, as
in real time.

**A planner that decides off the tick** (the dmpc planner: its decisions take longer than
a tick, and are computed beside it while ``plan()`` follows the last one) may define
three methods, each optional, which the runners call:

* ``bind_clock(lockstep: bool)``, once, when the runner is made: True from
  :class:`InlineRunner` (vehicle time stands still while the service works: lockstep,
  an evaluation), False from :class:`PlannerRunner` (real time). This is how such a
  planner knows which clock it runs on; one that no runner told (a replay, a test
  calling ``plan()`` itself) takes it for a clock that stands still.
* ``await_due(t_s)``: :class:`InlineRunner` calls it before each ``plan(t_s, ...)``,
  outside the call's budget, so that the harness waits for a decision at the vehicle
  time it is due and the flight stays deterministic. :class:`PlannerRunner` never does:
  in real time a decision that is late is the planner's to handle without waiting.
* ``close()``: the runner's ``close`` calls it (a worker process ends with the flight).
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from offboard.domain import FleetState, Setpoints, World
from offboard.planning.base import Planner

__all__ = ["PlanOutcome", "Runner", "PlannerRunner", "InlineRunner", "PlannerFault"]


def _bind_clock(planner: Planner, lockstep: bool) -> None:
    bind = getattr(planner, "bind_clock", None)
    if callable(bind):
        bind(lockstep)


def _close_planner(planner: Planner) -> None:
    close = getattr(planner, "close", None)
    if callable(close):
        close()


class PlannerFault(RuntimeError):
    """The planner failed too many ticks in a row; the message names the last failure."""


@dataclass(frozen=True)
class PlanOutcome:
    """A planner call: its setpoints, or why there are none; ``compute_s`` is its own time."""

    setpoints: Setpoints | None
    error: str | None
    compute_s: float


class _Job:
    __slots__ = ("fn", "done", "result", "error", "compute_s")

    def __init__(self, fn: Callable[[], Any]) -> None:
        self.fn = fn
        self.done = threading.Event()
        self.result: Any = None
        self.error: BaseException | None = None
        self.compute_s = math.nan


class _Calls:
    """``reset`` and ``plan`` of a runner, on its ``_call(fn, budget_s) -> (result,
    error, compute_s)``."""

    planner: Planner
    budget_s: float

    def _call(self, fn: Callable[[], Any], budget_s: float) -> tuple[Any, str | None, float]:
        raise NotImplementedError

    def reset(self, fleet: FleetState, world: World, budget_s: float = 5.0) -> str | None:
        """Call ``planner.reset``; returns why it failed, or None."""
        _, error, _ = self._call(lambda: self.planner.reset(fleet, world), budget_s)
        return error

    def plan(self, t_s: float, fleet: FleetState, world: World) -> PlanOutcome:
        result, error, compute_s = self._call(lambda: self.planner.plan(t_s, fleet, world),
                                              self.budget_s)
        if error is None and not isinstance(result, Setpoints):
            error = f"planner returned {type(result).__name__}, not Setpoints"
            result = None
        return PlanOutcome(result, error, compute_s)


class PlannerRunner(_Calls):
    """Runs a planner's ``reset`` and ``plan`` on one worker thread, with a budget.

    ``perf`` is the clock the budget is measured on (seconds). The thread is a daemon:
    a planner that never returns cannot keep the process alive after the fleet landed.
    """

    def __init__(self, planner: Planner, budget_s: float, perf: Callable[[], float]) -> None:
        self.planner = planner
        self.budget_s = budget_s
        self._perf = perf
        self._cv = threading.Condition()
        self._next: _Job | None = None
        self._busy: _Job | None = None  # a late call still running
        self._closed = False
        _bind_clock(planner, lockstep=False)
        self._thread = threading.Thread(target=self._work, name="offboard-planner", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            with self._cv:
                while self._next is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                job, self._next = self._next, None
            assert job is not None
            t0 = self._perf()
            try:
                job.result = job.fn()
            except BaseException as exc:  # the planner's bug, reported to the tick
                job.error = exc
            job.compute_s = self._perf() - t0
            job.done.set()

    def _call(self, fn: Callable[[], Any], budget_s: float) -> tuple[Any, str | None, float]:
        busy = self._busy
        if busy is not None:
            if not busy.done.is_set():
                return None, (f"planner still running a call that overran its "
                              f"{budget_s * 1e3:.0f} ms budget"), math.nan
            self._busy = None  # the late answer is discarded
        job = _Job(fn)
        with self._cv:
            if self._closed:
                return None, "planner runner is closed", math.nan
            self._next = job
            self._cv.notify()
        if not job.done.wait(budget_s):
            self._busy = job
            return None, f"planner overran its {budget_s * 1e3:.0f} ms budget", math.nan
        if job.error is not None:
            e = job.error
            return None, f"planner raised {type(e).__name__}: {e}", job.compute_s
        return job.result, None, job.compute_s

    def close(self, wait_s: float = 10.0) -> str | None:
        """Stop the worker: it ends after the call it is in, which is waited for up to
        ``wait_s``. Returns None once it has ended, else what is left running (a planner
        stuck in a call cannot be stopped from outside; the daemon thread then ends
        with the process), for the caller to report."""
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=wait_s)
        _close_planner(self.planner)
        if self._thread.is_alive():
            return (f"the planner's thread is still in a call {wait_s:.0f} s after the "
                    f"flight ended; it is left to end with the process")
        return None


class _GcPauses:
    """Total time the interpreter spent in garbage collection (perf clock), process-wide,
    while at least one runner that asked for it is open: the hook is in ``gc.callbacks``
    from the first :meth:`install` to the last :meth:`uninstall`."""

    total_s = 0.0
    _start = 0.0
    users = 0

    @classmethod
    def install(cls) -> None:
        if cls.users == 0:
            gc.callbacks.append(cls._on_gc)
        cls.users += 1

    @classmethod
    def uninstall(cls) -> None:
        cls.users -= 1
        if cls.users == 0:
            gc.callbacks.remove(cls._on_gc)

    @classmethod
    def _on_gc(cls, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            cls._start = time.perf_counter()
        else:
            cls.total_s += time.perf_counter() - cls._start


class InlineRunner(_Calls):
    """Runs ``reset`` and ``plan`` on the caller's thread; for clocks that stand still.

    In lockstep the simulation waits while the service works, so a call costs no vehicle
    time, and the tick budget, judged in vehicle time, is never overrun: each call's
    answer is used, and a lockstep flight is the same on an idle machine and a loaded
    one. The call's own time is measured on ``perf``, less the interpreter's garbage
    collections during it (the process's pauses, not the planner's work), and the calls
    longer than the budget are counted in :attr:`over_budget`: what the planner would
    have overrun in real time.

    With ``enforce=True`` the budget is judged on that measured time instead: a late call
    is waited for and then discarded for the fallback, at the same vehicle time as a
    worker thread would give it, one fallback per late call, without a thread handoff on
    every tick (on a shared machine that handoff costs more than a small fleet's plan).
    A planner that never returns stalls the flight with the simulation (Ctrl-C still
    stops it); over a real link the threaded :class:`PlannerRunner` is used.
    """

    def __init__(self, planner: Planner, budget_s: float, perf: Callable[[], float],
                 enforce: bool = False) -> None:
        self.planner = planner
        self.budget_s = budget_s
        self.enforce = enforce
        #: calls whose measured time was over the budget (discarded only with ``enforce``)
        self.over_budget = 0
        self._perf = perf
        _GcPauses.install()
        self._closed = False
        _bind_clock(planner, lockstep=True)
        self._await_due = getattr(planner, "await_due", None)

    def plan(self, t_s: float, fleet: FleetState, world: World) -> PlanOutcome:
        """As :meth:`_Calls.plan`, after the planner's ``await_due(t_s)`` (if it has one),
        which the budget does not count: what is due by now is waited for, in lockstep,
        as the simulation waits for the service."""
        if callable(self._await_due):
            try:
                self._await_due(t_s)
            except Exception as exc:  # the planner's bug, reported to the tick
                return PlanOutcome(None, f"planner raised {type(exc).__name__}: {exc}",
                                   math.nan)
        return super().plan(t_s, fleet, world)

    def _call(self, fn: Callable[[], Any], budget_s: float) -> tuple[Any, str | None, float]:
        gc0 = _GcPauses.total_s
        t0 = self._perf()
        try:
            result = fn()
        except Exception as exc:  # the planner's bug, reported to the tick
            return None, f"planner raised {type(exc).__name__}: {exc}", self._perf() - t0
        compute_s = max(self._perf() - t0 - (_GcPauses.total_s - gc0), 0.0)
        if compute_s > budget_s:
            self.over_budget += 1
            if self.enforce:
                return None, f"planner overran its {budget_s * 1e3:.0f} ms budget", compute_s
        return result, None, compute_s

    def close(self) -> str | None:
        """Remove the garbage-collection hook (once) and close the planner; None (nothing
        runs beside the caller)."""
        if not self._closed:
            self._closed = True
            _GcPauses.uninstall()
        _close_planner(self.planner)
        return None


Runner = PlannerRunner | InlineRunner


