"""The dmpc planner's parameters (``[planner.dmpc]``) and the values it derives from them.

A parameter that must follow the fleet's size, the tick's rate or the vehicle has no
fixed default: unset, the planner derives it at reset (:func:`derive`) and records the
value it chose in every tick's diagnostics, so that the flight log says what flew. Set
in the mission, it is used as it is.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from offboard.planning.params import param

__all__ = ["DmpcParams", "Derived", "derive", "G"]

G = 9.81


@dataclass(frozen=True)
class DmpcParams:
    dt_s: float = param(0.5, gt=0.0, le=2.0, doc="the model's step (s)")
    horizon_s: float = param(10.0, gt=0.0, le=60.0, doc="the prediction horizon (s)")
    decision_s: float = param(1.0, gt=0.0, le=10.0,
                              doc="time between decisions; the plan is flown in between (s)")
    cruise_speed_m_s: float | None = param(
        None, gt=0.0, le=30.0,
        doc="the reference's speed along the route (m/s); unset: derived at reset, as fast "
            "as the plans may fly (0.9 of their speed limit, which follows from v_max)")
    accel_max_m_s2: float = param(3.0, gt=0.0, le=15.0,
                                  doc="horizontal acceleration at most: the tilt is "
                                      "accel_max / g rad in the linear model (m/s^2)")
    vertical_accel_max_m_s2: float = param(3.0, gt=0.0, le=15.0,
                                           doc="u_z within g +- this (m/s^2)")
    rate_accel_max_rad_s2: float = param(10.0, gt=0.0, le=100.0,
                                         doc="angular acceleration inputs at most (rad/s^2)")
    speed_fraction: float = param(
        0.8, gt=0.0, le=1.0,
        doc="the plans fly at most this fraction of v_max horizontally: the setpoints, "
            "limited to v_max, keep the rest for the position feedback")
    climb_max_m_s: float = param(2.5, gt=0.0, le=30.0,
                                 doc="a plan climbs no faster (m/s): PX4's MPC_Z_VEL_MAX_UP "
                                     "is 3 m/s")
    descent_max_m_s: float = param(1.2, gt=0.0, le=30.0,
                                   doc="... and descends no faster (m/s): PX4's "
                                       "MPC_Z_VEL_MAX_DN is 1.5 m/s")
    polygon_sides: int = param(8, ge=3, le=64, doc="M of the speed polygon (equation 12)")
    input_weights: tuple[float, ...] = param(
        (1.0, 0.1, 0.1, 0.1), shape=(4,), ge=0.0,
        doc="Q = diag(...) on (u_z, u_phi, u_theta, u_psi); seed 000's is (1, 0, 0, 0), "
            "which leaves the attitude inputs without a unique optimum")
    scheme: str = param("gauss_seidel", doc="Nash iteration: 'gauss_seidel' or 'jacobi'")
    separation: str = param(
        "split", doc="'split': each pair keeps to its side of the midpoint of its plans, "
                     "R/2 each, so that every iteration keeps R (Jacobi); 'nash': seed "
                     "000's, R from the other's plan, kept once the iteration converges")
    max_iterations: int | None = param(
        None, ge=1, le=100,
        doc="Nash iterations per decision, at most; unset: derived at reset from the fleet "
            "size, so that a decision's QPs stay within its interval (see Derived)")
    tol_m: float = param(0.1, gt=0.0, doc="converged when no plan moves more than this (m)")
    tol_cost_rel: float = param(1e-4, gt=0.0,
                                doc="... or no vehicle's cost changes more than this (relative)")
    max_neighbours: int = param(8, ge=0, le=64,
                                doc="other vehicles each QP keeps apart from (the nearest)")
    max_obstacles: int = param(4, ge=0, le=32, doc="obstacles each QP keeps off (the nearest)")
    comm_range_m: float = param(math.inf, gt=0.0,
                                doc="vehicles further apart than this do not exchange plans (m)")
    reference_accel_m_s2: float = param(
        1.0, gt=0.0, le=15.0,
        doc="the reference speeds up from rest and slows to rest at the goal at this "
            "(m/s^2): a target a horizon ahead stays reachable from hover")
    lead_s: float = param(2.0, gt=0.0, le=60.0,
                          doc="a vehicle's reference runs at most this far (in its time) "
                              "ahead of the vehicle (s)")
    min_terminal_steps: int = param(
        6, ge=1, le=200, doc="the terminal rows come no sooner than this many steps, so "
                             "that the goal stays reachable as it is neared")
    energy_about_hover: bool = param(
        True, doc="the control energy of u_z - g (true) or of u_z, seed 000's (false), "
                  "whose linear part rewards sinking between terminal points")
    position_weight: float = param(
        0.1, ge=0.0, le=1e3,
        doc="tracking cost on each step's distance from the reference (1/m^2, against the "
            "control energy's (m/s^2)^2); seed 000 has none")
    velocity_weight: float = param(
        0.5, ge=0.0, le=1e3, doc="... and on each step's velocity from the reference's")
    state_reset_m: float = param(
        2.0, ge=0.0, le=100.0,
        doc="a decision starts from the flown plan's position while the vehicle is this "
            "close to it, and from telemetry's beyond (m)")
    state_reset_m_s: float = param(
        3.0, ge=0.0, le=100.0,
        doc="a decision starts from the flown plan's velocity and attitude while the "
            "vehicle's velocity is this close to it, and from telemetry's, level, beyond (m/s)")
    feedforward_s: float = param(
        0.3, ge=0.0, le=2.0,
        doc="the setpoint's velocity is the plan's this far ahead: the autopilot's "
            "velocity loop lags its setpoint (s)")
    position_gain: float = param(1.0, ge=0.0, le=10.0,
                                 doc="P gain on the plan's position error (1/s)")
    give_way_deg: float = param(
        15.0, ge=0.0, le=45.0,
        doc="each pair's split plane turns by this about the vertical, the same way for "
            "both: a pair meeting head on both give way to the right, and a symmetric "
            "crossing turns into a roundabout instead of a deadlock (deg)")
    terminal_weight: float = param(
        1e4, gt=0.0, le=1e8,
        doc="the price of missing a terminal row, per m^2 (or (m/s)^2)")
    slack_weight: float = param(
        1e4, gt=0.0, le=1e8,
        doc="the price of each metre of separation a plan misses: it must outweigh the "
            "terminal rows' pull, or a goal inside an obstacle draws the plan in")
    separation_from_step: int = param(
        2, ge=1, le=200,
        doc="the first step with separation rows: in the linear model the start alone "
            "decides the position at step 1 (and the horizontal one to step 3)")
    separation_margin_m: float = param(
        2.0, ge=0.0, le=50.0,
        doc="the plans keep R plus this apart: room for the vehicles' tracking error (m)")
    floor_m: float = param(
        1.0, ge=0.0, le=100.0,
        doc="every plan keeps this far above the ground under the vehicle (the terrain "
            "where the mission has one): giving way, a plan may otherwise dive (m)")
    track_margin_sigma: float = param(2.0, ge=0.0, le=10.0,
                                      doc="a track's radius grows by this many sigmas")
    goal_aware_margin: bool = param(
        True, doc="an obstacle is kept no farther off than the nearest vehicle goal is from "
                  "its surface (false: d_safe_obstacle_m plus separation_margin_m always; a "
                  "goal nearer than that is never reached)")
    formulation: str = param(
        "sparse",
        doc="each vehicle's QP: 'sparse' (the states kept as variables, the dynamics as "
            "equality rows) or 'condensed' (the states eliminated: its 4N inputs and the "
            "separation rows' slacks, dense)")
    qp_solver: str = param(
        "osqp",
        doc="the QP solver: 'osqp' (ADMM, to eps, at most osqp_max_iter iterations) or "
            "'daqp' (dense active set, exact, at most osqp_max_iter active-set changes; "
            "the condensed form only)")
    eps: float = param(
        1e-2, gt=0.0, le=1.0,
        doc="OSQP's eps_abs and eps_rel: 1e-2 is a few centimetres off the optimum, at a "
            "fifth of 1e-3's iterations")
    osqp_max_iter: int = param(
        400, ge=25, le=100000,
        doc="OSQP's iteration cap per QP: a crowded crossing's QPs stop here, so that a "
            "decision's QPs stay within its interval")
    accept_residual: float = param(
        0.05, ge=0.0, le=10.0,
        doc="a QP stopped at the cap is kept if its rows are met to this (m, m/s); "
            "otherwise the vehicle falls back to its last plan")

    def __post_init__(self) -> None:
        if self.separation not in ("split", "nash"):
            raise ValueError(f"DmpcParams.separation must be 'split' or 'nash', "
                             f"got {self.separation!r}")
        if self.scheme not in ("gauss_seidel", "jacobi"):
            raise ValueError(f"DmpcParams.scheme must be 'gauss_seidel' or 'jacobi', "
                             f"got {self.scheme!r}")
        if self.formulation not in ("condensed", "sparse"):
            raise ValueError(f"DmpcParams.formulation must be 'condensed' or 'sparse', "
                             f"got {self.formulation!r}")
        if self.qp_solver not in ("daqp", "osqp"):
            raise ValueError(f"DmpcParams.qp_solver must be 'daqp' or 'osqp', "
                             f"got {self.qp_solver!r}")
        if self.formulation == "sparse" and self.qp_solver != "osqp":
            raise ValueError("DmpcParams: the sparse formulation is solved by 'osqp' "
                             f"(DAQP is a dense solver), got qp_solver {self.qp_solver!r}")




# The QP solves a decision's derived iteration cap aims at (one Nash iteration is one QP
# per vehicle; a decision after the first iterates from the last decision's plans moved
# on, with no pass without separation rows). At 12 vehicles, three iterations (36 QPs)
# took 30-410 ms a decision on a shared 2-core machine, within the 1 s interval; the
# split separation keeps R at every iteration, so fewer iterations cost convergence,
# not separation. Never fewer than MIN_ITERATIONS nor more than MAX_ITERATIONS.
QP_SOLVES_PER_DECISION = 40
MIN_ITERATIONS, MAX_ITERATIONS = 2, 10


@dataclass(frozen=True)
class Derived:
    """The values a flight uses where the parameters leave them to the planner, and the
    ones that follow from the parameters and the world (recorded in the diagnostics)."""

    steps: int  # N, the horizon in steps of dt_s
    plan_speed_m_s: float  # the plans' horizontal speed limit (the inscribed polygon's)
    cruise_speed_m_s: float
    max_iterations: int
    max_neighbours: int
    osqp_max_iter: int
    eps: float
    ready_in_s: float  # a decision takes over this long after it is asked for

    def record(self) -> dict[str, float | int]:
        return {k: (round(v, 6) if isinstance(v, float) else v)
                for k, v in asdict(self).items()}


def derive(params: DmpcParams, n_vehicles: int, v_max_m_s: float) -> Derived:
    """What ``params`` leave unset, for a fleet of ``n_vehicles`` with speed limit
    ``v_max_m_s``."""
    prm = params
    steps = max(2, int(round(prm.horizon_s / prm.dt_s)))
    # the polygon inscribed in speed_fraction v_max (its corners reach v_max / cos(pi / M)
    # otherwise), so that the setpoint, limited to v_max, keeps room for the feedback
    v_plan = prm.speed_fraction * v_max_m_s * math.cos(math.pi / prm.polygon_sides)
    # the reference no faster than the plans may fly (or its targets are out of reach,
    # and the soft terminal rows stall OSQP)
    cruise = 0.9 * v_plan if prm.cruise_speed_m_s is None else min(prm.cruise_speed_m_s,
                                                                    0.9 * v_plan)
    n = max(int(n_vehicles), 1)
    iters = (prm.max_iterations if prm.max_iterations is not None
             else max(MIN_ITERATIONS, min(MAX_ITERATIONS, QP_SOLVES_PER_DECISION // n)))
    return Derived(steps=steps, plan_speed_m_s=v_plan, cruise_speed_m_s=cruise,
                   max_iterations=iters, max_neighbours=min(prm.max_neighbours, n - 1),
                   osqp_max_iter=prm.osqp_max_iter, eps=prm.eps,
                   ready_in_s=prm.decision_s)
