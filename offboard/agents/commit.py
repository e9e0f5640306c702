"""When an agent may commit a new plan: RMADER's delay check on the agents' clock.

An agent flies its *committed* plan, which every neighbour keeps clear of. A new plan
(a candidate) is committed in two steps, as RMADER does it (Kondo et al., "Robust MADER",
2023), so that no two agents ever fly plans that conflict, however late the messages
between them arrive within the network's bound ``max_delay_s``:

1. **Check.** The candidate must keep ``d_min_m`` from everything known of every
   neighbour: its newest committed plan and its newest candidate, over the candidate's
   whole horizon, each evaluated at the same instants of the shared clock
   (:func:`separation`, exact for piecewise linear plans). Before a plan's first
   sample its vehicle is on its previous plan, also checked; after its last, at rest
   there.
2. **Delay check.** The candidate is published (as a prediction) and held for
   ``max_delay_s``. Whatever a neighbour publishes meanwhile, candidate or committed
   plan, was checked against this agent's old plan only, so the candidate is checked
   against it too and dropped on a conflict. After ``max_delay_s`` the candidate is
   committed (and published as a plan). Of two agents that propose at once, the later
   one's window holds the earlier one's candidate, so at least one of them drops its
   own: never both commit plans that conflict.

The candidate must start on the committed plan at least ``max_delay_s`` ahead, so that
the vehicle flies on along its committed plan during the check and then joins the new
one where they meet; and it must end at rest (:func:`ends_at_rest`), so that it can
always be kept when every later candidate is dropped.

A message that is lost is a message that is late by the time until its next copy: an
agent sends its candidate and its committed plan again at every tick, and the bound
``max_delay_s`` must cover the network's delay and the ticks it may lose in a row. A
neighbour whose newest state is later than its committed plan's end, or that has no
plan, is kept clear of by that state and ``v_max_m_s`` (:func:`knowledge_of`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.agents.messages import Trajectory

__all__ = ["TimedPlan", "separation", "ends_at_rest", "CommitCheck", "Decision", "hold",
           "knowledge_of"]

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TimedPlan:
    """A trajectory whose first sample is at ``start_ns`` on the agents' shared clock.

    A plan (committed or candidate) holds its ends: its vehicle is on it, or at rest at
    its last sample until a new plan is committed, which the delay check covers. Known
    only from a state (``reach``), a neighbour may be anywhere it can reach at the
    speed bound from that sample, at any other instant."""

    start_ns: int
    trajectory: Trajectory
    reach: bool = False

    @property
    def end_ns(self) -> int:
        return self.start_ns + int(round(self.trajectory.horizon_s * 1e9))

    def position_at(self, t_ns: Array) -> tuple[Array, Array]:
        """Positions (K, 3) at ``t_ns`` (K,), linear between samples and held at the ends,
        and how far (s, >= 0) each instant lies outside the plan."""
        tr = self.trajectory
        s = (np.asarray(t_ns, dtype=np.float64) - self.start_ns) * 1e-9 / tr.dt_s
        n = len(tr.pos_ned_m)
        if n == 1:
            outside = np.abs(s) * tr.dt_s
            return np.repeat(tr.pos_ned_m, len(s), axis=0), outside
        k = np.clip(np.floor(s), 0, n - 2).astype(np.int64)
        f = np.clip(s - k, 0.0, 1.0)[:, None]
        p = tr.pos_ned_m[k] * (1.0 - f) + tr.pos_ned_m[k + 1] * f
        outside = np.maximum(0.0, -s) * tr.dt_s + np.maximum(0.0, s - (n - 1)) * tr.dt_s
        return p, outside


def _sample_times_ns(plan: TimedPlan) -> Array:
    tr = plan.trajectory
    return plan.start_ns + np.round(np.arange(len(tr.pos_ned_m), dtype=np.float64)
                                    * tr.dt_s * 1e9)


def separation(candidate: TimedPlan, other: TimedPlan, v_max_m_s: float) -> float:
    """The least distance between ``candidate`` and ``other`` from ``candidate``'s start
    on (each at rest at its last sample after its end, so to the later end), less what ``other`` can cover at ``v_max_m_s`` where an instant is outside it, if it
    is known only from a state (:attr:`TimedPlan.reach`).

    Both are piecewise linear, so between consecutive instants of either's samples the
    two move in straight lines and their least distance has a closed form: the minimum
    is exact, not sampled (two vehicles 1 m apart at two samples may pass through each
    other between them)."""
    t_c = _sample_times_ns(candidate)
    t_o = _sample_times_ns(other)
    t = np.union1d(t_c, t_o[t_o > t_c[0]])
    p, _ = candidate.position_at(t)
    q, outside = other.position_at(t)
    r = p - q
    reach = v_max_m_s * outside if other.reach else np.zeros(len(t))
    if len(t) == 1:
        return float(np.linalg.norm(r[0]) - reach[0])
    r0, dr = r[:-1], r[1:] - r[:-1]
    den = np.einsum("ij,ij->i", dr, dr)
    tau = np.where(den > 0.0, -np.einsum("ij,ij->i", r0, dr) / np.where(den > 0.0, den, 1.0),
                   0.0)
    tau = np.clip(tau, 0.0, 1.0)
    closest = np.linalg.norm(r0 + tau[:, None] * dr, axis=1)
    d = closest - np.maximum(reach[:-1], reach[1:])
    return float(d.min())


def ends_at_rest(traj: Trajectory, tol_m_s: float = 1e-3) -> bool:
    return bool(np.linalg.norm(traj.vel_ned_m_s[-1]) <= tol_m_s)


@dataclass(frozen=True)
class Decision:
    """What :meth:`CommitCheck.step` decided: ``committed`` the plan just committed (or
    None); ``dropped`` why a pending candidate was dropped ("" if none was)."""

    committed: TimedPlan | None = None
    dropped: str = ""


class CommitCheck:
    """One agent's candidate and committed plans (see the module's text)."""

    def __init__(self, d_min_m: float, v_max_m_s: float, max_delay_s: float) -> None:
        if d_min_m <= 0.0 or v_max_m_s <= 0.0 or max_delay_s < 0.0:
            raise ValueError("the separation and speed must be positive, the delay "
                             "bound not negative")
        self.d_min_m, self.v_max_m_s = d_min_m, v_max_m_s
        self.max_delay_ns = int(round(max_delay_s * 1e9))
        self.committed: TimedPlan | None = None
        self.pending: TimedPlan | None = None
        self._pending_since_ns = 0
        self.dropped = 0

    def conflict(self, plan: TimedPlan, others: dict[str, TimedPlan]) -> str:
        """Why ``plan`` conflicts with one of ``others`` ("" if it conflicts with none)."""
        for name, other in others.items():
            d = separation(plan, other, self.v_max_m_s)
            if d < self.d_min_m:
                return f"{d:.2f} m from {name}'s committed plan (at least {self.d_min_m:g} m)"
        return ""

    def propose(self, candidate: TimedPlan, others: dict[str, TimedPlan], now_ns: int) -> str:
        """Start the delay check of ``candidate`` against ``others`` (everything known of
        the neighbours: their newest committed plans and candidates, or a state held as a
        one-sample plan): "" if it passes the first check and is now pending (publish
        it), else why not. A pending candidate is replaced."""
        if not ends_at_rest(candidate.trajectory):
            return "the candidate does not end at rest"
        if candidate.start_ns < now_ns + self.max_delay_ns:
            return "the candidate starts before its delay check can end"
        why = self.conflict(candidate, others)
        if why:
            self.dropped += 1
            return why
        self.pending, self._pending_since_ns = candidate, now_ns
        return ""

    def step(self, arrived: dict[str, TimedPlan], now_ns: int) -> Decision:
        """Check the pending candidate against what ``arrived`` since the last step (the
        neighbours' candidates and committed plans); commit it once ``max_delay_s`` has
        passed without a conflict."""
        if self.pending is None:
            return Decision()
        why = self.conflict(self.pending, arrived)
        if why:
            self.pending = None
            self.dropped += 1
            return Decision(dropped=why)
        if now_ns - self._pending_since_ns >= self.max_delay_ns:
            self.committed, self.pending = self.pending, None
            return Decision(committed=self.committed)
        return Decision()


def hold(state_pos_ned_m: Array, stamp_ns: int, horizon_s: float = 0.0) -> TimedPlan:
    """A neighbour known only by its position at ``stamp_ns``: a one-sample plan, which
    :func:`separation` widens by the neighbour's reach at every other instant."""
    p = np.asarray(state_pos_ned_m, dtype=np.float64).reshape(1, 3)
    dt = horizon_s if horizon_s > 0.0 else 1.0
    return TimedPlan(stamp_ns, Trajectory(dt, p, np.zeros((1, 3))), reach=True)



def knowledge_of(plan: TimedPlan | None, state_pos_ned_m: Array | None,
                 state_stamp_ns: int) -> TimedPlan | None:
    """What to keep clear of for one neighbour: its newest committed plan, unless its
    newest state is later than the plan's end (or it has no plan), then that state."""
    if state_pos_ned_m is None:
        return plan
    if plan is None or plan.end_ns < state_stamp_ns:
        return hold(state_pos_ned_m, state_stamp_ns)
    return plan
