"""The boundary between planner and link: nothing a planner returns reaches a vehicle unchecked.

Two parts, each with one job:

* :class:`PlannerRunner` calls ``plan()`` on a worker thread and waits at most the tick
  budget. A late answer is not waited for: the tick goes out on time with the fallback,
  and the late result is discarded when it comes. While a call is still running, later
  ticks get the fallback too (a planner keeps state; it is never called twice at once).
  :class:`InlineRunner` is its counterpart on a clock that stands still while the
  service works (lockstep): the call runs on the fleet's thread, and one that took
  longer than the budget is discarded for the fallback all the same.
* :class:`SetpointGuard` checks every setpoint before it is sent: the right shape,
  finite, within ``v_max``, and within ``max_step_m_s`` of the last one sent to that
  vehicle. A planner that raised, was late, returned non-finite values or exceeded
  ``v_max`` gets the fallback: every vehicle brakes to zero velocity, still in
  offboard, holding its heading. A step larger than the limit is not a fault: the
  setpoint is moved towards the planner's by the limit (a slew limit), and counted.
  After ``max_consecutive`` fallbacks in a row the guard raises :class:`PlannerFault`,
  and the fleet aborts safely.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.planning.base import FleetState, Planner, Setpoints, World

__all__ = ["PlanOutcome", "Runner", "PlannerRunner", "InlineRunner", "GuardResult", "SetpointGuard", "PlannerFault"]

Array = NDArray[np.float64]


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

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=0.5)  # a planner stuck in a call is left behind (daemon)


class _GcPauses:
    """Total time the interpreter spent in garbage collection (perf clock), process-wide."""

    total_s = 0.0
    _start = 0.0
    installed = False

    @classmethod
    def install(cls) -> None:
        if not cls.installed:
            gc.callbacks.append(cls._on_gc)
            cls.installed = True

    @classmethod
    def _on_gc(cls, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            cls._start = time.perf_counter()
        else:
            cls.total_s += time.perf_counter() - cls._start


class InlineRunner(_Calls):
    """Runs ``reset`` and ``plan`` on the caller's thread; for clocks that stand still.

    In lockstep the simulation waits while the service works, so a late call costs no
    vehicle time: waiting for it and then discarding it gives the vehicles the fallback at
    the same vehicle time as a worker thread would, one fallback per late call, without
    a thread handoff on every tick (on a shared machine that handoff costs more than a
    small fleet's plan). The budget is judged on the call's own time, measured on
    ``perf``, less the interpreter's garbage collections during it (the process's
    pauses, not the planner's work: in lockstep they cost the vehicles nothing). A
    planner that never returns stalls the flight with the simulation (Ctrl-C still stops
    it); over a real link the threaded :class:`PlannerRunner` is used.
    """

    def __init__(self, planner: Planner, budget_s: float, perf: Callable[[], float]) -> None:
        self.planner = planner
        self.budget_s = budget_s
        self._perf = perf
        _GcPauses.install()

    def _call(self, fn: Callable[[], Any], budget_s: float) -> tuple[Any, str | None, float]:
        gc0 = _GcPauses.total_s
        t0 = self._perf()
        try:
            result = fn()
        except Exception as exc:  # the planner's bug, reported to the tick
            return None, f"planner raised {type(exc).__name__}: {exc}", self._perf() - t0
        compute_s = max(self._perf() - t0 - (_GcPauses.total_s - gc0), 0.0)
        if compute_s > budget_s:
            return None, f"planner overran its {budget_s * 1e3:.0f} ms budget", compute_s
        return result, None, compute_s

    def close(self) -> None:
        pass


Runner = PlannerRunner | InlineRunner


@dataclass(frozen=True)
class GuardResult:
    """What goes out this tick, and what the guard did to it."""

    vel_ned_m_s: Array  # (N, 3)
    yaw_rad: Array  # (N,)
    fallback: bool
    reason: str  # why the fallback, or ""
    limited: int  # vehicles whose setpoint the step limit moved


@dataclass
class GuardStats:
    ticks: int = 0
    fallbacks: int = 0
    consecutive: int = 0
    limited_ticks: int = 0
    first_fallback: str = ""
    first_fallback_t_s: float = math.nan
    reasons: dict[str, int] = field(default_factory=dict)


class SetpointGuard:
    """Checks setpoints against ``v_max_m_s`` and ``max_step_m_s``; see the module doc."""

    def __init__(self, names: tuple[str, ...], v_max_m_s: float, max_step_m_s: float,
                 max_consecutive: int) -> None:
        self.names = names
        self.n = len(names)
        self.v_max_m_s = v_max_m_s
        self.max_step_m_s = max_step_m_s
        self.max_consecutive = max_consecutive
        self.stats = GuardStats()
        self._last = np.zeros((self.n, 3))
        self._tol = 1e-9 * max(1.0, v_max_m_s)

    def sent(self, vel_ned_m_s: Array) -> None:
        """Tell the guard what went out without it (the zero pre-stream, hold)."""
        self._last = np.array(vel_ned_m_s, dtype=float)

    def _fault(self, outcome: PlanOutcome, active: NDArray[np.bool_]) -> str | None:
        if outcome.setpoints is None:
            return outcome.error or "planner gave no setpoints"
        sp = outcome.setpoints
        vel, yaw = np.asarray(sp.vel_ned_m_s), np.asarray(sp.yaw_rad)
        if vel.shape != (self.n, 3) or yaw.shape != (self.n,):
            return (f"planner returned velocities {vel.shape} and yaws {yaw.shape}, "
                    f"expected ({self.n}, 3) and ({self.n},)")
        bad = active & ~np.all(np.isfinite(vel), axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            return f"planner returned a non-finite velocity for {self.names[i]}: {vel[i].tolist()}"
        bad = active & np.isinf(yaw)
        if bad.any():
            i = int(np.argmax(bad))
            return f"planner returned an infinite yaw for {self.names[i]}"
        speed = np.sqrt(np.einsum("ni,ni->n", vel, vel))
        over = active & (speed > self.v_max_m_s + self._tol)
        if over.any():
            i = int(np.argmax(np.where(over, speed, -1.0)))
            return (f"planner commanded {speed[i]:.2f} m/s to {self.names[i]}, above "
                    f"v_max_m_s = {self.v_max_m_s:g}")
        return None

    def check(self, t_s: float, outcome: PlanOutcome, fleet: FleetState) -> GuardResult:
        """The setpoints to send at ``t_s``. Raises :class:`PlannerFault` after too many
        fallbacks in a row (the fallback of this tick is then not sent; the fleet aborts)."""
        st = self.stats
        st.ticks += 1
        active = np.asarray(fleet.active, dtype=bool)
        reason = self._fault(outcome, active)
        if reason is not None:
            st.fallbacks += 1
            st.consecutive += 1
            key = reason.split(":")[0]
            st.reasons[key] = st.reasons.get(key, 0) + 1
            if not st.first_fallback:
                st.first_fallback, st.first_fallback_t_s = reason, t_s
            if st.consecutive >= self.max_consecutive:
                raise PlannerFault(f"planner fault: {st.consecutive} fallbacks in a row, "
                                   f"the last: {reason}")
            vel = np.zeros((self.n, 3))
            self._last = vel
            return GuardResult(vel, np.full(self.n, np.nan), True, reason, 0)
        st.consecutive = 0
        assert outcome.setpoints is not None
        vel = np.where(active[:, None], np.asarray(outcome.setpoints.vel_ned_m_s, dtype=float),
                       0.0)
        yaw = np.asarray(outcome.setpoints.yaw_rad, dtype=float)
        step = vel - self._last
        size = np.sqrt(np.einsum("ni,ni->n", step, step))
        over = size > self.max_step_m_s + self._tol
        limited = int(np.count_nonzero(over))
        if limited:
            st.limited_ticks += 1
            scale = np.where(over, self.max_step_m_s / np.maximum(size, 1e-300), 1.0)
            vel = self._last + step * scale[:, None]
        self._last = vel
        return GuardResult(vel, yaw, False, "", limited)
