"""The dmpc planner's decisions: where each starts, where each vehicle goes, and the
fleet's Nash decision (:mod:`offboard.planning.dmpc.nash`), computed whole.

A :class:`DecisionEngine` is built from a :class:`Setup` at the planner's reset and
answers one :class:`Request` at a time with a :class:`Result`. It keeps what the next
decision starts from (the last plan it made, the references' clocks, OSQP's warm
starts), and nothing of the tick: it runs in the planner's own process (lockstep) or
in a worker process beside the tick (:mod:`offboard.planning.dmpc.worker`), the same
code with the same inputs, so both give the same plans.

A request is asked for at vehicle time ``t_s`` and takes over at ``t0`` (one decision
interval later): it plans from the flown plan's state at ``t0`` (a nominal MPC: the
model's picture of its own input chain, which telemetry does not give). A vehicle
further than ``state_reset_m`` from its plan at ``t_s`` starts from its telemetry
position, one whose velocity is off by more than ``state_reset_m_s``, level from
telemetry's velocity (each carried to ``t0`` by the plan's own change); a start
velocity is brought within the plans' speed polygon and climb limits. A ``fresh``
request (the first, or one after the planner dropped a decision that came too late)
starts from telemetry.

Each vehicle's reference runs from where it was at mission start through its route
with a trapezoidal speed profile, scaled so that every vehicle arrives at once, and on
in time at most ``lead_s`` ahead of its own vehicle; it waits, but never runs back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.planning.dmpc.model import NX, POS, VEL, linear_model
from offboard.planning.dmpc.nash import Decision, DistributedMPC, NashSettings
from offboard.planning.dmpc.params import Derived, DmpcParams, G
from offboard.planning.dmpc.qp import QpLimits

__all__ = ["Setup", "Request", "Result", "DecisionEngine", "Reference", "ned_to_model",
           "model_to_ned"]

Array = NDArray[np.float64]
_FLIP = np.array([1.0, 1.0, -1.0])  # NED <-> (north, east, up)


def ned_to_model(v: Array) -> Array:
    return np.asarray(v, dtype=float) * _FLIP


def model_to_ned(v: Array) -> Array:
    return np.asarray(v, dtype=float) * _FLIP


class Reference:
    """A polyline flown from rest to rest: ``scale`` times a trapezoidal speed profile
    (accelerate at ``accel``, cruise at ``speed``, brake at ``accel``) over the longest
    route's length ``L_max``, so that every vehicle's reference arrives at once."""

    def __init__(self, pts: Array, speed: float, accel: float, L_max: float) -> None:
        self.pts = np.asarray(pts, dtype=float)
        seg = np.linalg.norm(np.diff(self.pts, axis=0), axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.cum[-1])
        L = max(float(L_max), 1e-9)
        self.scale = self.length / L
        # the profile over L: triangular if L is too short to reach the speed
        v = min(speed, math.sqrt(accel * L))
        self._v, self._a, self._L = v, accel, L
        self._t1 = v / accel  # end of the acceleration
        self._T = self._t1 + (L - v * v / accel) / v + self._t1  # arrival

    def _s(self, t: float) -> tuple[float, float]:
        """Distance along L and speed at time t."""
        v, a, t1, T = self._v, self._a, self._t1, self._T
        t = min(max(t, 0.0), T)
        if t <= t1:
            return 0.5 * a * t * t, a * t
        if t >= T - t1:
            r = T - t
            return self._L - 0.5 * a * r * r, a * r
        return 0.5 * a * t1 * t1 + v * (t - t1), v

    def at(self, t: float) -> tuple[Array, Array]:
        """The reference's position and velocity at time ``t``."""
        s, sd = self._s(t)
        s, sd = s * self.scale, sd * self.scale
        if self.length <= 1e-9:
            return self.pts[-1].copy(), np.zeros(3)
        s = min(s, self.length)
        k = int(np.searchsorted(self.cum, s, side="right")) - 1
        k = min(max(k, 0), len(self.pts) - 2)
        d = self.pts[k + 1] - self.pts[k]
        n = float(np.linalg.norm(d))
        u = d / n if n > 1e-9 else np.zeros(3)
        return self.pts[k] + u * (s - self.cum[k]), u * sd

    def arrival_s(self) -> float:
        return self._T

    def time_at(self, dist: float) -> float:
        """The time at which the reference is ``dist`` (m) along its route."""
        if self.scale <= 1e-12:
            return 0.0
        target = min(max(dist / self.scale, 0.0), self._L)
        lo, hi = 0.0, self._T
        for _ in range(40):  # s(t) is monotone: bisection
            mid = 0.5 * (lo + hi)
            if self._s(mid)[0] < target:
                lo = mid
            else:
                hi = mid
        return hi

    def progress(self, p: Array) -> float:
        """How far along (m) the point of the polyline nearest to ``p`` lies."""
        best, at = math.inf, 0.0
        for k in range(len(self.pts) - 1):
            a, b = self.pts[k], self.pts[k + 1]
            d = b - a
            L2 = float(d @ d)
            f = 0.0 if L2 < 1e-12 else min(max(float((p - a) @ d) / L2, 0.0), 1.0)
            dist = float(np.linalg.norm(a + d * f - p))
            if dist < best:
                best, at = dist, float(self.cum[k]) + f * math.sqrt(L2)
        return at


@dataclass(frozen=True)
class Setup:
    """What the engine is built with, once, at the planner's reset."""

    params: DmpcParams
    derived: Derived
    t_s: float  # mission start (vehicle time)
    routes: tuple[Array, ...]  # each vehicle's route (K, 3) NED, from where it started
    v_max_m_s: float
    d_safe_vehicle_m: float
    d_safe_obstacle_m: float


@dataclass(frozen=True)
class Request:
    """A decision asked for at ``t_s``, to take over at ``t0``, from the fleet then."""

    seq: int
    t_s: float
    t0: float
    pos_ned_m: Array  # (V, 3)
    vel_ned_m_s: Array  # (V, 3)
    active: NDArray[np.bool_]  # (V,)
    # each obstacle: centre (3,) NED, velocity (3,), the distance to keep from its centre
    # (or axis), a column
    obstacles: tuple[tuple[Array, Array, float, bool], ...]
    floors_up_m: Array  # (V,) each plan's altitude floor, up
    fresh: bool  # start from telemetry, not from the last plan
    # when the planner flies the last plan from: its t0, or, for a fresh plan that came
    # late, when it came (NaN: no plan)
    plan_t0_s: float = math.nan
    # an agent's decision: the one vehicle solved (-1: the whole fleet) and the others'
    # plans as their agents last gave them, (V, N, 6) NED position and velocity at this
    # decision's steps t0 + (k + 1) dt (NaN: none known; that vehicle is left out)
    only: int = -1
    others_ned: Array | None = None
    others_stale: NDArray[np.bool_] | None = None  # (V,) a plan not of this round's


@dataclass
class Result:
    """A decision: each vehicle's plan from ``t0``, in steps of ``dt_s``, with its figures."""

    seq: int
    t0: float
    track_ned: Array  # (V, N + 1, 6): position and velocity, NED, the start first
    iterations: int = 0
    converged: bool = False
    solve_ms: float = 0.0
    osqp_ms: float = 0.0
    cost: float = 0.0
    status: str = "solved"
    fallbacks: list[str] = field(default_factory=list)
    resets: int = 0
    error: str = ""  # the engine failed: why (the planner raises it)


class DecisionEngine:
    """Decisions of one fleet, one at a time (see the module's docstring)."""

    def __init__(self, setup: Setup) -> None:
        prm, der = setup.params, setup.derived
        self.setup = setup
        self.n = der.steps
        self.v_max = setup.v_max_m_s
        tilt = min(prm.accel_max_m_s2 / G, math.radians(60.0))
        self.limits_v = (der.plan_speed_m_s, -prm.descent_max_m_s, prm.climb_max_m_s)
        limits = QpLimits(der.plan_speed_m_s, prm.polygon_sides, (tilt, tilt, math.pi),
                          (G - prm.vertical_accel_max_m_s2, G + prm.vertical_accel_max_m_s2),
                          (prm.rate_accel_max_rad_s2,) * 3,
                          (-prm.descent_max_m_s, prm.climb_max_m_s))
        settings = NashSettings(
            separation_m=float(setup.d_safe_vehicle_m) + prm.separation_margin_m,
            max_iterations=der.max_iterations,
            tol_m=prm.tol_m, tol_cost_rel=prm.tol_cost_rel, scheme=prm.scheme,
            comm_range_m=prm.comm_range_m, max_neighbours=der.max_neighbours,
            max_obstacles=prm.max_obstacles,
            input_weights=tuple(prm.input_weights),  # type: ignore[arg-type]
            eps=der.eps, osqp_max_iter=der.osqp_max_iter,
            accept_residual=prm.accept_residual, start_from_last=True,
            tracking_weights=(prm.position_weight, prm.velocity_weight),
            energy_about_hover=prm.energy_about_hover, split=prm.separation == "split",
            give_way_rad=math.radians(prm.give_way_deg), terminal_weight=prm.terminal_weight,
            slack_weight=prm.slack_weight,
            separation_from_step=prm.separation_from_step,
            formulation=prm.formulation, qp_solver=prm.qp_solver)
        V = len(setup.routes)
        self.mpc = DistributedMPC(linear_model(prm.dt_s, G), self.n, V, limits, settings)
        lengths = [float(np.linalg.norm(np.diff(r, axis=0), axis=1).sum())
                   for r in setup.routes]
        L_max = max(lengths) if lengths else 0.0
        self.refs = [Reference(r, der.cruise_speed_m_s, prm.reference_accel_m_s2, L_max)
                     for r in setup.routes]
        self.tau: Array = np.zeros(V)  # each vehicle's time along its reference (s)
        self.tau_at = float(setup.t_s)
        self.dec: Decision | None = None  # the last decision, flown from decided_at
        self.decided_at = -math.inf
        self.track: Array = np.zeros((V, 1, NX))  # its plans with their start (V, N+1, 12)
        self.resets = 0  # vehicles' decisions started from telemetry, off their plans

    # ------------------------------------------------------------------ the plan flown
    def plan_state(self, t_s: float) -> Array:
        """(V, 12) the last plan's state at ``t_s`` (linear between its steps); past its
        end, a hover at its last position."""
        assert self.dec is not None
        u = max((t_s - self.decided_at) / self.setup.params.dt_s, 0.0)
        track = self.track
        if u >= self.n:
            out = np.zeros_like(track[:, -1])
            out[:, POS] = track[:, -1][:, POS]
        else:
            k = min(int(math.floor(u)), self.n - 1)
            frac = u - k
            out = track[:, k] * (1.0 - frac) + track[:, k + 1] * frac
        return np.where(np.isfinite(out), out, 0.0)

    def within_limits(self, v: Array) -> Array:
        """A start velocity (model frame) within the plans' speed polygon and climb and
        descent limits. A start outside them is infeasible: the tilt the model starts
        level from cannot slow it within a step. (A telemetry velocity is often outside:
        the setpoints, with the position feedback, fly up to v_max, the plans less.)"""
        v_plan, down, up = self.limits_v
        out = np.asarray(v, dtype=float).copy()
        h = math.hypot(out[0], out[1])
        if h > v_plan:
            out[:2] *= v_plan / h
        out[2] = min(max(out[2], down), up)
        return out

    # ------------------------------------------------------------------ a decision
    def decide(self, req: Request) -> Result:
        """The decision ``req`` asks for, computed whole; the engine then starts the next
        one from it."""
        try:
            return self._decide(req)
        except Exception as exc:  # reported to the planner, which raises it in plan()
            V = len(self.refs)
            return Result(req.seq, req.t0, np.full((V, self.n + 1, 6), np.nan),
                          error=f"{type(exc).__name__}: {exc}")

    def _decide(self, req: Request) -> Result:
        prm = self.setup.params
        mpc = self.mpc
        n, dt = self.n, prm.dt_s
        V = len(self.refs)
        if req.fresh:
            self.dec = None
            mpc.last = None
        elif self.dec is not None and math.isfinite(req.plan_t0_s):
            self.decided_at = req.plan_t0_s  # the plan as the fleet flies it
        t0, t_s = req.t0, req.t_s
        pos = np.asarray(req.pos_ned_m, dtype=float)
        vel = np.nan_to_num(np.asarray(req.vel_ned_m_s, dtype=float))
        act = np.asarray(req.active, dtype=bool) & np.all(np.isfinite(pos), axis=1)
        states = np.zeros((V, NX))
        states[:, POS] = ned_to_model(np.nan_to_num(pos))
        states[:, VEL] = ned_to_model(vel)
        resets = 0
        if self.dec is not None:
            # From the flown plan's state: the model's own picture, with the velocity,
            # attitude and rates of its input chain, which telemetry does not give the
            # planner (its velocity is the autopilot's response, a few tenths of a second
            # behind the model's; with the plan's attitude it is a state the model never
            # passes through, and decisions from it fed back on each other in an
            # oscillation of the decision period). The plans then stay consistent with
            # each other, which the separation rows of successive decisions rely on.
            ps = self.plan_state(t0)
            now = self.plan_state(t_s)
            for i in range(V):
                p_i, v_i = states[i, POS].copy(), states[i, VEL].copy()
                states[i] = ps[i]
                if float(np.linalg.norm(p_i - now[i, POS])) > prm.state_reset_m:
                    states[i, POS] = p_i + (ps[i, POS] - now[i, POS])
                    resets += 1
                # telemetry against the plan at the same time (now), carried to t0 by the
                # plan's own change: the plan at t0 against telemetry now reset every
                # decision that followed an accelerating plan, to the speed of a second
                # before, and the decisions alternated between cruise and brake
                if float(np.linalg.norm(v_i - now[i, VEL])) > prm.state_reset_m_s:
                    states[i, VEL] = self.within_limits(v_i + (ps[i, VEL] - now[i, VEL]))
                    states[i, 6:] = 0.0
                    resets += 1
        else:  # a fresh decision starts from telemetry, within the plans' limits
            for i in range(V):
                states[i, VEL] = self.within_limits(states[i, VEL])
        self.resets += resets
        k_term = np.zeros(V, dtype=int)
        tgt_p = np.zeros((V, 3))
        tgt_v = np.zeros((V, 3))
        ref_p = np.zeros((V, n, 3))
        ref_v = np.zeros((V, n, 3))
        # where along its reference each vehicle is, as a time
        behind = np.array([ref.time_at(ref.progress(pos[i])) if act[i] else np.inf
                           for i, ref in enumerate(self.refs)])
        # each reference runs on in time, at most lead_s ahead of its own vehicle; it
        # waits, but never runs back. (One clock for the fleet, held back by its slowest
        # vehicle, drew the vehicles that had crossed a swap's centre back through it.)
        self.tau = np.maximum(self.tau, np.minimum(
            self.tau + max(t0 - self.tau_at, 0.0), behind + prm.lead_s))
        self.tau_at = t0
        for i, ref in enumerate(self.refs):
            tau = float(self.tau[i])
            left = ref.arrival_s() - tau
            k = n if (left >= n * dt or left <= 0.0) else max(prm.min_terminal_steps,
                                                               int(math.ceil(left / dt)))
            k = min(k, n)
            p, v = ref.at(tau + k * dt)
            k_term[i], tgt_p[i], tgt_v[i] = k, ned_to_model(p), ned_to_model(v)
            for j in range(n):
                p, v = ref.at(tau + (j + 1) * dt)
                ref_p[i, j], ref_v[i, j] = ned_to_model(p), ned_to_model(v)
        # the obstacles' centres over the horizon, from where they were at t_s
        times = (t0 - t_s + np.arange(1, n + 1) * dt)[:, None]
        mpc.obstacles = [(ned_to_model(np.asarray(c, dtype=float) + times
                                       * np.asarray(v, dtype=float)), float(d), bool(col))
                         for c, v, d, col in req.obstacles]
        mpc.floors = np.asarray(req.floors_up_m, dtype=float)
        initial = None
        if self.dec is not None:  # the flown plans at this decision's steps
            initial = np.stack([self.plan_state(t0 + (k + 1) * dt) for k in range(n)], axis=1)
            initial[:, :, POS] += (states[:, POS] - self.plan_state(t0)[:, POS])[:, None]
        # the warm start moved on by the time since the last decision took over
        since = (t0 - self.decided_at) if self.dec is not None else prm.decision_s
        solve = fixed = None
        if req.only >= 0:  # an agent's: its own vehicle against the others' given plans
            if req.others_ned is None or req.others_ned.shape != (V, n, 6):
                raise ValueError(f"an agent's request needs the others' plans, (V, N, 6) = "
                                 f"{(V, n, 6)}")
            solve = np.zeros(V, dtype=bool)
            solve[req.only] = True
            others = np.asarray(req.others_ned, dtype=float)
            known = np.all(np.isfinite(others.reshape(V, -1)), axis=1)
            act = act & (known | solve)
            fixed = np.zeros((V, n, NX))
            fixed[:, :, POS] = ned_to_model(np.nan_to_num(others[..., :3]))
            fixed[:, :, VEL] = ned_to_model(np.nan_to_num(others[..., 3:]))
        mpc.stale = (None if req.others_stale is None
                     else np.asarray(req.others_stale, dtype=bool))
        gen = mpc.decide_steps(states, k_term, tgt_p, tgt_v, act,
                               t_shift_steps=max(1, int(round(since / dt))),
                               reference=(ref_p, ref_v), initial=initial, solve=solve,
                               fixed=fixed)
        while True:
            try:
                next(gen)
            except StopIteration as done:
                dec: Decision = done.value
                break
        self.dec, self.decided_at = dec, t0
        self.track = np.concatenate([states[:, None, :], dec.plans], axis=1)
        track_ned = np.concatenate([model_to_ned(self.track[:, :, POS]),
                                    model_to_ned(self.track[:, :, VEL])], axis=2)
        return Result(req.seq, t0, track_ned, dec.iterations, dec.converged,
                      round(dec.wall_s * 1e3, 3), round(dec.osqp_solve_s * 1e3, 3),
                      round(float(np.nansum(dec.costs)), 3),
                      next((s for s in dec.status if s and s != "solved"), "solved"),
                      list(dec.fallbacks), resets)

    def describe(self) -> dict[str, Any]:
        return self.setup.derived.record()
