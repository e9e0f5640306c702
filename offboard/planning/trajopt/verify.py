"""Verification of a plan, independent of the collocation that made it.

From the plan's arrays alone (its grid, states and inputs), the planning model and the
mission's world:

* **defects**: over each grid interval ``[t_k, t_k+1]`` the plan's inputs (linear between
  the two samples) are integrated with RK4 on the nonlinear model, at 1 kHz or finer,
  from the plan's state at ``t_k``; the defect is the integrated state at ``t_k+1`` minus
  the plan's. Each interval starts again from the plan: the attitude dynamics are
  open-loop unstable, so one integration over the whole horizon would measure their
  sensitivity, not the plan's feasibility;
* **bounds** on the dense grid (velocity, tilt, rates, inputs), as a share of each bound;
* **clearances**: terrain (height above it), no-fly zones and declared static obstacles
  (distance to the boundary), the least separation between vehicles;
* **the final-state error** against the mission's goal (the plan's last state and the
  last interval's integration, the larger), and for a formation its geometry error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from offboard.common.geometry import no_fly_clearance_m, obstacle_clearance_m
from offboard.planning.trajopt.formulation import Limits, Task
from offboard.planning.trajopt.model import QuadModel
from offboard.planning.trajopt.params import TrajectoryParams
from offboard.planning.trajopt.planfile import Plan

__all__ = ["Verification", "BoundCheck", "verify_plan", "integrate_intervals"]

Array = NDArray[np.float64]
_GROUPS = (("position", slice(0, 3), "m"), ("velocity", slice(3, 6), "m/s"),
           ("attitude", slice(6, 9), "rad"), ("rates", slice(9, 12), "rad/s"))


@dataclass(frozen=True)
class BoundCheck:
    """The worst approach to one bound on the dense grid."""

    quantity: str
    bound: float  # the bound's size
    worst: float  # the largest |value| reached
    share: float  # how far past the bound, as a share of it (<= 0: within)
    vehicle: int
    t_s: float


@dataclass(frozen=True)
class Verification:
    defects: dict[str, float]  # the largest per group (position m, velocity m/s, ...)
    defect_at: dict[str, tuple[int, float]]  # (vehicle, t_s) of each
    position_drift_bound_m: float  # sum |dp_k| + |dv_k| (t_f - t_k+1), the worst vehicle
    bounds: tuple[BoundCheck, ...]
    final_position_error_m: float
    final_velocity_error_m_s: float
    min_separation_m: float | None
    terrain_clearance_m: float | None
    no_fly_clearance_m: float | None
    obstacle_clearance_m: float | None
    formation_error_m: float | None
    input_overshoot_share: float | None  # the input polynomials before saturation (meta)
    substeps: int
    failures: tuple[str, ...] = field(default_factory=tuple)

    @property
    def passed(self) -> bool:
        return not self.failures

    @property
    def worst_bound_share(self) -> float:
        return max((b.share for b in self.bounds), default=-math.inf)

    def lines(self) -> list[str]:
        """The report, one line per figure."""
        out = [f"defects (RK4 at {self.substeps} steps per interval, from each sample): "
               + ", ".join(f"{name} {self.defects[name]:.2e} {unit}"
                           for name, _, unit in _GROUPS)]
        out.append(f"position drift bound over the horizon: {self.position_drift_bound_m:.3f} m")
        worst = max(self.bounds, key=lambda b: b.share, default=None)
        if worst is not None:
            over = [b for b in self.bounds if b.share > 0.0]
            out.append(f"bounds on the dense grid: worst {worst.quantity} {worst.worst:.4g} of "
                       f"{worst.bound:.4g} ({100.0 * worst.share:+.2f} %)"
                       + (f"; past their bound: {', '.join(b.quantity for b in over)}"
                          if over else "; none past its bound"))
        if self.input_overshoot_share is not None:
            out.append(f"input polynomials before saturation: at most "
                       f"{100.0 * self.input_overshoot_share:.1f} % past a bound")
        out.append(f"final state error: position {self.final_position_error_m:.4f} m, "
                   f"velocity {self.final_velocity_error_m_s:.4f} m/s")
        for label, v in (("least separation", self.min_separation_m),
                         ("terrain clearance", self.terrain_clearance_m),
                         ("no-fly zone clearance", self.no_fly_clearance_m),
                         ("obstacle clearance", self.obstacle_clearance_m),
                         ("formation geometry error", self.formation_error_m)):
            if v is not None:
                out.append(f"{label}: {v:.4f} m")
        out.append("verification: " + ("PASSED" if self.passed else
                                       "FAILED: " + "; ".join(self.failures)))
        return out


def integrate_intervals(model: QuadModel, t_s: Array, state: Array, control: Array,
                        substeps: int) -> Array:
    """(V, K - 1, 12) each interval's RK4 end state from the plan's state at its start, the
    input linear between the interval's samples."""
    v, k, _ = state.shape
    dt = float(t_s[1] - t_s[0])
    h = dt / substeps
    x = state[:, :-1].reshape(-1, 12).copy()
    u0 = control[:, :-1].reshape(-1, 4)
    du = (control[:, 1:] - control[:, :-1]).reshape(-1, 4)

    def u_at(frac: float) -> Array:
        return u0 + frac * du

    for j in range(substeps):
        a, m, b = j / substeps, (j + 0.5) / substeps, (j + 1) / substeps
        k1 = model.xdot_np(x, u_at(a))
        k2 = model.xdot_np(x + 0.5 * h * k1, u_at(m))
        k3 = model.xdot_np(x + 0.5 * h * k2, u_at(m))
        k4 = model.xdot_np(x + h * k3, u_at(b))
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x.reshape(v, k - 1, 12)


def _bound_checks(plan: Plan, limits: Limits) -> list[BoundCheck]:
    x, u, t = plan.state, plan.control, plan.t_s
    checks = []
    names = ["velocity north", "velocity east", "velocity down", "roll", "pitch",
             "roll rate", "pitch rate", "yaw rate"]
    cols = [3, 4, 5, 6, 7, 9, 10, 11]
    sizes = [limits.velocity_m_s] * 3 + [limits.tilt_rad] * 2 + [limits.rate_rad_s] * 3
    series = [(names[i], x[:, :, c], -sizes[i], sizes[i]) for i, c in enumerate(cols)]
    for k, label in enumerate(("U1", "U2", "U3", "U4")):
        series.append((label, u[:, :, k], float(limits.u_min[k]), float(limits.u_max[k])))
    for label, val, lo, hi in series:
        size = max(abs(lo), abs(hi))
        over = np.maximum(val - hi, lo - val)  # > 0 past a bound
        vi, ki = np.unravel_index(int(np.argmax(over)), over.shape)
        worst = float(np.abs(val).max())
        checks.append(BoundCheck(label, size, worst, float(over[vi, ki]) / size, int(vi),
                                 float(t[ki])))
    return checks


def verify_plan(plan: Plan, task: Task, params: TrajectoryParams, model: QuadModel,
                limits: Limits, min_substep_hz: float = 1000.0) -> Verification:
    """Check ``plan`` for ``task`` (module docstring); the limits the verification asks are
    ``params``' ``verify_*`` and its ``separation_m``."""
    if plan.n_vehicles != task.n:
        raise ValueError(f"the plan has {plan.n_vehicles} vehicles, the mission {task.n}")
    t, x, u = plan.t_s, plan.state, plan.control
    substeps = max(1, math.ceil(plan.dt_s * min_substep_hz - 1e-9))
    ends = integrate_intervals(model, t, x, u, substeps)
    defect = ends - x[:, 1:]
    defect[:, :, 8] = (defect[:, :, 8] + math.pi) % (2.0 * math.pi) - math.pi  # yaw
    defects, at = {}, {}
    for name, sl, _ in _GROUPS:
        mag = np.linalg.norm(defect[:, :, sl], axis=2)
        vi, ki = np.unravel_index(int(np.argmax(mag)), mag.shape)
        defects[name] = float(mag[vi, ki])
        at[name] = (int(vi), float(t[ki + 1]))
    remaining = plan.tf_s - t[1:]
    drift = (np.linalg.norm(defect[:, :, 0:3], axis=2)
             + np.linalg.norm(defect[:, :, 3:6], axis=2) * remaining[None, :]).sum(axis=1)
    bounds = _bound_checks(plan, limits)
    goal = task.goal_ned_m
    final_p = max(float(np.linalg.norm(x[:, -1, 0:3] - goal, axis=1).max()),
                  float(np.linalg.norm(ends[:, -1, 0:3] - goal, axis=1).max()))
    final_v = max(float(np.linalg.norm(x[:, -1, 3:6], axis=1).max()),
                  float(np.linalg.norm(ends[:, -1, 3:6], axis=1).max()))
    pos = x[:, :, 0:3]
    flat = pos.reshape(-1, 3)
    sep = None
    if task.n >= 2:
        sep = math.inf
        for i in range(task.n):
            d = np.linalg.norm(pos[i + 1:] - pos[i][None], axis=2)
            if d.size:
                sep = min(sep, float(d.min()))
    terrain = None
    if task.terrain is not None:
        terrain = float((-flat[:, 2] - task.terrain.height_m(flat[:, 0], flat[:, 1])).min())
    zones = None
    if task.no_fly_zones:
        zones = float(no_fly_clearance_m(flat, task.no_fly_zones).min())
    obstacles = None
    if task.obstacles:
        obstacles = float(obstacle_clearance_m(flat, task.obstacles, 0.0).min())
    formation = None
    if params.problem == "leader_follower" and task.offsets_ned_m is not None:
        off = np.asarray(task.offsets_ned_m, dtype=float)
        want = off - off[0]
        err_plan = np.linalg.norm(pos - pos[0:1] - want[:, None, :], axis=2).max()
        endp = ends[:, :, 0:3]
        err_ends = np.linalg.norm(endp - endp[0:1] - want[:, None, :], axis=2).max()
        formation = float(max(err_plan, err_ends))
    overshoot = plan.meta.get("input_overshoot_share")
    failures = []
    if drift.max() > params.verify_drift_m:
        worst = int(np.argmax(drift))
        failures.append(f"the plan's inputs do not fly its states: position drift bound "
                        f"{float(drift[worst]):.3f} m > {params.verify_drift_m} m (vehicle "
                        f"{worst}; "
                        f"largest position defect {defects['position']:.2e} m at t = "
                        f"{at['position'][1]:.2f} s)")
    for b in bounds:
        if b.share > params.verify_bound_share:
            failures.append(f"{b.quantity} {100.0 * b.share:.2f} % past its bound "
                            f"(vehicle {b.vehicle}, t = {b.t_s:.2f} s)")
    if final_p > params.verify_final_m:
        failures.append(f"final position error {final_p:.3f} m > {params.verify_final_m} m")
    if sep is not None and params.separation_m > 0.0 and sep < params.separation_m:
        failures.append(f"separation {sep:.3f} m < {params.separation_m} m")
    if terrain is not None and terrain < params.verify_clearance_m:
        failures.append(f"terrain clearance {terrain:.2f} m < {params.verify_clearance_m} m")
    if zones is not None and zones < 0.0:
        failures.append(f"a vehicle enters a no-fly zone ({zones:.2f} m)")
    if obstacles is not None and obstacles < 0.0:
        failures.append(f"a vehicle touches an obstacle ({obstacles:.2f} m)")
    if formation is not None and formation > params.verify_formation_m:
        failures.append(f"formation geometry error {formation:.3f} m > "
                        f"{params.verify_formation_m} m")
    return Verification(defects, at, float(drift.max()), tuple(bounds), final_p, final_v,
                        sep, terrain, zones, obstacles, formation,
                        None if overshoot is None else float(overshoot), substeps,
                        tuple(failures))
