"""The ``trajectory`` planner: fly a plan computed before take-off (``offboard plan``).

The plan file is read once, when the planner is built (``[planner.trajectory] plan``, a
path relative to the mission file); ``plan()`` reads nothing. The plan's clock starts at
the mission's start (the planner's reset). At plan time ``tau`` each vehicle is sent the
plan's velocity as feed-forward with position feedback::

    v_cmd = v_plan(tau + lead_s) + sat(k_p (p_plan(tau) - p), max_correction_m_s)
    yaw   = psi_plan(tau)                          (or NaN: keep the heading)

linear between the plan's samples, and the plan's last point (still) after its end. The
velocity is taken ``lead_s`` ahead because the autopilot flies a velocity setpoint through
its velocity loop, close to a first-order lag of ``1/K`` (PX4: ``MPC_XY_VEL_P_ACC`` = 1.8
/s, so 0.55 s): a plan that accelerates at ``a`` would otherwise be flown ``a/K`` slower,
and seed 003's, at up to 7 m/s^2, falls 3.5 m behind. The
tracking error ``|p_plan(tau) - p|`` is the tick's diagnostics (``tracking_error_m``, the
largest over the active vehicles, and ``tracking_error_mean_m``), recorded with every
tick. The planner keeps no safety margins of its own: its command passes the safety layer
like every planner's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from offboard.domain import Diagnostics, FleetState, Setpoints, World
from offboard.planning.base import PlannerContext
from offboard.planning.trajopt.params import TrajectoryParams
from offboard.planning.trajopt.planfile import Plan, PlanError, load_plan

__all__ = ["TrajectoryPlanner", "PlanNotFlyable"]

Array = NDArray[np.float64]


class PlanNotFlyable(RuntimeError):
    """The plan file is missing, unreadable, or not a plan for this mission's fleet."""


class TrajectoryPlanner:
    name = "trajectory"

    def __init__(self, params: TrajectoryParams, ctx: PlannerContext) -> None:
        self.params = params
        self.plan_data = self._load(params.plan, ctx.names)
        p = self.plan_data
        self._pos = np.ascontiguousarray(p.state[:, :, 0:3].transpose(1, 0, 2))  # (K, V, 3)
        self._vel = np.ascontiguousarray(p.state[:, :, 3:6].transpose(1, 0, 2))
        self._yaw = np.unwrap(p.state[:, :, 8], axis=1).T.copy()  # (K, V)
        self._dt = p.dt_s
        self._t0: float | None = None
        self.tracking_error_max_m = 0.0

    @staticmethod
    def _load(path: Path | None, names: tuple[str, ...]) -> Plan:
        if path is None:
            raise PlanNotFlyable("[planner.trajectory] plan is not set: give the plan file "
                                 "(offboard plan MISSION -o PLAN.npz writes one)")
        if not path.is_file():
            raise PlanNotFlyable(f"[planner.trajectory] plan: no such file: {path} (offboard "
                                 f"plan MISSION -o {path} writes it)")
        try:
            plan = load_plan(path)
        except PlanError as exc:
            raise PlanNotFlyable(str(exc)) from None
        if plan.names != names:
            raise PlanNotFlyable(f"{path}: the plan is for vehicles {list(plan.names)}, the "
                                 f"mission has {list(names)}")
        return plan

    def reset(self, fleet: FleetState, world: World) -> None:
        self._t0 = fleet.t_s
        self.tracking_error_max_m = 0.0

    def reference(self, tau_s: float) -> tuple[Array, Array, Array]:
        """(pos (V, 3), vel (V, 3), yaw (V,)) of the plan at plan time ``tau_s``; before
        the start the first sample, after the end the last point, still."""
        k_last = len(self._pos) - 1
        if tau_s >= self.plan_data.tf_s:
            return self._pos[k_last], np.zeros_like(self._vel[k_last]), self._yaw[k_last]
        s = max(tau_s, 0.0) / self._dt
        k = min(int(s), k_last - 1)
        a = s - k
        pos = (1.0 - a) * self._pos[k] + a * self._pos[k + 1]
        vel = (1.0 - a) * self._vel[k] + a * self._vel[k + 1]
        yaw = (1.0 - a) * self._yaw[k] + a * self._yaw[k + 1]
        return pos, vel, yaw

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        if self._t0 is None:
            self._t0 = t_s
        tau = t_s - self._t0
        p = self.params
        pos, _vel, yaw = self.reference(tau)
        vel = self.reference(tau + p.lead_s)[1] if tau < self.plan_data.tf_s else _vel
        err = pos - fleet.pos_ned_m
        corr = p.position_gain * err
        size = np.linalg.norm(corr, axis=1, keepdims=True)
        cap = p.max_correction_m_s
        corr = np.where(size > cap, corr * (cap / np.maximum(size, 1e-12)), corr)
        cmd = vel + corr
        dist = np.linalg.norm(err, axis=1)
        active = fleet.active & np.isfinite(dist)
        worst = float(dist[active].max()) if active.any() else math.nan
        if math.isfinite(worst):
            self.tracking_error_max_m = max(self.tracking_error_max_m, worst)
        diagnostics: Diagnostics = {
            "plan_time_s": float(tau),
            "plan_done": bool(tau >= self.plan_data.tf_s),
            "tracking_error_m": worst,
            "tracking_error_mean_m": float(dist[active].mean()) if active.any() else math.nan,
        }
        yaw_cmd = (np.mod(np.asarray(yaw, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
                   if p.yaw == "plan" else np.full(fleet.n, np.nan))
        return Setpoints(cmd, yaw_cmd, diagnostics)
