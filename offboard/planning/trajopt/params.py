"""``[planner.trajectory]``: the plan to fly, the problem ``offboard plan`` solves for it,
and how the plan is flown.

Every field has a default; the seeds' missions set what their seed gives. Where a seed is
silent the default is this project's choice, said in its ``doc``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from offboard.planning.params import param

__all__ = ["TrajectoryParams"]


@dataclass(frozen=True)
class TrajectoryParams:
    # --- the plan file
    plan: Path | None = param(
        None, doc="the plan file (npz) that offboard plan writes and offboard fly flies, "
                  "relative to the mission file")
    # --- the problem
    problem: Literal["min_time", "leader_follower"] = param(
        "min_time", doc="min_time: every vehicle to its goal in the least common time "
                        "(seed 003); leader_follower: the formation as one rigid body, "
                        "planned as its leader, at a fixed time with an energy cost (seed 001)")
    method: Literal["radau", "gauss"] = param(
        "radau", doc="collocation at Legendre-Gauss-Radau (radau) or Legendre-Gauss "
                     "(gauss, terminal state by Gauss quadrature) points")
    adaptive: bool = param(True, doc="hp-adaptive mesh refinement to the tolerance "
                                     "(false: one solve on the first mesh)")
    segments: int = param(10, ge=1, le=500, doc="segments of the first mesh")
    degree: int = param(4, ge=1, le=40, doc="collocation points per segment of the first mesh")
    tolerance: float = param(1e-3, gt=0.0, lt=1.0,
                             doc="largest relative dynamics error of a segment (GPOPS-II's "
                                 "default, 1e-3)")
    max_mesh_iterations: int = param(10, ge=1, le=50, doc="mesh refinements at most")
    min_degree: int = param(3, ge=1, le=20, doc="degree of a segment made by a split")
    max_degree: int = param(10, ge=2, le=40, doc="a segment is split rather than raised past it")
    max_points: int = param(3000, ge=10, doc="collocation points a mesh may reach per vehicle "
                                             "slot")
    ipopt_tol: float = param(1e-8, gt=0.0, lt=1e-2, doc="IPOPT's tol and constr_viol_tol")
    ipopt_max_iter: int = param(3000, ge=1, doc="IPOPT's max_iter per mesh")
    airframe: str = param("seed003_0p625kg", doc="the planning model's airframe (bundled "
                                                 "name or a .toml path)")
    drag: bool = param(True, doc="the airframe's linear and rotational drag in the model "
                                 "(seed 003 neglects it)")
    rotor_speed_max_rad_s: float | None = param(
        None, gt=0.0, doc="omega_max for seed 003's input bounds U1 <= 4 kF w^2, "
                          "|U2|, |U3| <= sqrt(2) kF l w^2, |U4| <= 2 kM w^2 (default: the "
                          "airframe's)")
    input_max: tuple[float, ...] | None = param(
        None, shape=(4,), gt=0.0, doc="U1..U4 upper bounds (N, N m) given directly (seed "
                                      "001's table); the lower ones are 0 and -U2..-U4")
    velocity_max_m_s: float = param(5.0, gt=0.0, doc="|v| on each axis (seed 003: 5 m/s)")
    tilt_max_rad: float = param(math.pi / 9.0, gt=0.0, lt=1.5,
                                doc="|roll|, |pitch| (seed 003: pi/9)")
    rate_max_rad_s: float = param(2.0, gt=0.0,
                                  doc="|p|, |q|, |r| (seed 003 bounds them without a value: "
                                      "2 rad/s, about half the simulator's 220 deg/s)")
    final_attitude: Literal["free", "level"] = param(
        "free", doc="free: attitude and rates free at the goal (seed 003); level: level and "
                    "still (seed 001's specified final attitude)")
    final_yaw_rad: float | None = param(None, doc="the final yaw with level (default free)")
    final_time_s: float | None = param(
        None, gt=0.0, doc="fixed final time (seed 001: 330 s); none: minimised (min_time)")
    max_time_s: float = param(120.0, gt=0.0, doc="a free final time's upper bound")
    input_weight: float = param(
        1e-2, ge=0.0, doc="min_time: J = t_f + w (1/V) integral of sum_i |u_i|^2 dt, u_i the "
                          "inputs of vehicle i about hover over their bounds; it makes the "
                          "bang-bang thrust and torques continuous, so that the hp refinement "
                          "converges (0: t_f alone). It moves t_f by at most w times the "
                          "unregularised plan's integral; seed 003: +0.56 ms (0.008 %) at 1e-2")
    separation_m: float = param(0.5, ge=0.0, doc="d_min between any two vehicles (seed 003)")
    separation_watch_m: float = param(
        1.0, ge=0.0, doc="a pair's separation enters the NLP once it comes within d_min + "
                         "this (on the straight-line guess or a solution)")
    reduce_translates: bool = param(
        True, doc="vehicles whose tasks are translates of one another (same start state and "
                  "move, no terrain, zones or obstacles) share one slot of the NLP until a "
                  "pair of them comes near")
    terrain_clearance_m: float = param(
        6.0, ge=0.0, doc="height above the terrain every vehicle keeps in the NLP (seed "
                         "001 asks > 5 m; 1 m more covers the grid between points)")
    obstacle_margin_m: float = param(2.0, ge=0.0, doc="distance kept from no-fly zones and "
                                                      "declared static obstacles")
    load_factor_max: float = param(
        0.5, gt=0.0, doc="n_max of seed 001's turn limit |v x a| <= n_max g |v| (its value "
                         "is not given)")
    grid_hz: float = param(100.0, ge=50.0, le=2000.0, doc="the plan's uniform sample rate")
    # --- verification limits
    verify_bound_share: float = param(0.01, ge=0.0, doc="a bound may be passed by this share "
                                                        "of its size on the dense grid")
    verify_final_m: float = param(0.1, gt=0.0, doc="final position error allowed (m)")
    verify_clearance_m: float = param(5.0, ge=0.0, doc="terrain clearance the verification "
                                                       "asks (m)")
    verify_formation_m: float = param(0.05, gt=0.0, doc="formation geometry error allowed (m)")
    verify_drift_m: float = param(
        0.1, gt=0.0, doc="the position drift bound over the horizon allowed (m): each grid "
                         "interval's position defect plus its velocity defect carried to "
                         "t_f, summed; the plan's state is then within this of what its "
                         "inputs fly, the final position error's own size (seed 003)")
    # --- flying the plan
    position_gain: float = param(1.0, ge=0.0, le=10.0,
                                 doc="P gain on the plan's position, on top of its velocity "
                                     "(1/s)")
    max_correction_m_s: float = param(2.0, ge=0.0, doc="largest feedback part of a command")
    lead_s: float = param(0.55, ge=0.0, le=2.0,
                          doc="the velocity sent is the plan's this far ahead, so that the "
                              "autopilot's velocity loop, a lag of about 1/K (PX4's "
                              "MPC_XY_VEL_P_ACC, 1.8 /s), flies the plan's velocity now (s)")
    yaw: Literal["plan", "keep"] = param("plan", doc="fly the plan's yaw, or keep the heading")

    def __post_init__(self) -> None:
        if self.min_degree > self.max_degree:
            raise ValueError("min_degree must not pass max_degree")
        if self.problem == "leader_follower" and self.final_time_s is None:
            raise ValueError("leader_follower needs final_time_s (its time of arrival)")
