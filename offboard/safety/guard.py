"""The guard: every setpoint a planner returns is checked before anything else sees it.

:class:`SetpointGuard` checks every setpoint: the right shape, finite, within ``v_max``,
and within ``max_step_m_s`` of the last one sent to that vehicle. A planner that raised,
was late (see :mod:`offboard.safety.runner`), returned non-finite values or exceeded
``v_max`` gets the fallback: every vehicle brakes to zero velocity, still in offboard,
holding its heading. A step larger than the limit is not a fault: the setpoint is moved
towards the planner's by the limit (a slew limit), and counted. After
``max_consecutive`` fallbacks in a row the guard raises :class:`PlannerFault`, and the
fleet aborts safely.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from offboard.domain import FleetState
from offboard.safety.runner import PlannerFault, PlanOutcome

__all__ = ["GuardResult", "GuardStats", "SetpointGuard"]

Array = NDArray[np.float64]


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
