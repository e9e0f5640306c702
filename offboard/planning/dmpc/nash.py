"""Seed 000's distributed receding-horizon optimisation: one QP per vehicle, iterated to a
Nash equilibrium (equation 20), a decision every ``decision_s``.

At a decision each vehicle first solves its QP with no separation rows (seed 000: "the
optimal control sequence of not considering collision avoidance constraints" starts the
iteration). Then, each iteration, every vehicle solves again with half-planes against
the others' latest plans (its communication neighbours: within ``comm_range_m``),
linearised about its own latest plan. ``scheme = "jacobi"`` solves every vehicle
against the plans of the iteration before (as vehicles that solve at once and then
exchange); ``"gauss_seidel"`` lets each use the plans already updated in this iteration.
The iteration stops at a Nash point: when the separation holds on the plans and no
plan moves by more than ``tol_m`` or no vehicle's cost by more than ``tol_cost_rel``
(equation 20: none can do better given the others); or after ``max_iterations``.

A vehicle whose QP fails (infeasible, or the solver's iteration cap) falls back: to its
last valid plan, shifted to the present, if there is one, else to braking at the limit
of its inputs. The fallback is counted and named in the statistics.

**One vehicle's share** (an agent, :mod:`offboard.agents`): ``solve`` names the vehicles
solved here and ``fixed`` gives the others' plans, as their own agents last
communicated them. Each decision is then one vehicle's best response to its
neighbours' latest plans; the agents' successive decisions, exchanged over the network,
are the Jacobi iteration of equation 20 spread over the decisions.
"""

from __future__ import annotations

import math
import time
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.planning.dmpc.condensed import CondensedVehicleQP
from offboard.planning.dmpc.model import NU, NX, POS, LinearModel
from offboard.planning.dmpc.qp import QpLimits, QpResult, SepRow, VehicleQP

__all__ = ["NashSettings", "Decision", "DistributedMPC"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NashSettings:
    separation_m: float  # R
    max_iterations: int = 20
    tol_m: float = 0.05
    tol_cost_rel: float = 1e-4
    scheme: str = "gauss_seidel"  # or "jacobi"
    comm_range_m: float = math.inf
    max_neighbours: int = 8
    max_obstacles: int = 0
    input_weights: tuple[float, float, float, float] = (1.0, 0.1, 0.1, 0.1)
    regularisation: float = 1e-6
    eps: float = 1e-3
    polish: bool = False
    osqp_max_iter: int = 10000
    accept_residual: float = 0.0  # a capped solve is kept if its rows are met to this
    # receding horizon: the first iteration linearises about the last decision's plans,
    # moved on by the time since, instead of solving without separation rows
    start_from_last: bool = False
    tracking_weights: tuple[float, float] = (0.0, 0.0)  # see VehicleQP
    energy_about_hover: bool = False  # see VehicleQP
    # split: each pair's half-planes are about the midpoint of its two plans, R/2 each
    # (a buffered Voronoi cell), both from the iteration's starting plans; then every
    # iteration keeps every pair R apart, converged or not (seed 000: against the
    # neighbour's plan, R, which only the converged equilibrium keeps)
    split: bool = False
    terminal_weight: float = 1e4  # see VehicleQP: the price of a terminal row's miss (m^2)
    slack_weight: float = 1e4  # ... and of each metre of separation missing
    # "qp": the half-planes on OSQP (seed 000's QP); "nlp": the circles themselves, an
    # NLP on IPOPT through CasADi (its Table 2; offboard.planning.dmpc.nlp), with eps as
    # IPOPT's tol
    solver: str = "qp"
    give_way_rad: float = 0.0  # split: each pair's plane turned about the vertical by this
    separation_from_step: int = 1  # see VehicleQP: the first step with separation rows
    # solver "qp": "sparse", the states kept as variables (VehicleQP, on OSQP), or
    # "condensed", the states eliminated (CondensedVehicleQP, on qp_solver)
    formulation: str = "sparse"
    qp_solver: str = "osqp"  # "osqp", or "daqp" (condensed only: a dense solver)


@dataclass
class Decision:
    """One decision of the fleet."""

    plans: Array  # (V, N, 12) states s(1..N)
    inputs: Array  # (V, N, 4)
    costs: Array  # (V,) each vehicle's J_i
    iterations: int
    converged: bool
    fallbacks: list[str] = field(default_factory=list)
    solves: int = 0
    osqp_solve_s: float = 0.0  # OSQP's own solve times, summed
    qp_wall_s: float = 0.0  # the QP calls, Python included
    wall_s: float = 0.0
    cost_history: list[float] = field(default_factory=list)  # sum J_i per iteration
    status: list[str] = field(default_factory=list)

    @property
    def cost(self) -> float:
        return float(np.sum(self.costs))


class DistributedMPC:
    """The QPs of ``n_vehicles`` vehicles over ``n`` steps, built once."""

    def __init__(self, model: LinearModel, n: int, n_vehicles: int, limits: QpLimits,
                 settings: NashSettings) -> None:
        self.model, self.n, self.settings = model, n, settings
        nb = min(settings.max_neighbours, max(n_vehicles - 1, 0))
        self.qps: list[Any]
        if settings.solver == "nlp":
            from offboard.planning.dmpc.nlp import VehicleNLP

            self.qps = [VehicleNLP(model, n, limits, settings.input_weights,
                                   settings.regularisation, max_neighbours=nb,
                                   slack_weight=settings.slack_weight,
                                   terminal_weight=settings.terminal_weight,
                                   tol=settings.eps)
                        for _ in range(n_vehicles)]
        elif settings.solver != "qp":
            raise ValueError(f"NashSettings.solver must be 'qp' or 'nlp', got {settings.solver!r}")
        else:
            self.qps = self._qps(model, n, n_vehicles, limits, nb)
        self.last: Decision | None = None
        self.fallback_count = 0
        # predicted obstacle centres (N, 3), the distance to keep, column or not
        self.obstacles: list[tuple[Array, float, bool]] = []
        # each vehicle's altitude floor (m, up), or None: none
        self.floors: Array | None = None
        # an agent's: the others whose given plan is not of this decision's round (an
        # older one, or none but their state): kept R off, not split (see _others)
        self.stale: NDArray[np.bool_] | None = None

    def _qps(self, model: LinearModel, n: int, n_vehicles: int, limits: QpLimits,
             nb: int) -> list[Any]:
        settings = self.settings
        common: dict[str, Any] = dict(
            max_neighbours=nb, max_obstacles=settings.max_obstacles, eps=settings.eps,
            polish=settings.polish, max_iter=settings.osqp_max_iter,
            accept_residual=settings.accept_residual,
            tracking_weights=settings.tracking_weights,
            energy_about_hover=settings.energy_about_hover,
            separation_from_step=settings.separation_from_step,
            terminal_weight=settings.terminal_weight, slack_weight=settings.slack_weight)
        args = (model, n, limits, settings.input_weights, settings.regularisation)
        if settings.formulation == "condensed":
            return [CondensedVehicleQP(*args, **common, solver=settings.qp_solver)
                    for _ in range(n_vehicles)]
        if settings.formulation != "sparse" or settings.qp_solver != "osqp":
            raise ValueError("NashSettings: the sparse formulation is solved by OSQP and the "
                             "condensed by 'osqp' or 'daqp'; got formulation "
                             f"{settings.formulation!r}, qp_solver {settings.qp_solver!r}")
        return [VehicleQP(*args, **common) for _ in range(n_vehicles)]

    def _others(self, i: int, plans: Array, active: NDArray[np.bool_]) -> list[SepRow]:
        """The neighbours' plans (positions) for vehicle i, the nearest first."""
        st = self.settings
        mine = plans[i][:, POS]
        # each other's least distance from this plan over the horizon, all at once (a
        # loop over the others was a quarter of a 50-vehicle decision's time)
        diff = plans[:, :, POS] - mine[None]
        dist = np.sqrt(np.einsum("vkc,vkc->vk", diff, diff)).min(axis=1)
        near = np.asarray(active, dtype=bool) & (dist <= st.comm_range_m)
        near[i] = False
        cand = np.flatnonzero(near)
        # the nearest first; ties in index order
        mates = cand[np.argsort(dist[cand], kind="stable")][:self.qps[i].max_neighbours].tolist()
        out: list[SepRow]
        if st.split:
            theirs = plans[mates][:, :, POS]  # (M, N, 3)
            mids = 0.5 * (mine[None] + theirs)
            turned = self._turned(mine[None], theirs)
            # a plan of another round than this one's own: the other agent split another
            # pair of plans, so no plane is shared; kept R off it whole instead
            stale = self.stale
            out = [(theirs[m], st.separation_m) if stale is not None and stale[j] else
                   (mids[m], 0.5 * st.separation_m, None if turned is None else turned[m])
                   for m, j in enumerate(mates)]
        else:
            out = [(plans[j][:, POS], st.separation_m) for j in mates]
        if self.obstacles and st.max_obstacles:
            near = []
            for q, dist, column in self.obstacles:
                if column:  # a column: kept from its axis, at the vehicle's own height
                    q = q.copy()
                    q[:, 2] = mine[:, 2]
                near.append((float((np.linalg.norm(mine - q, axis=1) - dist).min()), q, dist))
            near.sort(key=lambda x: x[0])
            out += [(q, dist) for _, q, dist in near[:st.max_obstacles]]
        return out

    def _turned(self, mine: Array, other: Array) -> Array | None:
        """The split plane's normals (N, 3) for the pair, turned by give_way_rad about
        the vertical (None: not turned). The pair's two vehicles turn their opposite
        normals the same way, so that both planes stay one: n (x_i - x_j) >= R still.
        (Positions along the last axis: (M, N, 3) gives M pairs' at once.)"""
        a = self.settings.give_way_rad
        if a == 0.0:
            return None
        d = mine - other
        nrm = d / np.maximum(np.linalg.norm(d, axis=-1), 1e-9)[..., None]
        c, s = math.cos(a), math.sin(a)
        out = nrm.copy()
        # model frame x north, y east, z up: a turn to the right (clockwise from above)
        out[..., 0] = c * nrm[..., 0] + s * nrm[..., 1]
        out[..., 1] = -s * nrm[..., 0] + c * nrm[..., 1]
        return out

    def _fallback(self, i: int, s0: Array, t_shift_steps: int) -> tuple[Array, Array, str]:
        prev = self.last
        n = self.n
        if prev is not None and np.all(np.isfinite(prev.plans[i])) and t_shift_steps < n:
            plan = np.vstack([prev.plans[i][t_shift_steps:],
                              np.repeat(prev.plans[i][-1:], t_shift_steps, axis=0)])
            inp = np.vstack([prev.inputs[i][t_shift_steps:],
                             np.repeat(prev.inputs[i][-1:], t_shift_steps, axis=0)])
            return plan, inp, "last plan"
        # brake: the velocity decays to zero at the plan's step; level, hovering thrust
        plan = np.repeat(np.asarray(s0, dtype=float)[None], n, axis=0)
        v = plan[0, [1, 3, 5]].copy()
        p = plan[0, POS].copy()
        for k in range(n):
            v *= 0.5
            p = p + v * self.model.dt_s
            plan[k, POS] = p
            plan[k, [1, 3, 5]] = v
            plan[k, 6:] = 0.0
        inp = np.zeros((n, NU))
        inp[:, 0] = self.model.g
        return plan, inp, "brake"

    def decide(self, states: Array, k_term: int | Array, target_pos: Array, target_vel: Array,
               active: NDArray[np.bool_] | None = None, t_shift_steps: int = 2,
               reference: tuple[Array, Array] | None = None) -> Decision:
        """A Nash decision from ``states`` (V, 12): vehicle i reaches ``target_pos[i]``,
        ``target_vel[i]`` at step ``k_term`` (per vehicle or one for all); ``reference``,
        positions and velocities (V, N, 3) each, for the tracking cost."""
        gen = self.decide_steps(states, k_term, target_pos, target_vel, active, t_shift_steps,
                                reference)
        while True:
            try:
                next(gen)
            except StopIteration as done:
                return done.value

    def decide_steps(self, states: Array, k_term: int | Array, target_pos: Array,
                     target_vel: Array, active: NDArray[np.bool_] | None = None,
                     t_shift_steps: int = 2, reference: tuple[Array, Array] | None = None,
                     initial: Array | None = None, solve: NDArray[np.bool_] | None = None,
                     fixed: Array | None = None) -> Generator[None, None, Decision]:
        """:meth:`decide` one QP solve at a time: the generator yields after each solve
        and returns the :class:`Decision` (so that a decision can be spread over ticks).

        ``initial`` (V, N, 12): the plans the first iteration linearises about (with
        ``start_from_last``), in place of the last decision's shifted by
        ``t_shift_steps``: the caller's, resampled at this decision's steps.

        ``solve`` (V,): the vehicles solved (default: every active one); an active vehicle
        not solved flies ``fixed[i]`` (V, N, 12; its positions are what its rows use)."""
        st = self.settings
        w0 = time.perf_counter()
        busy = 0.0
        V = len(self.qps)
        act = np.ones(V, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        mine = act.copy() if solve is None else (act & np.asarray(solve, dtype=bool))
        given = act & ~mine
        if given.any() and fixed is None:
            raise ValueError("a vehicle is active and not solved, but no plan of it is given")
        kt = np.broadcast_to(np.asarray(k_term, dtype=int), (V,))
        plans = np.full((V, self.n, NX), np.nan)
        inputs = np.full((V, self.n, NU), np.nan)
        costs = np.zeros(V)
        dec = Decision(plans, inputs, costs, 0, False)
        ok = np.zeros(V, dtype=bool)
        status = [""] * V

        def run(i: int, others: list[SepRow], own: Array | None) -> QpResult:
            qp = self.qps[i]
            qp.set_separation(own if own is not None else np.zeros((self.n, 3)),
                              others if own is not None else [])
            res = qp.solve(int(kt[i]))
            dec.solves += 1
            dec.osqp_solve_s += res.solve_time_s
            dec.qp_wall_s += res.wall_s
            return res

        for i in range(V):
            if not mine[i]:
                continue
            qp = self.qps[i]
            qp.set_state(states[i], shift_steps=t_shift_steps)
            if self.floors is not None:
                qp.set_floor(float(self.floors[i]))
            qp.set_terminal(int(kt[i]), target_pos[i], target_vel[i])
            if reference is not None:
                qp.set_reference(reference[0][i], reference[1][i])
        prev = self.last
        if fixed is not None:
            plans[given] = fixed[given]
            ok[given] = True
        if (st.start_from_last and prev is not None and prev.plans.shape == plans.shape
                and bool(np.all(np.isfinite(prev.plans[mine]))) and 0 < t_shift_steps < self.n):
            for i in range(V):
                if given[i]:
                    continue
                if act[i]:
                    plans[i], inputs[i], _how = self._fallback(i, states[i], t_shift_steps)
                    if initial is not None:
                        plans[i] = initial[i]
                    ok[i] = True
                else:
                    plans[i] = np.repeat(states[i][None], self.n, axis=0)
            skip0 = True
        else:
            skip0 = False
        for i in range(V):
            if skip0:
                break
            if given[i]:
                continue
            if not act[i]:
                plans[i] = np.repeat(states[i][None], self.n, axis=0)
                continue
            # iteration 0: no separation rows (seed 000's start)
            res = run(i, [], None)
            busy += time.perf_counter() - w0
            yield
            w0 = time.perf_counter()
            status[i] = res.status
            if res.ok:
                plans[i], inputs[i], costs[i], ok[i] = res.states, res.inputs, res.cost, True
        dec.cost_history.append(float(costs[mine].sum()))
        for it in range(1, st.max_iterations + 1):
            base = plans.copy()
            base_costs = costs.copy()
            moved = 0.0
            slack = 0.0
            for i in range(V):
                if not mine[i]:
                    continue
                src = plans if (st.scheme == "gauss_seidel" and not st.split) else base
                own = src[i][:, POS] if np.all(np.isfinite(src[i])) else None
                others = self._others(i, np.where(np.isfinite(src), src, 0.0), act)
                res = run(i, others, own if own is not None else np.zeros((self.n, 3)))
                busy += time.perf_counter() - w0
                yield
                w0 = time.perf_counter()
                status[i] = res.status
                if res.ok:
                    slack = max(slack, res.slack_m)
                    if np.all(np.isfinite(base[i])):
                        moved = max(moved, float(np.abs(res.states[:, POS]
                                                        - base[i][:, POS]).max()))
                    else:
                        moved = math.inf
                    plans[i], inputs[i], costs[i], ok[i] = res.states, res.inputs, res.cost, True
                elif st.split and np.all(np.isfinite(base[i])):
                    # the plan this iteration's rows were built from keeps to its side of
                    # every pair's midpoint: kept, the others' rows still hold against it
                    plans[i] = base[i]
                    dec.fallbacks.append(f"vehicle {i + 1}: {res.status}; kept its plan")
                    self.fallback_count += 1
                else:
                    ok[i] = False
            dec.iterations = it
            dec.cost_history.append(float(costs[mine].sum()))
            # Nash (equation 20): no vehicle's cost moves, given the others' plans
            d_cost = float(np.max(np.abs(costs[mine] - base_costs[mine])
                                  / np.maximum(np.abs(base_costs[mine]), 1e-9))) \
                if mine.any() else 0.0
            if ((moved <= st.tol_m or d_cost <= st.tol_cost_rel) and ok[mine].all()
                    and slack <= 1e-2 and self._separated(plans, act, mine)):
                dec.converged = True
                break
        for i in range(V):
            if mine[i] and not ok[i]:
                plans[i], inputs[i], how = self._fallback(i, states[i], t_shift_steps)
                costs[i] = math.nan
                dec.fallbacks.append(f"vehicle {i + 1}: {status[i]}; {how}")
                self.fallback_count += 1
        dec.status = status
        dec.wall_s = busy + time.perf_counter() - w0  # the decision's own compute time
        self.last = dec
        return dec

    def _separated(self, plans: Array, act: NDArray[np.bool_],
                   mine: NDArray[np.bool_] | None = None) -> bool:
        """Every pair of active plans ``R`` apart (with ``mine``: every pair one of whose
        vehicles is solved here; the others' among themselves are theirs)."""
        R = self.settings.separation_m
        idx = np.flatnonzero(act)
        p = plans[idx][:, :, POS]  # (V, N, 3)
        solved = np.ones(len(idx), dtype=bool) if mine is None else np.asarray(mine)[idx]
        for a in range(len(idx)):
            d = np.linalg.norm(p[a + 1:] - p[a][None], axis=2)
            if not solved[a]:
                d = d[solved[a + 1:]]
            if d.size and float(d.min()) < R - 1e-3:
                return False
        return True
