"""The fleet's problems (seeds 001 and 003) as :class:`~offboard.planning.trajopt.problem.Problem`s.

The NLP carries **slots**, each a full 12-state vehicle; every vehicle of the fleet
follows one slot, shifted by a fixed offset in position (``pos_i = pos_slot + delta_i``;
velocity, attitude, rates and inputs are the slot's):

* **leader_follower** (seed 001): one slot, the leader; each follower keeps its formation
  offset (seed 001's ``x_i = x_1 - dx_i1``, the offsets fixed in the world frame). The
  followers' constraints become the leader's through the offsets: terrain clearance
  ``-(d_1 + dd_i) - h(n_1 + dn_i, e_1 + de_i) >= c``, no-fly cylinders
  ``(n_1 + dn_i - n_j)^2 + (e_1 + de_i - e_j)^2 >= (R_j + margin)^2``, and the turn limit.
  With fixed offsets every follower has the leader's velocity and acceleration, so its
  turn radius is the leader's and its load-factor limit ``V^2 / R <= n_max g`` is the
  leader's ``|v x a| <= n_max g |v|`` (seed 001's own formula assumes a formation turning
  about the origin, which fixed offsets do not do). Energy cost, fixed final time.
* **min_time** (seed 003): each vehicle to its own goal; ``J = t_f``. Vehicles whose tasks
  are translates of one another (the same start state and the same move, no terrain,
  zones or obstacles) share a slot; as long as no pair of them interacts, the fleet's
  problem separates and the shared slot is exact. The separation ``|p_i - p_j| >= d_min``
  of a pair enters the NLP once the pair comes within ``d_min + watch`` (on the
  straight-line guess, or on a solution's dense grid); the two vehicles then get slots of
  their own, so that the constraint can move each. Seed 003 writes the constraint per axis
  with "and" (``|dx| >= d and |dy| >= d and |dz| >= d``), which its own start (all at z = 0)
  breaks; the intended "outside the box" (``max |d_axis| >= d``) is not smooth, and this
  uses the distance itself, ``|p_i - p_j|^2 >= d^2``: smooth, and the separation a flight is
  judged on (the box's inscribed ball).

  The cost is regularised, ``J = t_f + (w / V) integral sum_i |u_i|^2 dt`` (``w`` is
  ``input_weight``; ``u_i`` vehicle i's inputs, U1 - m g over U1,max - m g and the torques
  over their bounds). On t_f alone the thrust and the torques are bang-bang: the torques
  (240 rad/s^2 on seed 003's airframe) take the rates across their 2 rad/s bound in 8 ms,
  and the thrust chatters while the fleet brakes, so every mesh finds new switches inside
  its segments and the refinement does not converge. The penalty makes the inputs
  continuous. It costs t_f at most ``w`` times the input integral of the unregularised
  optimum (``t_f(w) + w P(w) <= t_f* + w P*``); on seed 003 at w = 1e-2, 0.56 ms (0.008 %).

Inputs U1..U4 are bounded by seed 003's rule from omega_max, or directly (seed 001's
table).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from offboard.common.airframe import GRAVITY_M_S2, Airframe
from offboard.common.geometry import NoFlyZone, Obstacle, Terrain
from offboard.planning.trajopt.model import NU, NX, QuadModel
from offboard.planning.trajopt.params import TrajectoryParams
from offboard.planning.trajopt.problem import Guess, Problem
from offboard.planning.trajopt.transcription import Solution

__all__ = ["Task", "Limits", "FleetFormulation", "input_bounds", "terrain_height_sx"]

Array = NDArray[np.float64]
_ABS_EPS = 1e-3  # smooth |s| = sqrt(s^2 + eps^2) in the terrain's sinusoid (<= 4 mm at 4 m)


@dataclass(frozen=True)
class Limits:
    """One vehicle's bounds (seed 003's kinds; SI units)."""

    velocity_m_s: float
    tilt_rad: float
    rate_rad_s: float
    u_min: Array  # (4,)
    u_max: Array  # (4,)

    @classmethod
    def of(cls, airframe: Airframe, params: TrajectoryParams) -> Limits:
        """The mission's bounds: its state limits and :func:`input_bounds`."""
        lo, hi = input_bounds(airframe, params)
        return cls(params.velocity_max_m_s, params.tilt_max_rad, params.rate_max_rad_s,
                   lo, hi)

    def state_bounds(self) -> tuple[Array, Array]:
        v, a, r = self.velocity_m_s, self.tilt_rad, self.rate_rad_s
        hi = np.array([np.inf] * 3 + [v] * 3 + [a, a, 2.0 * math.pi] + [r] * 3)
        return -hi, hi


def input_bounds(af: Airframe, params: TrajectoryParams) -> tuple[Array, Array]:
    """(u_min, u_max): ``input_max`` if given, else seed 003's rule from omega_max::

        U1 <= 4 kF w^2,  |U2|, |U3| <= sqrt(2) kF l w^2,  |U4| <= 2 kM w^2
    """
    if params.input_max is not None:
        hi = np.array(params.input_max, dtype=float)
    else:
        w = params.rotor_speed_max_rad_s or af.rotor_speed_max_rad_s
        kf, km, arm = af.thrust_coeff_N_s2, af.torque_coeff_N_m_s2, af.arm_length_m
        w2 = w * w
        hi = np.array([4.0 * kf * w2, math.sqrt(2.0) * kf * arm * w2,
                       math.sqrt(2.0) * kf * arm * w2, 2.0 * km * w2])
    lo = np.array([0.0, -hi[1], -hi[2], -hi[3]])
    return lo, hi


def terrain_height_sx(t: Terrain, north: ca.SX, east: ca.SX) -> ca.SX:
    """:meth:`Terrain.height_m` in CasADi, its |.| smoothed (never below the true one)."""
    x = north / t.horizontal_scale_m
    y = east / t.horizontal_scale_m
    s = (ca.sin(y + t.a) + t.b * ca.sin(x) + t.e * ca.cos(y)
         + t.f * ca.sin(t.g * ca.sqrt(x * x + y * y + 1e-12)))
    h = t.vertical_scale_m * ca.sqrt(s * s + _ABS_EPS * _ABS_EPS)
    for pk in t.peaks:
        h = h + pk.height_m * ca.exp(-((north - pk.north_m) / pk.sigma_north_m) ** 2
                                     - ((east - pk.east_m) / pk.sigma_east_m) ** 2)
    return h


@dataclass(frozen=True)
class _Structure:
    """Which slot each vehicle follows, and its offset from it (a problem's own)."""

    slot_of: NDArray[np.int64]  # (V,)
    delta: Array  # (V, 3)


@dataclass(frozen=True)
class Task:
    """What is to be planned, in world NED: each vehicle's start (hover) and goal.

    ``offsets_ned_m`` (V, 3) is the formation (leader_follower: vehicle 0 leads);
    ``start_ned_m`` and ``goal_ned_m`` (V, 3) are each vehicle's first and last point.
    """

    names: tuple[str, ...]
    start_ned_m: Array
    goal_ned_m: Array
    start_yaw_rad: Array  # (V,)
    offsets_ned_m: Array | None
    terrain: Terrain | None
    no_fly_zones: tuple[NoFlyZone, ...]
    obstacles: tuple[Obstacle, ...]  # static, known

    @property
    def n(self) -> int:
        return len(self.names)


class FleetFormulation:
    """The problem of ``task`` under ``params``; call it with the last solution (or None)
    for the problem to solve next (:func:`~offboard.planning.trajopt.adaptive.solve_adaptive`).

    It returns the same object while nothing changes, and a new problem, warm-started from
    the last solution, when a pair has come near and needs its separation constraint.
    """

    def __init__(self, task: Task, params: TrajectoryParams, airframe: Airframe) -> None:
        self.task, self.params, self.airframe = task, params, airframe
        self.model = QuadModel.from_airframe(airframe, drag=params.drag)
        self.limits = Limits.of(airframe, params)
        hi = self.limits.u_max
        if hi[0] <= self.model.hover_thrust_N:
            raise ValueError(f"the largest thrust, {hi[0]:.2f} N, cannot hold the "
                             f"{self.model.mass_kg} kg airframe in hover")
        v = task.n
        self.rigid = params.problem == "leader_follower"
        if self.rigid:
            if task.offsets_ned_m is None:
                raise ValueError("leader_follower needs a formation ([formation])")
            off = np.asarray(task.offsets_ned_m, dtype=float)
            self.slot_of = np.zeros(v, dtype=np.int64)
            self.delta = off - off[0]
        else:
            self.slot_of, self.delta = self._classes()
        self.pairs: set[tuple[int, int]] = set()
        self._structures: dict[int, tuple[Problem, _Structure]] = {}
        self._problem: Problem | None = None
        self._from: Solution | None = None
        if not self.rigid:
            self._watch(self._straight_line_positions())
        self._problem = self._build(None)

    # ------------------------------------------------------------------ slots
    def _classes(self) -> tuple[NDArray[np.int64], Array]:
        """Each vehicle's slot and offset from it: translates share one (module docstring)."""
        t, p = self.task, self.params
        v = t.n
        reducible = (p.reduce_translates and t.terrain is None and not t.no_fly_zones
                     and not t.obstacles)
        slot_of = np.arange(v, dtype=np.int64)
        delta = np.zeros((v, 3))
        if not reducible:
            return slot_of, delta
        move = t.goal_ned_m - t.start_ned_m
        reps: list[int] = []
        for i in range(v):
            for r in reps:
                if (np.allclose(move[i], move[r], atol=1e-9)
                        and abs(t.start_yaw_rad[i] - t.start_yaw_rad[r]) < 1e-12):
                    slot_of[i] = slot_of[r]
                    delta[i] = t.start_ned_m[i] - t.start_ned_m[r]
                    break
            else:
                slot_of[i] = len(reps)
                reps.append(i)
        return slot_of, delta

    @property
    def n_slots(self) -> int:
        return int(self.slot_of.max()) + 1

    def slot_members(self, s: int) -> list[int]:
        return [int(i) for i in np.nonzero(self.slot_of == s)[0]]

    def _rep(self, s: int) -> int:
        return self.slot_members(s)[0]

    def split(self, vehicles: Sequence[int]) -> None:
        """Give each of ``vehicles`` a slot of its own (for a pair constraint)."""
        for i in vehicles:
            s = int(self.slot_of[i])
            if len(self.slot_members(s)) == 1:
                continue
            self.slot_of[i] = self.n_slots
            self.delta[i] = 0.0

    # ------------------------------------------------------------------ pairs
    def _straight_line_positions(self) -> Array:
        """(V, K, 3) every vehicle on the straight line from start to goal, on one clock."""
        a = np.linspace(0.0, 1.0, 101)[None, :, None]
        t = self.task
        return t.start_ned_m[:, None, :] + a * (t.goal_ned_m - t.start_ned_m)[:, None, :]

    def _watch(self, pos: Array) -> bool:
        """Add every pair that comes within d_min + watch in ``pos`` (V, K, 3); True if any
        was added. Vehicles sharing a slot keep their distance and are left out."""
        p = self.params
        if p.separation_m <= 0.0:
            return False
        near = p.separation_m + p.separation_watch_m
        added = False
        v = pos.shape[0]
        for i in range(v):
            for j in range(i + 1, v):
                if (i, j) in self.pairs:
                    continue
                same = self.slot_of[i] == self.slot_of[j]
                d = np.linalg.norm(pos[i] - pos[j], axis=1).min()
                if d < near and not (same and d >= p.separation_m):
                    self.pairs.add((i, j))
                    self.split([i, j])
                    added = True
        return added

    # ------------------------------------------------------------------ the problem
    def __call__(self, previous: Solution | None) -> Problem:
        assert self._problem is not None
        if previous is None or previous is self._from or self.rigid:
            return self._problem
        self._from = previous
        t = np.linspace(0.0, previous.tf_s, 400)
        if self._watch(self.positions(previous, t)):
            self._problem = self._build(previous)
        return self._problem

    def positions(self, sol: Solution, t_s: Array) -> Array:
        """(V, K, 3) every vehicle's position at ``t_s`` from a solution of this problem."""
        return self._expand(sol, sol.state(t_s))[:, :, 0:3]

    def _expand(self, sol: Solution, x_slots: Array) -> Array:
        """(V, K, 12) every vehicle's state from the slots' (12 S, K) of ``sol``."""
        st = self._structures[id(sol.problem)][1]
        n_slots = sol.problem.nx // NX
        xs = x_slots.reshape(n_slots, NX, -1).transpose(0, 2, 1)
        out = xs[st.slot_of].copy()
        out[:, :, 0:3] += st.delta[:, None, :]
        return out

    def vehicle_states(self, sol: Solution, t_s: Array) -> tuple[Array, Array]:
        """(V, K, 12) states and (V, K, 4) inputs (held within their bounds) of every
        vehicle, from a solution of one of this formulation's problems."""
        st = self._structures[id(sol.problem)][1]
        n = sol.problem.nx // NX
        x = self._expand(sol, sol.state(t_s))
        u = sol.control(t_s, saturate=True).reshape(n, NU, -1).transpose(0, 2, 1)
        return x, u[st.slot_of]

    def unsaturated_inputs(self, sol: Solution, t_s: Array) -> Array:
        """(V, K, 4) the input polynomials before they are held within their bounds."""
        st = self._structures[id(sol.problem)][1]
        n = sol.problem.nx // NX
        u = sol.control(t_s, saturate=False).reshape(n, NU, -1).transpose(0, 2, 1)
        return u[st.slot_of]

    def _build(self, previous: Solution | None) -> Problem:
        t, p, lim, model = self.task, self.params, self.limits, self.model
        S = self.n_slots
        structure = _Structure(self.slot_of.copy(), self.delta.copy())
        reps = [self._rep(s) for s in range(S)]
        f1 = model.function
        x = ca.SX.sym("x", NX * S)
        u = ca.SX.sym("u", NU * S)
        xdot = [f1(x[NX * s:NX * (s + 1)], u[NU * s:NU * (s + 1)]) for s in range(S)]
        dynamics = ca.Function("fleet_xdot", [x, u], [ca.vertcat(*xdot)])
        xlb1, xub1 = lim.state_bounds()
        x0 = np.zeros((S, NX))
        xf_lb = np.tile(xlb1, (S, 1))
        xf_ub = np.tile(xub1, (S, 1))
        for s, r in enumerate(reps):
            x0[s, 0:3] = t.start_ned_m[r] - self.delta[r]
            x0[s, 8] = t.start_yaw_rad[r]
            goal = t.goal_ned_m[r] - self.delta[r]
            xf_lb[s, 0:3] = xf_ub[s, 0:3] = goal
            xf_lb[s, 3:6] = xf_ub[s, 3:6] = 0.0
            if p.final_attitude == "level":
                xf_lb[s, 6:8] = xf_ub[s, 6:8] = 0.0
                xf_lb[s, 9:12] = xf_ub[s, 9:12] = 0.0
                if p.final_yaw_rad is not None:
                    xf_lb[s, 8] = xf_ub[s, 8] = p.final_yaw_rad
        # path constraints, each scaled to O(1)
        g: list[ca.SX] = []
        g_lb: list[float] = []
        g_ub: list[float] = []

        def pos(i: int) -> ca.SX:
            s = int(self.slot_of[i])
            return x[NX * s:NX * s + 3] + ca.DM(self.delta[i])

        d2 = p.separation_m ** 2
        for i, j in sorted(self.pairs):  # |p_i - p_j|^2 >= d_min^2
            dp = pos(i) - pos(j)
            g.append(ca.dot(dp, dp) / d2)
            g_lb.append(1.0)
            g_ub.append(np.inf)
        members = range(t.n)
        if t.terrain is not None:  # height above the terrain >= clearance (per vehicle)
            for i in members:
                q = pos(i)
                height = -q[2] - terrain_height_sx(t.terrain, q[0], q[1])
                g.append((height - p.terrain_clearance_m) / 10.0)
                g_lb.append(0.0)
                g_ub.append(np.inf)
        keep_out: list[tuple[float, float, float]] = [
            (z.center_ne_m[0], z.center_ne_m[1], z.radius_m) for z in t.no_fly_zones]
        keep_out += [(o.center_ned_m[0], o.center_ned_m[1], o.radius_m)
                     for o in t.obstacles if o.kind == "cylinder"]
        for cn, ce, radius in keep_out:  # vertical cylinders, from the ground up
            r2 = (radius + p.obstacle_margin_m) ** 2
            for i in members:
                q = pos(i)
                g.append(((q[0] - cn) ** 2 + (q[1] - ce) ** 2) / r2)
                g_lb.append(1.0)
                g_ub.append(np.inf)
        for o in t.obstacles:
            if o.kind != "sphere":
                continue
            r2 = (o.radius_m + p.obstacle_margin_m) ** 2
            for i in members:
                dq = pos(i) - ca.DM(o.center_ned_m)
                g.append(ca.dot(dq, dq) / r2)
                g_lb.append(1.0)
                g_ub.append(np.inf)
        if self.rigid:  # |v x a|^2 <= (n_max g)^2 |v|^2, per slot (all members share it)
            ng = p.load_factor_max * GRAVITY_M_S2
            for s in range(S):
                vel = x[NX * s + 3:NX * s + 6]
                acc = xdot[s][3:6]
                c = ca.cross(vel, acc)
                g.append((ca.dot(c, c) - ng * ng * ca.dot(vel, vel))
                         / (ng * p.velocity_max_m_s) ** 2)
                g_lb.append(-np.inf)
                g_ub.append(0.0)
        path = None
        if g:
            path = ca.Function("fleet_path", [x, u], [ca.vertcat(*g)])
        # cost
        hover = model.hover_thrust_N
        weight = np.array([len(self.slot_members(s)) for s in range(S)], dtype=float)
        lagrange = None
        mayer = 0.0
        if p.problem == "min_time":
            mayer = 1.0
            if p.input_weight > 0.0:  # + (w / V) integral of sum_i |u_i|^2 (module docstring)
                span = np.r_[lim.u_max[0] - hover, lim.u_max[1:]]
                terms = [weight[s] * ca.sumsqr((u[NU * s:NU * (s + 1)]
                                                - ca.DM([hover, 0.0, 0.0, 0.0])) / ca.DM(span))
                         for s in range(S)]
                lagrange = ca.Function("fleet_input_penalty", [x, u],
                                       [p.input_weight / t.n * ca.sum1(ca.vertcat(*terms))])
        else:  # P_i = (U1 / m g)^2 + sum_k (U_k / U_k,max)^2, summed over the fleet
            norm = np.array([hover, lim.u_max[1], lim.u_max[2], lim.u_max[3]])
            terms = [weight[s] * ca.sumsqr(u[NU * s:NU * (s + 1)] / ca.DM(norm))
                     for s in range(S)]
            lagrange = ca.Function("fleet_energy", [x, u], [ca.sum1(ca.vertcat(*terms))])
        tf_guess = self._tf_guess()
        span = max(10.0, float(np.abs(t.goal_ned_m - t.start_ned_m).max()) / 2.0)
        x_scale = np.tile(np.r_[[span] * 3, [lim.velocity_m_s] * 3,
                                [lim.tilt_rad] * 2, [math.pi], [lim.rate_rad_s] * 3], S)
        u_scale = np.tile(np.r_[hover, np.maximum(lim.u_max[1:], 1e-6)], S)
        cost_scale = (tf_guess if mayer else
                      float(weight.sum()) * float(p.final_time_s or tf_guess))
        guess = self._guess_from(previous, structure) if previous is not None else self._guess
        problem = Problem(
            name=p.problem, dynamics=dynamics,
            x_lb=np.tile(xlb1, S), x_ub=np.tile(xub1, S),
            u_lb=np.tile(lim.u_min, S), u_ub=np.tile(lim.u_max, S),
            x0_lb=x0.ravel(), x0_ub=x0.ravel(), xf_lb=xf_lb.ravel(), xf_ub=xf_ub.ravel(),
            guess=guess, tf_guess_s=previous.tf_s if previous is not None else tf_guess,
            tf_fixed_s=p.final_time_s, tf_lb_s=0.1, tf_ub_s=p.max_time_s, mayer_tf=mayer,
            lagrange=lagrange, path=path, path_lb=np.array(g_lb), path_ub=np.array(g_ub),
            x_scale=x_scale, u_scale=u_scale, cost_scale=cost_scale)
        self._structures[id(problem)] = (problem, structure)
        return problem

    # ------------------------------------------------------------------ first iterates
    def _tf_guess(self) -> float:
        p = self.params
        if p.final_time_s is not None:
            return p.final_time_s
        move = np.abs(self.task.goal_ned_m - self.task.start_ned_m).max()
        return float(move / p.velocity_max_m_s + 2.0)

    def _guess(self, t_s: Array) -> tuple[Array, Array]:
        """Straight lines (around no-fly zones, above the terrain), level, in hover."""
        tf = self._tf_guess()
        S = self.n_slots
        X = np.zeros((S * NX, len(t_s)))
        U = np.zeros((S * NU, len(t_s)))
        for s in range(S):
            r = self._rep(s)
            path = self._route(r, np.clip(t_s / tf, 0.0, 1.0)) - self.delta[r][:, None]
            X[NX * s:NX * s + 3] = path
            vel = np.gradient(path, t_s, axis=1) if len(t_s) > 1 else np.zeros((3, 1))
            lim = self.limits.velocity_m_s
            X[NX * s + 3:NX * s + 6] = np.clip(vel, -lim, lim)
            X[NX * s + 8] = self.task.start_yaw_rad[r]
            U[NU * s] = self.model.hover_thrust_N
        return X, U

    def _route(self, i: int, a: Array) -> Array:
        """(3, K) vehicle i's first path at fractions ``a`` of the way."""
        t, p = self.task, self.params
        start, goal = t.start_ned_m[i], t.goal_ned_m[i]
        points = [start[:2]]
        lateral = 0.0
        if t.offsets_ned_m is not None:
            lateral = float(np.linalg.norm(self.delta[:, :2] - self.delta[i, :2], axis=1).max())
        for z in t.no_fly_zones:  # one detour point beside each zone the line crosses
            c = np.asarray(z.center_ne_m, dtype=float)
            ab = goal[:2] - start[:2]
            u = float(np.clip(np.dot(c - start[:2], ab) / max(np.dot(ab, ab), 1e-9), 0, 1))
            foot = start[:2] + u * ab
            keep = z.radius_m + p.obstacle_margin_m + lateral + 5.0
            miss = foot - c
            dist = float(np.linalg.norm(miss))
            if dist < keep and 0.0 < u < 1.0:
                side = miss / dist if dist > 1e-6 else np.array([-ab[1], ab[0]]) / np.linalg.norm(ab)
                points.append(c + keep * side)
        points.append(goal[:2])
        pts = np.array(sorted(points[1:-1], key=lambda q: float(np.dot(q - start[:2],
                                                                       goal[:2] - start[:2]))))
        poly = np.vstack([start[:2], pts.reshape(-1, 2), goal[:2]])
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)]) / max(seg.sum(), 1e-9)
        ne = np.vstack([np.interp(a, cum, poly[:, k]) for k in range(2)])
        down = start[2] + a * (goal[2] - start[2])
        if t.terrain is not None:  # over the highest ground under any member, with room
            top = np.zeros_like(a)
            for d in self.delta - self.delta[i]:
                top = np.maximum(top, t.terrain.height_m(ne[0] + d[0], ne[1] + d[1]) - d[2])
            want = -(top + p.terrain_clearance_m + 3.0)
            window = max(1, len(a) // 10)
            want = np.array([want[max(0, k - window):k + window + 1].min()
                             for k in range(len(a))])
            down = np.minimum(down, want)
        return np.vstack([ne, down])

    def _guess_from(self, previous: Solution, now: "_Structure") -> Guess:
        """The last solution, carried into the new slots (each slot follows the vehicle it
        is for, as the last solution flew it)."""
        before = self._structures[id(previous.problem)][1]
        reps = [int(np.nonzero(now.slot_of == s)[0][0]) for s in range(int(now.slot_of.max()) + 1)]

        def guess(t_s: Array) -> tuple[Array, Array]:
            x = previous.state(t_s)
            u = previous.control(t_s, saturate=True)
            X = np.zeros((len(reps) * NX, len(t_s)))
            U = np.zeros((len(reps) * NU, len(t_s)))
            for s, r in enumerate(reps):
                sp = int(before.slot_of[r])
                X[NX * s:NX * (s + 1)] = x[NX * sp:NX * (sp + 1)]
                X[NX * s:NX * s + 3] += (before.delta[r] - now.delta[r])[:, None]
                U[NU * s:NU * (s + 1)] = u[NU * sp:NU * (sp + 1)]
            return X, U

        return guess

    def describe(self) -> str:
        v, s = self.task.n, self.n_slots
        if self.rigid:
            return f"{v} vehicles as one rigid formation (the leader, {self.task.names[0]})"
        return (f"{v} vehicles in {s} slot{'s' if s != 1 else ''}"
                + (f" ({v - s} following a translate)" if s < v else "")
                + (f", {len(self.pairs)} separation pair{'s' if len(self.pairs) != 1 else ''}"
                   if self.pairs else ""))
