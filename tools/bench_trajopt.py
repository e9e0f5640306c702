"""Benchmark of the trajectory optimiser on seed 003 beside MAPTOR, from one run, and
seed 001's solve time.

    python tools/bench_trajopt.py [--maptor-python /path/to/python] [--maptor-cap-s 1200]
                                  [--maptor-tf-cap-s 600] [--tf-mesh-iterations 6]
                                  [--no-maptor] [--no-seed001]

MAPTOR (an hp-adaptive Radau pseudospectral solver on CasADi and IPOPT) is an optional,
benchmark-only dependency: ``pip install -e '.[bench]'`` puts it beside the project, or
``--maptor-python`` names another interpreter that has it (it needs only maptor, with its
casadi, numpy and scipy; not this project). By default the current interpreter runs it if
``import maptor`` works there; otherwise MAPTOR is skipped with a message.

1. This project: seed 003 (``config/missions/seed003_reconfiguration.toml``) solved by
   ``offline.solve_plan`` as ``offboard plan`` solves it (J = t_f + w * inputs squared,
   hp-adaptive Radau to the tolerance 1e-3), then checked by the independent verification
   (``verify.verify_plan``, as ``offboard plan --verify``): t_f*, the final mesh, the solve
   time (wall and CPU), the verification's figures. Then t_f alone (``input_weight = 0``):
   its refinement does not converge (the inputs are bang-bang, every mesh finds new
   switches), so it is capped at ``--tf-mesh-iterations`` meshes and what it reached is
   printed beside the optimum the finest meshes give, 7.3772 s.
2. MAPTOR on the same problem, in a child process (killed at its cap; each mesh it solves
   is printed as it ends, so a capped run still shows how far it got). The six drones of
   seed 003 are translates of one another (the same start state and the same move) and
   their separation constraint is never binding (their least separation is 3.0 m against
   d_min = 0.5 m), so the fleet's problem separates: each drone's own minimum-time
   problem has the fleet's t_f*, and MAPTOR solves one drone (d1) from hover at its start
   to rest at its goal, 30 m north, 30 m east and 30 m up. The same 12-state dynamics
   (``model.QuadModel.xdot`` on the seed 003 airframe, drag off as the mission says,
   written out again in plain CasADi for the child and checked against the project's at
   random points), the same bounds (inputs by ``formulation.input_bounds`` from the
   mission's omega_max, |v| <= 5 m/s per axis, |roll|, |pitch| <= pi/9, |yaw| <= 2 pi,
   rates <= 2 rad/s; the final attitude and rates free), the same first mesh (10
   intervals of 4 points) and degree range (3..10), the same first guess (the straight
   line at constant velocity, level, in hover, t_f = 8 s), the same IPOPT settings and the
   same tolerance, 1e-3, which MAPTOR measures as this project does (the largest state
   error of an interval over 1 + max |x_s|, states in SI units). Both objectives: t_f
   alone, and t_f + the project's penalty with the same weight, per drone
   ``w * integral |(U - U_hover) / span|^2 dt`` (the fleet's ``(w / V) sum_i`` over V
   drones that all fly the same inputs). Printed: MAPTOR's t_f*, its mesh, its wall time,
   its status, and the ratios of t_f and of solve time to this project's.

The two refinements differ (this project integrates the collocation residual with the
exact LGR quadrature, MAPTOR simulates each interval with scipy's RK45 forward and
backward), so "within the tolerance" is each solver's own verdict; the t_f figures are
comparable on their own.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tools.benchlib import machine_line, positive  # noqa: E402

SEED003 = REPO / "config" / "missions" / "seed003_reconfiguration.toml"
SEED001 = REPO / "config" / "missions" / "seed001_formation.toml"
TF_UNREGULARISED_S = 7.3772  # t_f alone, the refinement run to 0.14 ms segments (the docs)
AGREE_SHARE = 1e-3  # t_f "agrees" within 0.1 %


# ---------------------------------------------------------------- this project
def _ours(params: Any, task: Any, name: str, label: str) -> dict[str, Any]:
    """Solve, verify, print; the figures for the comparison."""
    from offboard.planning.trajopt.offline import Progress, solve_plan
    from offboard.planning.trajopt.verify import verify_plan

    def mesh_done(it: Any) -> None:
        print(f"    mesh {it.index}: {it.mesh.n_segments} segments / {it.mesh.n_points} "
              f"points, largest error {it.max_error:.2e}, t_f {it.tf_s:.5f} s, "
              f"{it.ipopt_iterations} IPOPT iterations ({it.ipopt_status}), "
              f"{it.solve_s:.1f} s", flush=True)

    print(f"  {label}:", flush=True)
    c0, w0 = time.process_time(), time.perf_counter()
    res = solve_plan(task, params, name, Progress(mesh_done=mesh_done))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    meta = res.plan.meta
    v = verify_plan(res.plan, task, params, res.model, res.formulation.limits)
    tf = float(meta["tf_s"])
    print(f"    t_f* {tf:.5f} s ({100.0 * (tf / TF_UNREGULARISED_S - 1.0):+.3f} % against "
          f"{TF_UNREGULARISED_S} s), objective {meta['objective']:.6f}; "
          f"{'converged' if res.result.converged else 'NOT converged'} to "
          f"{params.tolerance:g} (largest error {meta['max_error']:.2e}) in "
          f"{len(res.result.iterations)} meshes; final mesh {meta['mesh']['segments']} "
          f"segments / {meta['mesh']['points']} points per slot, {res.formulation.describe()}; "
          f"solve {wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
    for line in v.lines():
        print(f"    verify: {line}")
    return {"tf": tf, "wall": wall, "cpu": cpu, "converged": res.result.converged,
            "segments": meta["mesh"]["segments"], "points": meta["mesh"]["points"],
            "passed": v.passed, "min_separation": v.min_separation_m, "res": res}


def _seed001() -> None:
    """Seed 001's leader-follower formation: solve and verify, the figures and times."""
    from offboard.mission import load_mission
    from offboard.planning.trajopt.offline import Progress, params_of, solve_plan, task_from_mission
    from offboard.planning.trajopt.verify import verify_plan

    mission = load_mission(SEED001)
    params = params_of(mission)
    task = task_from_mission(mission)
    print(f"\nseed 001 ({SEED001.relative_to(REPO)}): {task.n} drones as one rigid formation, "
          f"t_f {params.final_time_s:g} s fixed, energy cost, {params.method} collocation, "
          f"tolerance {params.tolerance:g}:")

    def mesh_done(it: Any) -> None:
        print(f"    mesh {it.index}: {it.mesh.n_segments} segments / {it.mesh.n_points} "
              f"points, largest error {it.max_error:.2e}, {it.ipopt_iterations} IPOPT "
              f"iterations ({it.ipopt_status}), {it.solve_s:.1f} s", flush=True)

    c0, w0 = time.process_time(), time.perf_counter()
    res = solve_plan(task, params, mission.name, Progress(mesh_done=mesh_done))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    v0 = time.perf_counter()
    v = verify_plan(res.plan, task, params, res.model, res.formulation.limits)
    meta = res.plan.meta
    print(f"  t_f {res.plan.tf_s:.4f} s, objective {meta['objective']:.3f}; "
          f"{'converged' if res.result.converged else 'NOT converged'} in "
          f"{len(res.result.iterations)} meshes (largest error {meta['max_error']:.2e}); "
          f"solve {wall:.1f} s wall, {cpu:.1f} s CPU; verification "
          f"{time.perf_counter() - v0:.1f} s, {'PASSED' if v.passed else 'FAILED'}")
    for line in v.lines():
        print(f"    verify: {line}")


# ---------------------------------------------------------------- the shared problem
def seed003_problem(res: Any, params: Any, maptor_iterations: int) -> dict[str, Any]:
    """The one-drone problem the MAPTOR child solves, from this project's formulation of
    seed 003 (so that the two cannot drift apart)."""
    form = res.formulation
    model, lim, task = form.model, form.limits, form.task
    hover = model.hover_thrust_N
    rng = np.random.default_rng(3)
    xs = rng.uniform(-1.0, 1.0, (8, 12)) * np.r_[[30.0] * 3, [5.0] * 3, [0.35] * 2, [3.0],
                                                  [2.0] * 3]
    us = np.c_[rng.uniform(0.0, lim.u_max[0], 8),
               rng.uniform(-1.0, 1.0, (8, 3)) * lim.u_max[1:]]
    move = task.goal_ned_m - task.start_ned_m
    return {
        "mass_kg": model.mass_kg, "inertia_kg_m2": list(model.inertia_kg_m2),
        "drag_lin_N_s_m": list(model.drag_lin_N_s_m),
        "drag_rot_N_m_s": list(model.drag_rot_N_m_s),
        "gravity_m_s2": hover / model.mass_kg,
        "u_min": lim.u_min.tolist(), "u_max": lim.u_max.tolist(),
        "velocity_m_s": lim.velocity_m_s, "tilt_rad": lim.tilt_rad,
        "rate_rad_s": lim.rate_rad_s, "yaw_rad": 2.0 * math.pi,
        "start_ned_m": task.start_ned_m[0].tolist(), "goal_ned_m": task.goal_ned_m[0].tolist(),
        "start_yaw_rad": float(task.start_yaw_rad[0]),
        "tf_guess_s": float(np.abs(move).max() / params.velocity_max_m_s + 2.0),
        "tf_lb_s": 0.1, "tf_ub_s": params.max_time_s,
        "input_weight": params.input_weight,
        "segments": params.segments, "degree": params.degree,
        "min_degree": params.min_degree, "max_degree": params.max_degree,
        "tolerance": params.tolerance, "max_mesh_iterations": maptor_iterations,
        "ipopt": {"tol": params.ipopt_tol, "constr_viol_tol": params.ipopt_tol,
                  "max_iter": params.ipopt_max_iter, "mu_strategy": "adaptive",
                  "linear_solver": "mumps", "print_level": 0, "sb": "yes"},
        "check_x": xs.tolist(), "check_u": us.tolist(),
        "check_xdot": model.xdot_np(xs, us).tolist(),
    }


# ---------------------------------------------------------------- the MAPTOR child
def _child_xdot(pb: dict[str, Any], x: Any, u: Any) -> Any:
    """``QuadModel.xdot`` written out again (``x``, ``u`` CasADi vectors in SI units)."""
    import casadi as ca

    m, g = pb["mass_kg"], pb["gravity_m_s2"]
    ix, iy, iz = pb["inertia_kg_m2"]
    kx, ky, kz = pb["drag_lin_N_s_m"]
    kp, kq, kr = pb["drag_rot_N_m_s"]
    phi, theta, psi = x[6], x[7], x[8]
    p, q, r = x[9], x[10], x[11]
    cf, sf, ct, st = ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta)
    cp, sp = ca.cos(psi), ca.sin(psi)
    a = -u[0] / m
    qs_rc = q * sf + r * cf
    return ca.vertcat(
        x[3], x[4], x[5],
        a * (cf * st * cp + sf * sp) - kx / m * x[3],
        a * (cf * st * sp - sf * cp) - ky / m * x[4],
        a * (cf * ct) + g - kz / m * x[5],
        p + qs_rc * st / ct, q * cf - r * sf, qs_rc / ct,
        (q * r * (iy - iz) + u[1] - kp * p) / ix,
        (p * r * (iz - ix) + u[2] - kq * q) / iy,
        (p * q * (ix - iy) + u[3] - kr * r) / iz)


def _emit(**kw: Any) -> None:
    print(json.dumps(kw), flush=True)


def maptor_child(objective: str) -> int:
    """Solve the problem read from stdin with MAPTOR on ``objective`` ("tf" or
    "penalised"); one JSON line per event on stdout."""
    import casadi as ca
    import maptor as mtor  # the benchmark's optional dependency

    pb = json.load(sys.stdin)
    xs, us = np.array(pb["check_x"]), np.array(pb["check_u"])
    xsym, usym = ca.SX.sym("x", 12), ca.SX.sym("u", 4)
    f = ca.Function("f", [xsym, usym], [_child_xdot(pb, xsym, usym)])
    mine = np.array([np.asarray(f(xs[k], us[k])).ravel() for k in range(len(xs))])
    theirs = np.array(pb["check_xdot"])
    _emit(event="dynamics_check", max_abs=float(np.abs(mine - theirs).max()),
          max_rel=float((np.abs(mine - theirs) / (1.0 + np.abs(theirs))).max()))

    hover = pb["mass_kg"] * pb["gravity_m_s2"]
    u_lo, u_hi = np.array(pb["u_min"]), np.array(pb["u_max"])
    u_scale = np.r_[hover, u_hi[1:]]  # as the project scales its NLP's inputs
    problem = mtor.Problem("seed 003, one drone")
    phase = problem.set_phase(1)
    t = phase.time(initial=0.0, final=(pb["tf_lb_s"], pb["tf_ub_s"]))
    x0, xf = pb["start_ned_m"], pb["goal_ned_m"]
    v, a, w, yaw = pb["velocity_m_s"], pb["tilt_rad"], pb["rate_rad_s"], pb["yaw_rad"]
    names = ["north", "east", "down", "v_north", "v_east", "v_down", "roll", "pitch", "yaw",
             "p", "q", "r"]
    initial = [*x0, 0.0, 0.0, 0.0, 0.0, 0.0, pb["start_yaw_rad"], 0.0, 0.0, 0.0]
    final: list[float | None] = [*xf, 0.0, 0.0, 0.0] + [None] * 6  # attitude, rates free
    bound: list[tuple[float, float] | None] = ([None] * 3 + [(-v, v)] * 3 + [(-a, a)] * 2
                                               + [(-yaw, yaw)] + [(-w, w)] * 3)
    X = [phase.state(n, initial=i, final=fi, boundary=b)
         for n, i, fi, b in zip(names, initial, final, bound, strict=True)]
    C = [phase.control(f"U{k + 1}_scaled", boundary=(u_lo[k] / u_scale[k], u_hi[k] / u_scale[k]))
         for k in range(4)]
    xv, uv = ca.vertcat(*X), ca.vertcat(*[C[k] * u_scale[k] for k in range(4)])
    xdot = _child_xdot(pb, xv, uv)
    phase.dynamics({X[k]: xdot[k] for k in range(12)})
    if objective == "penalised":
        span = np.r_[u_hi[0] - hover, u_hi[1:]]
        dev = (uv - ca.DM([hover, 0.0, 0.0, 0.0])) / ca.DM(span)
        problem.minimize(t.final + phase.add_integral(pb["input_weight"] * ca.sumsqr(dev)))
    else:
        problem.minimize(t.final)
    segments, degree = pb["segments"], pb["degree"]
    phase.mesh([degree] * segments, np.linspace(-1.0, 1.0, segments + 1))
    tf0 = pb["tf_guess_s"]
    move = np.array(xf) - np.array(x0)
    vel = np.clip(move / tf0, -v, v)
    states, controls = [], []
    for k in range(segments):  # the project's first guess: the straight line, level, hover
        tau = np.linspace(-1.0, 1.0, degree + 1)
        frac = (2.0 * k + tau + 1.0) / (2.0 * segments)
        guess = np.zeros((12, degree + 1))
        guess[0:3] = np.array(x0)[:, None] + move[:, None] * frac[None, :]
        guess[3:6] = vel[:, None]
        guess[8] = pb["start_yaw_rad"]
        states.append(guess)
        controls.append(np.tile(np.array([1.0, 0.0, 0.0, 0.0])[:, None], (1, degree)))
    phase.guess(states=states, controls=controls, terminal_time=tf0)

    # each mesh's NLP as it ends (a capped run still shows how far it got)
    import maptor.direct_solver as direct

    t_start = time.perf_counter()
    solve_nlp = direct._solve_multiphase_radau_collocation
    count = [0]

    def noted(prob: Any) -> Any:
        s0 = time.perf_counter()
        sol = solve_nlp(prob)
        degrees = list(prob._phases[1].collocation_points_per_interval)
        tf = sol.phase_terminal_times.get(1, math.nan) if sol.success else math.nan
        _emit(event="mesh", index=count[0], intervals=len(degrees), points=sum(degrees),
              tf=tf, objective=sol.objective, success=bool(sol.success),
              message=str(sol.message), nlp_s=time.perf_counter() - s0,
              elapsed_s=time.perf_counter() - t_start, cpu_s=time.process_time())
        count[0] += 1
        return sol

    direct._solve_multiphase_radau_collocation = noted
    c0 = time.process_time()
    solution = mtor.solve_adaptive(
        problem, error_tolerance=pb["tolerance"], max_iterations=pb["max_mesh_iterations"],
        min_polynomial_degree=pb["min_degree"], max_polynomial_degree=pb["max_degree"],
        nlp_options={f"ipopt.{k}": val for k, val in pb["ipopt"].items()} | {"print_time": False},
        show_summary=False)
    wall, cpu = time.perf_counter() - t_start, time.process_time() - c0
    st = solution.status
    mesh = solution.phases.get(1, {}).get("mesh", {})
    degrees = [int(d) for d in mesh.get("polynomial_degrees", [])]
    try:
        ad = solution.adaptive
        converged, iterations = bool(ad["converged"]), int(ad["iterations"])
        errors = ad.get("final_errors", {}).get(1, [])
        max_error = float(max(errors)) if len(errors) else math.nan
    except RuntimeError:
        converged, iterations, max_error = False, count[0], math.nan
    tf = float(solution.phases[1]["times"]["final"]) if 1 in solution.phases else math.nan
    _emit(event="done", success=bool(st["success"]), message=str(st["message"]),
          objective=float(st["objective"]), tf=tf, intervals=len(degrees),
          points=sum(degrees), converged=converged, iterations=iterations,
          max_error=max_error, wall_s=wall, cpu_s=cpu, nlp_solves=count[0],
          maptor=getattr(mtor, "__version__", "?"))
    return 0


def _maptor_python(asked: str | None) -> str | None:
    """The interpreter that runs MAPTOR, or None (with the reason printed)."""
    if asked is not None:
        return asked
    probe = subprocess.run([sys.executable, "-c", "import maptor"], capture_output=True,
                           timeout=120)
    if probe.returncode == 0:
        return sys.executable
    print("MAPTOR: skipped: `import maptor` fails in this interpreter; install it with "
          "pip install -e '.[bench]', or name an interpreter that has it with "
          "--maptor-python")
    return None


def run_maptor(python: str, problem: dict[str, Any], objective: str,
               cap_s: float) -> dict[str, Any]:
    """The child's events, its wall and CPU time, and whether the cap stopped it."""
    with tempfile.TemporaryDirectory() as tmp:
        out_path, err_path = Path(tmp) / "out.jsonl", Path(tmp) / "err.txt"
        env = dict(os.environ)
        env.pop("PYTHONPATH", None)  # the child needs maptor only, not this project
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0 = time.perf_counter()
        with out_path.open("w") as out, err_path.open("w") as err:
            child = subprocess.Popen([python, str(Path(__file__).resolve()), "--maptor-child",
                                      objective], stdin=subprocess.PIPE, stdout=out,
                                     stderr=err, text=True, env=env)
            assert child.stdin is not None
            child.stdin.write(json.dumps(problem))
            child.stdin.close()
            capped = False
            try:
                child.wait(timeout=cap_s)
            except subprocess.TimeoutExpired:
                capped = True
                child.kill()
                child.wait()
        wall = time.perf_counter() - w0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        events = []
        for line in out_path.read_text().splitlines():
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # MAPTOR's own prints
        tail = err_path.read_text().strip().splitlines()[-3:]
    return {"events": events, "wall": wall, "capped": capped, "code": child.returncode,
            "cpu": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
            "stderr": tail}


def report_maptor(run: dict[str, Any], ours: dict[str, Any], label: str,
                  cap_s: float, reference_s: float | None = None) -> float | None:
    """Print one MAPTOR solve against ours; MAPTOR's t_f (None if it has none)."""
    events = run["events"]
    meshes = [e for e in events if e["event"] == "mesh"]
    done = next((e for e in events if e["event"] == "done"), None)
    print(f"  {label}:")
    for e in meshes:
        print(f"    mesh {e['index']}: {e['intervals']} intervals / {e['points']} points, "
              f"t_f {e['tf']:.5f} s, NLP {'solved' if e['success'] else 'FAILED'} in "
              f"{e['nlp_s']:.1f} s, {e['elapsed_s']:.0f} s since the start")
    tf: float | None = None
    if done is not None:
        tf = done["tf"]
        state = ("converged" if done["converged"] else "NOT converged") + \
            f" to {done['max_error']:.2e} (tolerance 1e-3)"
        print(f"    t_f* {done['tf']:.5f} s, objective {done['objective']:.6f}; {state} after "
              f"{done['iterations']} refinements ({done['nlp_solves']} NLPs); final mesh "
              f"{done['intervals']} intervals / {done['points']} points; status "
              f"{'success' if done['success'] else 'FAILED'} ({done['message']}); "
              f"solve {done['wall_s']:.1f} s wall, {done['cpu_s']:.1f} s CPU "
              f"(process {run['wall']:.1f} s)")
        wall, cpu = float(done["wall_s"]), float(done["cpu_s"])
    else:
        solved = [e for e in meshes if e["success"]]
        if solved:
            tf = solved[-1]["tf"]
        why = (f"stopped at the cap, {cap_s:.0f} s" if run["capped"] else
               f"ended with code {run['code']}: {' | '.join(run['stderr'])}")
        print(f"    {why}; {len(meshes)} meshes solved by then"
              + (f", the last t_f {tf:.5f} s" if tf is not None else "")
              + f"; {run['wall']:.1f} s wall, {run['cpu']:.1f} s CPU")
        wall, cpu = run["wall"], run["cpu"]
    if tf is not None and math.isfinite(tf):
        share = tf / ours["tf"] - 1.0
        verdict = "agrees" if abs(share) <= AGREE_SHARE else "DIFFERS"
        if done is None:
            verdict += " so far"
        print(f"    against this project's {ours['tf']:.5f} s: t_f ratio {tf / ours['tf']:.5f} "
              f"({100.0 * share:+.3f} %, {verdict} within 0.1 %); solve time MAPTOR / this {wall / ours['wall']:.1f}x wall, "
              f"{cpu / ours['cpu']:.1f}x CPU" + (" (at least: capped)" if done is None else ""))
        if reference_s is not None:
            ref = tf / reference_s - 1.0
            print(f"    against the optimum from the finest meshes, {reference_s} s: "
                  f"{100.0 * ref:+.3f} % ({'agrees' if abs(ref) <= AGREE_SHARE else 'DIFFERS'} "
                  f"within 0.1 %)")
    return tf


# ---------------------------------------------------------------- main
def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "--maptor-child":
        return maptor_child(sys.argv[2])
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--maptor-python", default=None,
                    help="the interpreter that runs MAPTOR (default: this one, if it has it)")
    ap.add_argument("--maptor-cap-s", type=positive, default=1200.0,
                    help="MAPTOR's wall-time cap on t_f + the penalty (s)")
    ap.add_argument("--maptor-tf-cap-s", type=positive, default=600.0,
                    help="MAPTOR's wall-time cap on t_f alone (s)")
    ap.add_argument("--maptor-max-iterations", type=int, default=30,
                    help="MAPTOR's max_iterations (its default, 30; the caps bound it)")
    ap.add_argument("--tf-mesh-iterations", type=int, default=6,
                    help="meshes this project solves on t_f alone (it does not converge)")
    ap.add_argument("--no-maptor", action="store_true", help="this project's figures only")
    ap.add_argument("--no-seed001", action="store_true", help="leave seed 001's solve out")
    args = ap.parse_args()

    from offboard.mission import load_mission
    from offboard.planning.trajopt.offline import params_of, task_from_mission

    print(machine_line(("numpy", "scipy", "casadi")))
    mission = load_mission(SEED003)
    params = params_of(mission)
    task = task_from_mission(mission)
    print(f"seed 003 ({SEED003.relative_to(REPO)}): {task.n} drones, each +30 m north, "
          f"+30 m east, 30 m up, from hover to rest; tolerance {params.tolerance:g}, "
          f"input weight {params.input_weight:g}")
    print("this project (offline.solve_plan, hp-adaptive Radau; verify.verify_plan):")
    ours = _ours(params, task, mission.name, f"t_f + {params.input_weight:g} * inputs squared")
    tf_only = dataclasses.replace(params, input_weight=0.0,
                                  max_mesh_iterations=args.tf_mesh_iterations)
    ours_tf = _ours(tf_only, task, mission.name,
                    f"t_f alone, capped at {args.tf_mesh_iterations} meshes")
    print(f"  t_f with the penalty / t_f alone (capped): {ours['tf'] / ours_tf['tf']:.6f}; "
          f"the optimum on t_f alone from the finest meshes: {TF_UNREGULARISED_S} s")
    if not args.no_seed001:
        _seed001()
    if args.no_maptor:
        return 0
    python = _maptor_python(args.maptor_python)
    if python is None:
        return 0
    sep = ours["min_separation"]
    print(f"\nMAPTOR ({python}): one drone, d1. The six drones are translates of one another "
          f"and their separation never binds (least separation {sep:.2f} m against "
          f"d_min {params.separation_m} m; this project solved them as "
          f"{ours['res'].formulation.describe()}), so one drone's optimum is the fleet's "
          f"t_f. Same dynamics, bounds, first mesh, guess, IPOPT settings and tolerance "
          f"(the docstring); MAPTOR's solve_adaptive (max_iterations "
          f"{args.maptor_max_iterations}), capped at {args.maptor_cap_s:.0f} s "
          f"(t_f + penalty) and {args.maptor_tf_cap_s:.0f} s (t_f alone) wall:")
    problem = seed003_problem(ours["res"], params, args.maptor_max_iterations)
    for objective, label, cap, base, ref in (
            ("penalised", f"t_f + {params.input_weight:g} * inputs squared",
             args.maptor_cap_s, ours, None),
            ("tf", "t_f alone", args.maptor_tf_cap_s, ours_tf, TF_UNREGULARISED_S)):
        run = run_maptor(python, problem, objective, cap)
        check = next((e for e in run["events"] if e["event"] == "dynamics_check"), None)
        if check is not None and objective == "penalised":
            print(f"  the child's dynamics against QuadModel.xdot at 8 random points: largest "
                  f"difference {check['max_abs']:.1e} ({check['max_rel']:.1e} relative)")
        report_maptor(run, base, label, cap, ref)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
