"""Seed 000's scenario in its linear model, as the seed states it, and its flight.

Three UAVs start from the seed's initial states; the formation's reference point is
(322, 250, 50) m with offsets (-20, 20, 0), (-20, -20, 0) and (0, 0, 0) m, to be reached
at 20 s with a terminal velocity of (20, 0, 0) m/s. Speeds stay within 25 m/s (a
16-sided polygon, equation 12) and accelerations within 3.5 m/s^2 (a tilt of
3.5 / g rad in the linear model, and u_z within g +- 3.5). R = 25 m, dt = 0.5 s, a
decision every 1 s and a 20 s horizon (N = 40). The seed reports the Nash cost of the
first decision, 11773.5. The terminal rows are hard, as equation 11 states them (the
live planner prices a miss instead: a live vehicle can lag its plan out of their
reach); the centralised QP's coupled hard rows take OSQP up to about 14,000 iterations
in one solve, so the cap is 40,000.

The horizon shrinks to the fixed terminal time: the decision at t has its terminal step
at K = (20 - t) / dt. Each decision's first two inputs (1 s) are applied to the same
linear model, from which the next decision starts.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from offboard.planning.dmpc.central import CentralisedMPC
from offboard.planning.dmpc.model import NX, POS, VEL, linear_model, simulate
from offboard.planning.dmpc.nash import Decision, DistributedMPC, NashSettings
from offboard.planning.dmpc.qp import QpLimits

__all__ = ["INITIAL", "TARGET", "OFFSETS", "TERMINAL_VEL", "J_SEED", "limits", "settings",
           "fly"]

G = 9.81
INITIAL = np.zeros((3, NX))
INITIAL[0, [0, 1, 2, 3]] = [50.0, 20.0, 50.0, 0.0]
INITIAL[1, [0, 1, 2, 3]] = [450.0, -20.0, 450.0, 0.0]
INITIAL[2, [0, 1, 2, 3]] = [50.0, 0.0, 450.0, -20.0]
TARGET = np.array([322.0, 250.0, 50.0])
OFFSETS = np.array([[-20.0, 20.0, 0.0], [-20.0, -20.0, 0.0], [0.0, 0.0, 0.0]])
TERMINAL_VEL = np.array([20.0, 0.0, 0.0])
J_SEED = 11773.5
DT_S, HORIZON_S, DECISION_S, R_M = 0.5, 20.0, 1.0, 25.0
V_MAX, A_MAX = 25.0, 3.5


def limits() -> QpLimits:
    tilt = A_MAX / G  # a = g theta in the linear model
    return QpLimits(V_MAX, 16, (tilt, tilt, math.pi), (G - A_MAX, G + A_MAX),
                    (10.0, 10.0, 10.0))


def settings(**kw: Any) -> NashSettings:
    return replace(NashSettings(separation_m=R_M, terminal_weight=math.inf,
                                osqp_max_iter=40000), **kw)


def fly(nash: NashSettings | None = None, centralised: bool = False) -> dict[str, Any]:
    """The whole receding-horizon flight; the figures of ``tools/reproduce_seed000.py``.
    ``centralised``: one QP over the fleet (:mod:`offboard.planning.dmpc.central`, seed
    000's Table 1) in place of the per-vehicle QPs and their Nash iteration."""
    nash = nash if nash is not None else settings()
    model = linear_model(DT_S, G)
    n = int(round(HORIZON_S / DT_S))
    per = int(round(DECISION_S / DT_S))
    w0 = time.perf_counter()
    mpc: DistributedMPC | CentralisedMPC = (
        CentralisedMPC(model, n, 3, limits(), nash) if centralised
        else DistributedMPC(model, n, 3, limits(), nash))
    build_s = time.perf_counter() - w0
    states = INITIAL.copy()
    traj = [states[:, POS].copy()]
    vel = [states[:, VEL].copy()]
    first: Decision | None = None
    decisions: list[Decision] = []
    for d in range(int(round(HORIZON_S / DECISION_S))):
        k_term = n - per * d
        dec = mpc.decide(states, k_term, TARGET + OFFSETS, np.tile(TERMINAL_VEL, (3, 1)),
                         t_shift_steps=per)
        decisions.append(dec)
        if first is None:
            first = dec
        # the first second of each plan, flown in the linear model, sampled every dt
        flown = np.array([simulate(model, states[i], dec.inputs[i][:per]) for i in range(3)])
        for k in range(per):
            traj.append(flown[:, k, POS])
            vel.append(flown[:, k, VEL])
        nxt = flown[:, -1, :]
        states = nxt
    total_s = time.perf_counter() - w0
    pos = np.array(traj)  # (T, 3 vehicles, 3)
    vels = np.array(vel)
    t = np.arange(len(pos)) * DT_S
    d_min = min(float(np.linalg.norm(pos[:, a] - pos[:, b], axis=1).min())
                for a in range(3) for b in range(a + 1, 3))
    goal = TARGET + OFFSETS
    assert first is not None
    # seed 000's index (equation 16, Q = diag(1, 0, 0, 0)) of the first decision's plans
    j_nash = float(sum(float(np.sum(first.inputs[i][:, 0] ** 2)) for i in range(3)))
    return {
        "J_nash": j_nash,
        "J_solved": first.cost,
        "J_seed": J_SEED,
        "iterations": first.iterations,
        "converged": first.converged,
        "cost_history": first.cost_history,
        "min_separation_m": d_min,
        "terminal_pos_error_m": float(np.linalg.norm(pos[-1] - goal, axis=1).max()),
        "terminal_vel_error_m_s": float(np.linalg.norm(vels[-1] - TERMINAL_VEL, axis=1).max()),
        "fallbacks": sum(len(x.fallbacks) for x in decisions),
        "time_s": t.tolist(),
        "pos_m": pos.transpose(1, 0, 2).tolist(),  # [vehicle][k][3]
        "vel_m_s": vels.transpose(1, 0, 2).tolist(),
        "timing": {
            "total_s": total_s,
            "build_s": build_s,
            "decisions": len(decisions),
            "qp_solves": sum(x.solves for x in decisions),
            "osqp_solve_s": sum(x.osqp_solve_s for x in decisions),
            "qp_wall_s": sum(x.qp_wall_s for x in decisions),
            "nash_iterations": [x.iterations for x in decisions],
        },
    }
