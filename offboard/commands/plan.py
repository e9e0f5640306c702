"""``offboard plan MISSION.toml [-o PLAN.npz] [--verify | --verify-only]``.

Solves the mission's ``[planner.trajectory]`` problem before take-off and writes the plan
file that ``offboard fly`` flies (``[planner.trajectory] plan``). While it solves it prints
each mesh as it starts, IPOPT's progress on it (about once a second: the iteration, the
objective, the largest constraint violation) and each mesh's outcome (its largest
dynamics error against the tolerance, t_f, and how the next mesh was made).

``--verify`` checks the new plan independently of the collocation
(:mod:`offboard.planning.trajopt.verify`); ``--verify-only`` checks the plan file that is
there without solving. Exit codes: 0 solved (and verified); 1 the solve did not converge
or the verification failed (the plan is written all the same, so that it can be looked
at); 2 bad input.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from offboard.common.cliargs import CliError, check_output_file

if TYPE_CHECKING:
    from offboard.planning.trajopt.formulation import Task
    from offboard.planning.trajopt.params import TrajectoryParams

__all__ = ["add_parser", "plan_command"]

EXIT_OK, EXIT_FAILED = 0, 1


def add_parser(sub: argparse._SubParsersAction) -> None:
    pl = sub.add_parser("plan", help="solve a mission's trajectory optimisation before "
                                     "take-off (pseudospectral collocation, IPOPT) and write "
                                     "the plan that offboard fly flies")
    pl.add_argument("mission", type=Path, help="mission file (TOML) with [planner.trajectory]")
    pl.add_argument("-o", "--out", type=Path, default=None,
                    help="the plan file (default: the mission's [planner.trajectory] plan, "
                         "else MISSION.plan.npz beside it)")
    how = pl.add_mutually_exclusive_group()
    how.add_argument("--verify", action="store_true",
                     help="then check the plan independently: RK4 on the nonlinear model "
                          "over each grid interval, the bounds on the dense grid, "
                          "clearances, separation, final state")
    how.add_argument("--verify-only", action="store_true",
                     help="check the plan file that is there, without solving")
    pl.add_argument("--quiet", action="store_true", help="no progress lines, only the result")


class _Printer:
    """Progress lines: every mesh, IPOPT's iterations at most once a second."""

    def __init__(self, out: TextIO, quiet: bool) -> None:
        self.out, self.quiet = out, quiet
        self._last = -math.inf
        self._mesh = 0

    def line(self, text: str) -> None:
        if not self.quiet:
            print(text, file=self.out, flush=True)

    def mesh_started(self, k: int, mesh: object, what: str) -> None:
        self._mesh = k
        self._last = -math.inf
        m = mesh
        self.line(f"mesh {k}: {getattr(m, 'n_segments', '?')} segments, "
                  f"{getattr(m, 'n_points', '?')} points per slot; {what}")

    def ipopt(self, it: object) -> None:
        now = time.monotonic()
        if now - self._last < 1.0:
            return
        self._last = now
        self.line(f"  mesh {self._mesh}, IPOPT iteration {getattr(it, 'iteration', 0)}: "
                  f"objective {getattr(it, 'objective', math.nan):.6g}, "
                  f"largest violation {getattr(it, 'infeasibility', math.nan):.2e}")

    def mesh_done(self, it: object) -> None:
        g = getattr
        nxt = (f"; next mesh: {g(it, 'split')} split, {g(it, 'raised')} raised"
               if g(it, "split") or g(it, "raised") else "")
        self.line(f"mesh {g(it, 'index')} done: largest dynamics error {g(it, 'max_error'):.2e}, "
                  f"t_f {g(it, 'tf_s'):.4f} s, objective {g(it, 'objective'):.6g}, "
                  f"{g(it, 'ipopt_iterations')} IPOPT iterations ({g(it, 'ipopt_status')}), "
                  f"{g(it, 'solve_s'):.1f} s{nxt}")


def _plan_path(args: argparse.Namespace, mission_path: Path, configured: Path | None) -> Path:
    if args.out is not None:
        return Path(args.out)
    if configured is not None:
        return configured
    return mission_path.with_suffix(".plan.npz")


def plan_command(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    from offboard.mission import MissionError, load_mission
    from offboard.planning.trajopt.offline import Progress, params_of, solve_plan, task_from_mission

    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        raise CliError("", str(exc)) from None
    except OSError as exc:
        raise CliError("mission", f"{args.mission}: {exc.strerror or exc}") from None
    if mission.planner.kind != "trajectory":
        raise CliError("mission", f"{args.mission}: [planner] kind is "
                                  f"{mission.planner.kind!r}; offboard plan solves "
                                  f"[planner.trajectory] (kind = \"trajectory\")")
    params = params_of(mission)
    path = _plan_path(args, args.mission, params.plan)
    task = task_from_mission(mission)
    if args.verify_only:
        return _verify(path, task, params, out)
    check_output_file(path, "--out")
    pr = _Printer(out, args.quiet)
    pr.line(f"plan: {mission.name}, {task.n} vehicles, {params.problem} by {params.method} "
            f"collocation ({'hp-adaptive to ' + format(params.tolerance, 'g') if params.adaptive else 'one mesh'})")
    try:
        res = solve_plan(task, params, mission.name,
                         Progress(pr.mesh_started, pr.ipopt, pr.mesh_done),
                         mission_source=str(args.mission))
    except ValueError as exc:  # a problem that cannot be posed (the airframe, the bounds)
        raise CliError("mission", f"{args.mission}: {exc}") from None
    from offboard.planning.trajopt.planfile import save_plan

    path.parent.mkdir(parents=True, exist_ok=True)
    save_plan(res.plan, path)
    meta = res.plan.meta
    converged = bool(meta["converged"])
    print(f"plan: {path}: t_f {meta['tf_s']:.4f} s, objective {meta['objective']:.6g}, "
          f"{meta['mesh']['segments']} segments / {meta['mesh']['points']} points, largest "
          f"dynamics error {meta['max_error']:.2e} (tolerance {meta['tolerance']:g}), "
          f"solved in {meta['solve_s']:.1f} s"
          + ("" if converged else "; NOT CONVERGED to the tolerance"), file=out, flush=True)
    code = EXIT_OK if converged and meta["ipopt_status"] == "Solve_Succeeded" else EXIT_FAILED
    if code != EXIT_OK and converged:
        print(f"plan: IPOPT ended with {meta['ipopt_status']}", file=out)
    if args.verify:
        return max(code, _verify(path, task, params, out))
    return code


def _verify(path: Path, task: Task, params: TrajectoryParams, out: TextIO) -> int:
    from offboard.common.airframe import load_airframe
    from offboard.planning.trajopt.formulation import Limits
    from offboard.planning.trajopt.model import QuadModel
    from offboard.planning.trajopt.planfile import PlanError, load_plan
    from offboard.planning.trajopt.verify import verify_plan

    if not path.is_file():
        raise CliError("--out", f"{path}: no such plan file (offboard plan MISSION -o {path} "
                                "writes it)")
    try:
        plan = load_plan(path)
    except PlanError as exc:
        raise CliError("--out", str(exc)) from None
    af = load_airframe(params.airframe)
    model = QuadModel.from_airframe(af, drag=params.drag)
    try:
        v = verify_plan(plan, task, params, model, Limits.of(af, params))
    except ValueError as exc:
        raise CliError("--out", f"{path}: {exc}") from None
    for line in v.lines():
        print(f"verify: {line}", file=out)
    return EXIT_OK if v.passed else EXIT_FAILED
