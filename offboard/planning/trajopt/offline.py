"""Planning before take-off: a mission's task solved into a :class:`~offboard.planning.trajopt.planfile.Plan`.

:func:`task_from_mission` reads what the problem needs from a mission (each vehicle's
start, its goal, the formation, the world); :func:`solve_plan` solves it (hp-adaptive, or
one mesh) and samples the collocation polynomials onto the plan's uniform grid.

Each vehicle starts where the fleet hands it to the planner: above its home (its spawn
point, on the terrain where the mission has one) at the takeoff altitude, level and still.
A formation starts in its geometry about its leader (vehicle 0).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from offboard.common.airframe import Airframe, load_airframe
from offboard.common.geometry import NoFlyZone, Obstacle, Terrain, ground_down_m
from offboard.planning.trajopt.adaptive import (
    AdaptiveResult,
    MeshIteration,
    RefineSettings,
    segment_errors,
    solve_adaptive,
)
from offboard.planning.trajopt.formulation import FleetFormulation, Task
from offboard.planning.trajopt.mesh import Mesh
from offboard.planning.trajopt.model import QuadModel
from offboard.planning.trajopt.params import TrajectoryParams
from offboard.planning.trajopt.planfile import Plan
from offboard.planning.trajopt.transcription import IpoptIteration, IpoptSettings

__all__ = ["MissionLike", "task_from_mission", "Progress", "PlanResult", "solve_plan",
           "plan_grid", "params_of"]

Array = NDArray[np.float64]


class _Vehicle(Protocol):
    @property
    def name(self) -> str: ...
    @property
    def spawn_ned_m(self) -> tuple[float, float, float]: ...


class _PlannerConfig(Protocol):
    @property
    def kind(self) -> str: ...
    @property
    def params(self) -> Any: ...


class MissionLike(Protocol):
    """What planning reads of a mission (``offboard.mission.Mission`` has it all)."""

    @property
    def name(self) -> str: ...
    @property
    def source(self) -> str: ...
    @property
    def vehicles(self) -> Sequence[_Vehicle]: ...
    @property
    def takeoff_alt_m(self) -> float: ...
    @property
    def terrain(self) -> Terrain | None: ...
    @property
    def no_fly_zones(self) -> tuple[NoFlyZone, ...]: ...
    @property
    def known_obstacles(self) -> tuple[Obstacle, ...]: ...
    @property
    def offsets_array(self) -> Array | None: ...
    @property
    def planner(self) -> _PlannerConfig: ...

    def final_slots_ned_m(self) -> Array: ...


def params_of(mission: MissionLike) -> TrajectoryParams:
    """The mission's ``[planner.trajectory]`` (the defaults if its planner is another)."""
    p = mission.planner.params
    return p if isinstance(p, TrajectoryParams) else TrajectoryParams()


def task_from_mission(mission: MissionLike) -> Task:
    """Each vehicle's start (module docstring) and goal, the formation and the world."""
    spawn = np.array([v.spawn_ned_m for v in mission.vehicles], dtype=float)
    ground = ground_down_m(mission.terrain, spawn[:, 0], spawn[:, 1])
    start = spawn.copy()
    start[:, 2] = np.minimum(spawn[:, 2], ground) - mission.takeoff_alt_m
    offsets = mission.offsets_array
    if params_of(mission).problem == "leader_follower" and offsets is not None:
        start = start[0] + (offsets - offsets[0])
    static = tuple(o for o in mission.known_obstacles if not o.moving)
    return Task(tuple(v.name for v in mission.vehicles), start,
                np.asarray(mission.final_slots_ned_m(), dtype=float), np.zeros(len(spawn)),
                offsets, mission.terrain, tuple(mission.no_fly_zones), static)


@dataclass
class Progress:
    """Where a solve reports: each mesh's start, each IPOPT iteration, each mesh's end."""

    mesh_started: Callable[[int, Mesh, str], None] | None = None
    ipopt_iteration: Callable[[IpoptIteration], None] | None = None
    mesh_done: Callable[[MeshIteration], None] | None = None


@dataclass(frozen=True)
class PlanResult:
    plan: Plan
    result: AdaptiveResult
    formulation: FleetFormulation
    model: QuadModel


def plan_grid(tf_s: float, hz: float) -> Array:
    """A uniform grid from 0 to ``tf_s`` at ``hz`` or a little faster (both ends on it)."""
    k = max(2, math.ceil(tf_s * hz - 1e-9) + 1)
    return np.linspace(0.0, tf_s, k)


def solve_plan(task: Task, params: TrajectoryParams, mission_name: str = "",
               progress: Progress | None = None, airframe: Airframe | None = None,
               mission_source: str = "") -> PlanResult:
    """Solve ``task`` under ``params`` and sample the plan (see the module docstring)."""
    af = airframe if airframe is not None else load_airframe(params.airframe)
    form = FleetFormulation(task, params, af)
    pg = progress or Progress()
    mesh = Mesh.uniform(params.segments, params.degree)
    settings = RefineSettings(
        tolerance=params.tolerance,
        max_iterations=params.max_mesh_iterations if params.adaptive else 1,
        min_degree=params.min_degree, max_degree=params.max_degree,
        max_points=params.max_points)
    ipopt = IpoptSettings(tol=params.ipopt_tol, constr_viol_tol=params.ipopt_tol,
                          max_iter=params.ipopt_max_iter)

    def started(k: int, m: Mesh) -> None:
        if pg.mesh_started is not None:
            pg.mesh_started(k, m, form.describe())

    t0 = time.perf_counter()
    result = solve_adaptive(form, mesh, params.method, settings, ipopt,
                            on_iteration=pg.ipopt_iteration, on_mesh=pg.mesh_done,
                            on_start=started)
    solve_s = time.perf_counter() - t0
    sol = result.solution
    t = plan_grid(sol.tf_s, params.grid_hz)
    x, u = form.vehicle_states(sol, t)
    raw = form.unsaturated_inputs(sol, t)
    lim = form.limits
    size = np.maximum(np.abs(lim.u_min), np.abs(lim.u_max))
    past = np.maximum(raw - lim.u_max, lim.u_min - raw) / size
    errors = segment_errors(sol, math.inf)
    meta = {
        "mission": mission_name,
        "mission_source": mission_source,
        "vehicles": list(task.names),
        "problem": params.problem,
        "method": params.method,
        "adaptive": params.adaptive,
        "converged": result.converged,
        "tolerance": params.tolerance,
        "max_error": max(e.error for e in errors),
        "tf_s": sol.tf_s,
        "objective": sol.objective,
        "input_weight": params.input_weight if params.problem == "min_time" else 0.0,
        "solve_s": solve_s,
        "ipopt_status": sol.status,
        "mesh": {"breaks": list(sol.mesh.breaks), "degrees": list(sol.mesh.degrees),
                 "segments": sol.mesh.n_segments, "points": sol.mesh.n_points},
        "mesh_history": [{"iteration": it.index, "segments": it.mesh.n_segments,
                          "points": it.mesh.n_points, "max_error": it.max_error,
                          "tf_s": it.tf_s, "objective": it.objective,
                          "ipopt_iterations": it.ipopt_iterations,
                          "ipopt_status": it.ipopt_status, "solve_s": it.solve_s,
                          "split": it.split, "raised": it.raised}
                         for it in result.iterations],
        "slots": form.n_slots,
        "separation_pairs": sorted([list(p) for p in form.pairs]),
        "grid_hz": 1.0 / float(t[1] - t[0]),
        "input_overshoot_share": float(max(0.0, past.max())),
        "model": {"airframe": af.name, **asdict(form.model)},
        "bounds": {"velocity_m_s": lim.velocity_m_s, "tilt_rad": lim.tilt_rad,
                   "rate_rad_s": lim.rate_rad_s, "u_min": lim.u_min.tolist(),
                   "u_max": lim.u_max.tolist()},
        "start_ned_m": task.start_ned_m.tolist(),
        "goal_ned_m": task.goal_ned_m.tolist(),
    }
    return PlanResult(Plan(t, x, u, meta), result, form, form.model)
