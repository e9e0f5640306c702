"""``[planner] kind = "dmpc"``: seed 000's distributed MPC flown live.

Every ``decision_s`` the fleet's Nash decision (:mod:`offboard.planning.dmpc.nash`) is
made over ``horizon_s`` in steps of ``dt_s``, by a
:class:`~offboard.planning.dmpc.engine.DecisionEngine`. The tick only follows the last
committed plan: each vehicle is sent the plan's velocity ``feedforward_s`` ahead plus
``position_gain`` times its distance from the plan, within ``v_max``; the plans fly at
most ``speed_fraction`` of it, so that the feedback has room. ``plan()`` never waits
for a decision.

**Off the tick.** A decision is asked for at the tick that commits the one before, with
the fleet's state then, and takes over ``ready_in_s`` later (one decision interval): it
plans from where the flown plan will be at that time, so the hand-over is seamless. Where it is computed depends on the clock the planner runs on, which its
runner tells it (:meth:`DmpcPlanner.bind_clock`; see :mod:`offboard.safety.runner`):

* in real time (a real link, ``offboard fly`` over UDP), in a worker process
  (:mod:`offboard.planning.dmpc.worker`) while the ticks go on;
* in lockstep (a clock that stands still while the service works: the lockstep
  harness, an evaluation; and a planner no runner told, as in a replay), in this
  process, when it is due: the runner calls :meth:`DmpcPlanner.await_due` before the
  tick at which it takes over, outside the tick's budget (a caller that does not, such
  as a test driving ``plan()`` itself, gets it computed in ``plan()``). The flight is
  then deterministic for a seed.

**A late decision** (real time: not there when due) is waited for while the last
committed plan lasts: the tick keeps following it, and the decision takes over when it
comes. If that plan runs out first, the vehicles brake (zero velocity), the late
decision is dropped when it comes, and a fresh one is asked for from telemetry; a
fresh decision that comes late (the first, or one after a drop) is flown from when it
comes. Before the first decision the vehicles hold (zero velocity). The diagnostics say
which (``following``: ``plan``, ``plan, decision late``, ``brake`` or ``wait``) and
count them (``late_decisions``, ``dropped``, ``late_ms``).

**Separation.** Between vehicles, R = the world's ``d_safe_vehicle_m`` plus
``separation_margin_m``, split about each pair's midpoint (``separation = "split"``) or
seed 000's (``"nash"``). Against every obstacle (declared, and tracks), its radius (a
track's grown by ``track_margin_sigma`` standard deviations) plus the world's
``d_safe_obstacle_m`` and the margin, but no more than the nearest vehicle goal's
clearance from its surface (``goal_aware_margin``: a goal inside that margin is
reached), about its centre predicted at constant velocity;
a column (cylinder, no-fly zone) is kept from its axis. The plans keep ``floor_m`` above
the ground. The safety layer (:mod:`offboard.safety`) filters what they command.

**An agent's planner** (:meth:`DmpcPlanner.bind_agent`; :mod:`offboard.agents`): each
decision solves the agent's own vehicle's QP alone, against its neighbours' plans as
their agents sent them (resampled at the decision's steps), and each committed plan is
handed to the agent to send on. The agents' decisions fall at the same instants (they
start the mission at one), and each samples its neighbours' plans ``lag_s`` after it
asked for the decision, once the plans they committed at that instant have come: every
pair then splits the same two plans, its own and the neighbour's of the same decision,
and the new plans keep to the two sides of one plane (the buffered Voronoi cells of the
split rows hold across the agents as they do in one process). A neighbour's plan of
another round (its latest of this one lost or late) is kept R off whole instead. The setpoints of the
other vehicles are those of their plans, which no one flies from here.

**Diagnostics** (each tick, recorded with the setpoints): ``decisions`` (committed),
the last decision's ``nash_iterations``, ``converged``, ``solve_ms`` (its compute),
``osqp_ms`` (the QP solver's own: OSQP's, or DAQP's with the condensed form), ``cost``,
``status`` (the worst QP status), ``fallbacks`` (QPs that fell back, a running count;
``fallback`` names the last), ``resets``,
``deciding``, ``following``, ``late`` (a due decision is not there), ``late_decisions``,
``dropped``, ``late_ms``, ``avoiding`` (the committed plan gives way: it comes within
:data:`GIVE_WAY_BAND_M` of the distance it keeps from an obstacle or of ``R`` from
another vehicle; the formation bound waits while it does), ``runs``
(``worker process`` or ``in process``), and the values derived at reset
(:class:`~offboard.planning.dmpc.params.Derived`: ``steps``, ``plan_speed_m_s``,
``cruise_speed_m_s``, ``max_iterations``, ``max_neighbours``, ``osqp_max_iter``, ``eps``,
``ready_in_s``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.common.geometry import ground_down_m, nearest_points
from offboard.domain import FleetState, Setpoints, World
from offboard.planning.dmpc.engine import (
    DecisionEngine,
    Reference,
    Request,
    Result,
    Setup,
    model_to_ned,
    ned_to_model,
)
from offboard.planning.dmpc.params import Derived, DmpcParams, derive
from offboard.planning.dmpc.worker import DecisionWorker
from offboard.planning.reactive.common import heading_yaw, slot_routes, world_obstacles

__all__ = ["DmpcParams", "DmpcPlanner", "ned_to_model", "model_to_ned"]

Array = NDArray[np.float64]
_Reference = Reference  # the name the unit tests know it by
_EPS_T = 1e-9
#: a plan that comes within this of a distance it must keep is giving way (the formation
#: bound waits, as for the other planners' ``avoiding``)
GIVE_WAY_BAND_M = 0.5


class DmpcPlanner:
    name = "dmpc"

    def __init__(self, params: DmpcParams | None = None) -> None:
        self.params = params if params is not None else DmpcParams()
        # until a runner says otherwise, the clock stands still while the planner works
        self.lockstep = True
        self._worker: DecisionWorker | None = None
        self._engine: DecisionEngine | None = None
        self.derived: Derived | None = None
        self._derived_record: dict[str, float | int] = {}
        self._n_vehicles = -1
        self._v_max = math.inf
        self._steps = 2
        self._seq = 0
        self._pending: Request | None = None
        self._result: Result | None = None  # the pending request's, once computed
        self._fresh = True  # the next request starts from telemetry
        self._late_seen = False  # the pending decision was not there when due
        self.ready_in_s = 0.0  # how long after it is asked for a decision takes over
        # the committed plan: (V, N + 1, 6) NED position and velocity from decided_at
        self._track: Array | None = None
        self._goal_pts: Array | None = None  # each vehicle's final goal (or slot)
        self._decided_at = -math.inf
        self._last: Result | None = None
        self.decisions = 0
        self.decision_ms: list[float] = []  # each committed decision's compute
        self.fallbacks = 0
        self.resets = 0
        self.late_decisions = 0
        self.dropped = 0
        self.late_s = 0.0
        self._last_fallback = ""
        self._avoiding = False  # the committed plan gives way to something
        self._separation_m = 0.0
        # an agent's: (its vehicle, the others' plans at vehicle times, where a committed
        # plan goes)
        self._agent: tuple[int, Callable[[float, Array, float], tuple[Array, Array]],
                           Callable[[float, float, Array], None]] | None = None
        self._agent_lag_s = 0.0
        self._submitted = False  # the pending request went to the worker

    def bind_agent(self, index: int,
                   others: Callable[[float, Array, float], tuple[Array, Array]],
                   publish: Callable[[float, float, Array], None],
                   lag_s: float = 0.0) -> None:
        """Decide for vehicle ``index`` alone (see the module's text). ``others(t_s,
        times_s, round_t0_s)`` gives every vehicle's plan at the vehicle times ``times_s``
        (V, K, 6), NED position and velocity, NaN where none is known (its own row is not
        read), and which of them are not of the round whose plans took over at
        ``round_t0_s`` (V,): those are kept R off, not split;
        ``publish(t0_s, dt_s, track)`` takes each committed plan of its own vehicle,
        (N + 1, 6) from vehicle time ``t0_s`` in steps of ``dt_s``; ``lag_s`` is how long
        after a decision is asked for the neighbours' plans are read (the network's
        delay, and some), at most half the decision interval."""
        self._agent = (int(index), others, publish)
        self._agent_lag_s = max(0.0, float(lag_s))

    # ------------------------------------------------------------------ the clock
    def bind_clock(self, lockstep: bool) -> None:
        """Called by the planner's runner before the flight: ``lockstep`` True when
        vehicle time stands still while the service works (decisions are then computed
        here when due), False in real time (a worker process computes them beside the
        tick, started now so that its imports are done by the mission)."""
        self.lockstep = bool(lockstep)
        if not self.lockstep and self._worker is None:
            self._worker = DecisionWorker()
        elif self.lockstep and self._worker is not None:
            self._worker.close()
            self._worker = None

    def close(self) -> None:
        """Stop the worker process, if there is one (the runner's close calls this)."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    # ------------------------------------------------------------------ reset
    def reset(self, fleet: FleetState, world: World) -> None:
        prm = self.params
        self._v_max = float(world.v_max_m_s)
        self.derived = derive(prm, fleet.n, self._v_max)
        self._derived_record = self.derived.record()
        self._steps = self.derived.steps
        routes = tuple(np.asarray(r, dtype=float) for r in slot_routes(fleet, world))
        self._goal_pts = np.array([r[-1] for r in routes], dtype=float)
        setup = Setup(prm, self.derived, float(fleet.t_s), routes,
                      self._v_max, float(world.d_safe_vehicle_m),
                      float(world.d_safe_obstacle_m))
        self._n_vehicles = fleet.n
        self._separation_m = float(world.d_safe_vehicle_m) + prm.separation_margin_m
        self._avoiding = False
        if self.lockstep:
            self._engine = DecisionEngine(setup)
        else:
            if self._worker is None or self._worker.gone:
                if self._worker is not None:
                    self._worker.close()
                self._worker = DecisionWorker()
            self._worker.setup(setup)
        self._seq = 0
        self._pending = None
        self._result = None
        self._fresh = True
        self._late_seen = False
        self.ready_in_s = self.derived.ready_in_s
        self._track = None
        self._decided_at = -math.inf
        self._last = None
        self.decisions = self.fallbacks = self.resets = 0
        self.decision_ms = []
        self.late_decisions = self.dropped = 0
        self.late_s = 0.0
        self._last_fallback = ""

    # ------------------------------------------------------------------ decisions
    def _request(self, t_s: float, fleet: FleetState, world: World) -> None:
        """Ask for the next decision, from the fleet at ``t_s``."""
        prm = self.params
        assert self.derived is not None
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        obstacles = []
        margin = float(world.d_safe_obstacle_m) + prm.separation_margin_m
        known = world_obstacles(world)
        # each obstacle kept no farther off than the nearest goal is from its surface: a
        # goal inside the margin is reached (the safety layer keeps the surface clear)
        room = np.full(len(known), math.inf)
        if prm.goal_aware_margin and known and self._goal_pts is not None:
            centres = np.array([o.center_ned_m for o in known], dtype=float)
            room = nearest_points(self._goal_pts, known, centres)[1].min(axis=0)
        for o, free in zip(known, room, strict=True):
            grow = prm.track_margin_sigma * o.position_sigma_m
            r = o.radius_m + grow
            obstacles.append((np.asarray(o.center_ned_m, dtype=float).copy(),
                              np.asarray(o.velocity_ned_m_s, dtype=float).copy(),
                              r + min(margin, max(float(free) - grow, 0.0)),
                              o.kind == "cylinder"))
        # the floor: floor_m above the ground under each vehicle
        fin = np.all(np.isfinite(pos), axis=1)
        ground_up = np.zeros(fleet.n)
        if fin.any():
            ground_up[fin] = -ground_down_m(world.terrain, pos[fin, 0], pos[fin, 1])
        self._seq += 1
        t0 = float(t_s) + self.ready_in_s
        only = -1 if self._agent is None else self._agent[0]
        req = Request(self._seq, float(t_s), t0,
                      pos.copy(), np.asarray(fleet.vel_ned_m_s, dtype=float).copy(),
                      np.asarray(fleet.active, dtype=bool).copy(), tuple(obstacles),
                      ground_up + prm.floor_m, self._fresh,
                      self._decided_at if self._track is not None else math.nan,
                      only=only)
        self._fresh = False
        self._pending, self._result, self._late_seen = req, None, False
        self._submitted = False
        self._complete(float(t_s))

    def _complete(self, t_s: float, now: bool = False) -> None:
        """An agent's pending request gets its neighbours' plans ``lag_s`` after it was
        asked for (``now``: at once); then, in real time, it goes to the worker."""
        req = self._pending
        if req is None or self._submitted:
            return
        if self._agent is not None and req.others_ned is None:
            lag = min(self._agent_lag_s, 0.5 * self.ready_in_s)
            if not now and t_s < req.t_s + lag - _EPS_T:
                return
            times = req.t0 + (np.arange(self._steps) + 1.0) * self.params.dt_s
            plans, stale = self._agent[1](t_s, times, self._decided_at)
            req = replace(req, others_ned=np.asarray(plans, dtype=float),
                          others_stale=np.asarray(stale, dtype=bool))
            self._pending = req
        if not self.lockstep:
            assert self._worker is not None
            self._worker.submit(req)
        self._submitted = True

    def _gather(self) -> None:
        """Real time: the pending decision's result, if it has come."""
        if self._pending is not None and self._result is None and self._worker is not None:
            res = self._worker.take()
            if res is not None and res.seq == self._pending.seq:
                self._result = res
            elif self._worker.gone:
                raise RuntimeError(self._worker.gone)

    def await_due(self, t_s: float) -> None:
        """Have the decision due by ``t_s`` ready: computed now in lockstep, waited for
        from the worker otherwise. The lockstep runner calls this before each tick,
        outside the tick's budget: the flight waits for the decision at the vehicle
        time it is due, and stays deterministic."""
        if self._pending is None or self._result is not None or t_s < self._pending.t0 - _EPS_T:
            return
        self._complete(t_s, now=True)
        req = self._pending
        assert req is not None
        if self.lockstep:
            assert self._engine is not None
            self._result = self._engine.decide(req)
        else:
            assert self._worker is not None
            res = self._worker.wait()
            if res is None:
                raise RuntimeError(self._worker.gone or "the dmpc worker gave no answer")
            self._result = res

    def _commit(self, t_s: float) -> None:
        """The pending decision takes over once it is due and there; a late one while
        the committed plan lasts (see the module's docstring)."""
        req = self._pending
        if req is None or t_s < req.t0 - _EPS_T:
            return
        res = self._result
        if res is None:
            self._late_seen = True
            return
        if res.error:
            raise RuntimeError(f"dmpc decision {res.seq} failed: {res.error}")
        self._pending, self._result = None, None
        late = self._late_seen
        ran_out = self._track is not None and t_s > self._plan_end() + _EPS_T
        if late and not req.fresh and ran_out:
            self.dropped += 1  # the plan it continues has run out: the vehicles braked
            self._fresh = True
            return
        self._track = res.track_ned
        self._avoiding = self._gives_way(req, res)
        # a fresh decision that came late is flown from now: the fleet held meanwhile
        self._decided_at = float(t_s) if (late and req.fresh) else res.t0
        self._last = res
        self.decision_ms.append(res.solve_ms)
        if self._agent is not None:
            i = self._agent[0]
            self._agent[2](self._decided_at, self.params.dt_s, res.track_ned[i].copy())
        self.decisions += 1
        self.resets += res.resets
        if late:
            self.late_decisions += 1
            self.late_s = max(t_s - res.t0, 0.0)
        if res.fallbacks:
            self.fallbacks += len(res.fallbacks)
            self._last_fallback = res.fallbacks[-1]

    def _gives_way(self, req: Request, res: Result) -> bool:
        """The plan comes within :data:`GIVE_WAY_BAND_M` of a distance it keeps: from an
        obstacle (at its predicted centre; a column's axis, level) or from a vehicle."""
        pos = res.track_ned[:, :, :3]
        times = (res.t0 - req.t_s) + np.arange(pos.shape[1]) * self.params.dt_s
        for centre, vel, keep, column in req.obstacles:
            at = centre[None, :] + times[:, None] * vel[None, :]
            diff = pos - at[None]
            if column:
                diff = diff[..., :2]
            if float(np.nanmin(np.sum(diff * diff, axis=-1))) < (keep + GIVE_WAY_BAND_M) ** 2:
                return True
        act = np.flatnonzero(req.active)
        if len(act) > 1:
            p = pos[act]
            d = p[:, None] - p[None]
            d2 = np.sum(d * d, axis=-1)  # (V, V, N + 1)
            d2[np.arange(len(act)), np.arange(len(act))] = np.inf
            limit = self._separation_m + GIVE_WAY_BAND_M
            if float(np.nanmin(d2)) < limit * limit:
                return True
        return False

    def _plan_end(self) -> float:
        return self._decided_at + self._steps * self.params.dt_s

    def _plan_at(self, t_s: float) -> Array:
        """(V, 6) the committed plan's position and velocity at ``t_s`` (linear between
        its steps); past its end, at rest at its last position."""
        assert self._track is not None
        track = self._track
        u = max((t_s - self._decided_at) / self.params.dt_s, 0.0)
        n = track.shape[1] - 1
        if u >= n:
            out = track[:, -1].copy()
            out[:, 3:] = 0.0
        else:
            k = int(math.floor(u))
            frac = u - k
            out = track[:, k] * (1.0 - frac) + track[:, k + 1] * frac
        return out

    # ------------------------------------------------------------------ the tick
    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        prm = self.params
        if self.derived is None or self._n_vehicles != fleet.n:
            self.reset(fleet, world)
        if self.lockstep:
            self.await_due(t_s)  # a no-op where the runner already did it
        else:
            self._gather()
        self._commit(t_s)
        if self._pending is None:
            self._request(t_s, fleet, world)
        else:
            self._complete(t_s)
        n = fleet.n
        out = np.zeros((n, 3))
        active = np.asarray(fleet.active, dtype=bool)
        late = self._pending is not None and t_s >= self._pending.t0 - _EPS_T
        if self._track is None:
            following = "wait"
        elif t_s > self._plan_end() + _EPS_T:
            following = "brake"
        else:
            following = "plan, decision late" if late else "plan"
            pos = np.asarray(fleet.pos_ned_m, dtype=float)
            # the plan at t (position) and at t + feedforward_s (velocity: the
            # autopilot's velocity loop lags its setpoint by about that much)
            now = self._plan_at(t_s)
            ahead = self._plan_at(t_s + prm.feedforward_s)
            flying = (active & np.all(np.isfinite(pos), axis=1)
                      & np.all(np.isfinite(now), axis=1) & np.all(np.isfinite(ahead), axis=1))
            cmd = ahead[flying, 3:] + prm.position_gain * (now[flying, :3] - pos[flying])
            sp = np.linalg.norm(cmd, axis=1)
            fast = sp > self._v_max
            cmd[fast] *= (self._v_max / sp[fast])[:, None]
            out[flying] = cmd
        out[~active] = 0.0
        diag: dict[str, float | int | str | bool] = {
            "decisions": self.decisions, "fallbacks": self.fallbacks, "resets": self.resets,
            "deciding": self._pending is not None, "following": following,
            "late_decisions": self.late_decisions, "dropped": self.dropped,
            "late_ms": round((t_s - self._pending.t0 if late and self._pending is not None
                              else self.late_s) * 1e3, 1),
            "late": late, "avoiding": self._avoiding,
            "runs": "in process" if self.lockstep else "worker process"}
        res = self._last
        if res is not None:
            diag.update({"nash_iterations": res.iterations, "converged": res.converged,
                         "solve_ms": res.solve_ms, "osqp_ms": res.osqp_ms, "cost": res.cost,
                         "status": res.status})
        if self._last_fallback:
            diag["fallback"] = self._last_fallback
        diag.update(self._derived_record)
        paths = None if self._track is None else self._track[:, :, :3]
        return Setpoints(out, heading_yaw(out, False), diag, paths_ned_m=paths)

    # the interface the tools and tests inspect
    @property
    def engine(self) -> DecisionEngine | None:
        """The in-process engine (lockstep), or None."""
        return self._engine

    def describe(self) -> dict[str, Any]:
        return {} if self.derived is None else self.derived.record()
