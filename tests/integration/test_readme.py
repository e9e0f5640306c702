"""The commands the README and the documentation (docs/) show, run as written (or named
where they run: .ci/run, a named test, or by hand for the benchmark tables)."""

from __future__ import annotations

import ast
import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()
# the pages of the documentation site (mkdocs.yml), which hold what the README did
DOCS = {p.relative_to(REPO).as_posix(): p.read_text()
        for p in sorted((REPO / "docs").rglob("*.md"))}
SOURCES = {"README.md": README, **DOCS}

# every command the README and docs/ give, and where it is run as written
RUN_HERE = {  # this module runs them, from the repository root, and checks what they print
    "offboard fly config/missions/demo_triangle.toml --lockstep": ("SUCCESS",),
    "offboard fly config/missions/demo_triangle.toml --sitl --speed 4": ("SUCCESS",),
    # one agent per vehicle, in this process (the others: tests/integration/test_agents.py)
    "offboard fly config/missions/swap_6.toml --agents --lockstep": ("SUCCESS", "agents  "),
    # the demo's summary: every one of its three vehicles landed, disarmed and ok
    "python -m sitl_sim.demo": ("summary:",) + tuple(
        s for i in (1, 2, 3) for s in (f"uav{i}: landed and disarmed", f"uav{i}: ok, max altitude")),
}
# a named test: "FILE::FUNCTION", which must exist, in a module that names what it runs
ELSEWHERE = {
    # seed 004's fast suite: run as written once, and its rows and truth logs judged
    "offboard evaluate config/suites/seed004 --fast":
        "tests/integration/test_seed004.py::test_the_fast_suite_runs_as_the_documentation_gives_it",
    # the quickstart's two lines: .ci/run installs with pip install -e '.[test,docs]'
    # (which installs -e . and more) and runs python -m pytest; its flight is RUN_HERE's
    "python -m pip install -e . && offboard fly config/missions/demo_triangle.toml --sitl --speed 4":
        ".ci/run + RUN_HERE",
    "python -m pip install -e '.[test]' && python -m pytest": ".ci/run",
    # the documentation's build, as .ci/run runs it and this module's test does
    "python -m pip install -e '.[docs]'": ".ci/run",
    "mkdocs build --strict": "tests/integration/test_readme.py::test_the_docs_build_strict",
    # the documentation served locally while it is written: by hand
    "mkdocs serve": "by hand",
    "mavproxy.py --master=udpin:127.0.0.1:14550":
        "tests/integration/test_mavproxy.py::"
        "test_mavproxy_sees_two_vehicles_gets_parameters_at_once_and_takeoff_4_as_px4",
    # the benchmark tables' commands: minutes each, run by hand for the tables' figures
    "python tools/bench_autopilots.py": "benchmark",
    "python tools/bench_lockstep.py": "benchmark",
    "python tools/bench_nsb_phases.py --sizes 100": "benchmark",
    "python tools/bench_nsb_solver.py --sizes 20,100 --cpu 0": "benchmark",
    "python tools/bench_offboard.py --flight 100 --cpu 0 --sim-cpu 1 --ticks-json T.json":
        "benchmark",
    "python tools/bench_offboard.py --repeats 3": "benchmark",
    "python tools/bench_signing.py": "benchmark",
    "python tools/bench_sitl.py": "benchmark",
    "python tools/bench_tracker.py": "benchmark",
    "python tools/bench_evaluate.py": "benchmark",
    "python tools/bench_dmpc.py": "benchmark",
    "python tools/bench_vehicle_qp.py --repeat 3 --no-osqp-condensed": "benchmark",
    "python tools/bench_agents.py --swaps 6 --sizes 6-12 --delays-ms 0,100,300 --losses 0,0.3":
        "benchmark",
    "python tools/bench_safety.py": "benchmark",
    "python tools/bench_replay.py": "benchmark",
    "python tools/bench_trajopt.py": "benchmark",
    # the Foxglove layout's generator: the test compares its output with the shipped file
    "python tools/foxglove_layout.py": "tests/integration/test_foxglove.py::"
        "test_the_shipped_layout_is_the_generators_and_names_recorded_topics",
    # the scaling missions' generator: the test writes each and compares it with the file
    "python tools/swap_mission.py N": "tests/integration/test_swap_dmpc.py::"
        "test_the_swap_missions_are_the_exchange_the_generator_writes",
    # the suite's table: the whole suite, 3 repeats (about 1.5 minutes on 2 cores)
    "offboard evaluate config/suites/seed004 --workers 2 --repeat 3": "by hand",
    "offboard evaluate config/suites/seed004 --planners dmpc --workers 2 --repeat 3": "by hand",
    "python tools/reproduce_seed000.py --json OUT": "tests/integration/test_seed000.py::"
        "test_the_reproduction_keeps_r_reaches_the_formation_and_costs_no_more",
    "python tools/reproduce_seed000.py --json OUT --centralised":
        "tests/integration/test_seed000.py::"
        "test_the_reproduction_keeps_r_reaches_the_formation_and_costs_no_more",
    "python tools/reproduce_seed000.py --json OUT --nlp": "tests/integration/test_seed000.py::"
        "test_the_reproduction_keeps_r_reaches_the_formation_and_costs_no_more",
    # the stress suite's generator: the test writes seed 1's and compares it with the files
    "python tools/make_stress_suite.py --seed 1 --out config/suites/stress":
        "tests/unit/test_stress_suite.py::test_the_committed_suite_is_seed_1s",
    "python tools/eval_summary.py eval": "tests/integration/test_evaluate_truth.py::"
        "test_a_planner_that_crashes_fails_its_rows_not_the_evaluation",
    # another seed's stress suite, for its table's rows (the generator's seeds are
    # tests/unit/test_stress_suite.py's)
    "python tools/make_stress_suite.py --seed K --out DIR":
        "tests/unit/test_stress_suite.py::test_the_same_seed_writes_identical_files",
    # seed 003's plan solved, verified and flown (on a copy of the mission whose plan is
    # a temporary file), and seed 001's solved and verified by the same code
    "offboard plan config/missions/seed003_reconfiguration.toml --verify":
        "tests/integration/test_trajectory_flight.py::test_seed003_plan_flies_over_udp_at_speed_5",
    "offboard fly config/missions/seed003_reconfiguration.toml --sitl --speed 5":
        "tests/integration/test_trajectory_flight.py::test_seed003_plan_flies_over_udp_at_speed_5",
    "offboard plan config/missions/seed001_formation.toml --verify":
        "tests/unit/test_trajopt_seed001.py::test_seed001_converges_and_verifies",
    # six agent processes over Zenoh, on a copy of the mission on the test's ports
    "offboard fly config/missions/swap_6.toml --agents --sitl":
        "tests/integration/test_agents.py::test_six_agent_processes_fly_the_swap_over_udp_and_zenoh",
    # the head-on bound's sweep (26 flights, about 10 s), run by hand for its table
    "python tools/headon_bound.py": "by hand",
}


def _is_command(cmd: str) -> bool:
    """A whole command line: it names what it runs (a mission file, a module, a tool),
    not a mode mentioned in prose (``offboard fly --sitl``), a synopsis with [options]
    or output (``sitl-sim: error: ...``)."""
    return (bool(re.match(r"(offboard (fly|agent|evaluate|plan|replay|report)|sitl-sim|python|"
                          r"mavproxy\.py) ",
                          cmd) or re.fullmatch(r"mkdocs (build|serve)\b.*", cmd))
            and not re.search(r"\[-", cmd) and ": error:" not in cmd
            and bool(re.search(r"\.toml\b|tools/|-m |mavproxy\.py|pytest|suites/|^mkdocs ",
                               cmd))
            and not re.search(r"\b(FILE|MISSION|PATH|SUITE)\b", cmd))


def commands_in(text: str) -> set[str]:
    """Commands in one markdown file, in code blocks and in inline code."""
    found: set[str] = set()
    for block in re.finditer(r"```[a-z]*\n(.*?)```", text, re.S):
        for line in block.group(1).splitlines():
            cmd = line.split("  #")[0].strip()
            if _is_command(cmd):
                found.add(cmd)
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    for m in re.finditer(r"`([^`]+)`", prose):
        cmd = " ".join(m.group(1).split())
        if _is_command(cmd):
            found.add(cmd)
    return found


def shown_commands() -> dict[str, set[str]]:
    """Every command of the README and of docs/, with the files that show it."""
    shown: dict[str, set[str]] = {}
    for name, text in SOURCES.items():
        for cmd in commands_in(text):
            shown.setdefault(cmd, set()).add(name)
    return shown


def _test_exists(where: str) -> str:
    """The module's text of a named test ``FILE::FUNCTION``, which must define it."""
    path, _, func = where.partition("::")
    assert func, f"{where}: name the test function, not only its file"
    source = (REPO / path).read_text()
    names = {n.name for n in ast.walk(ast.parse(source))
             if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}
    assert func in names, f"{where}: no such test"
    return source


def test_every_command_in_the_readme_and_the_docs_is_run_somewhere() -> None:
    shown = shown_commands()
    assert "README.md" in {f for files in shown.values() for f in files}
    assert any(f.startswith("docs/") for files in shown.values() for f in files)
    unaccounted = {cmd: sorted(files) for cmd, files in shown.items()
                   if cmd not in RUN_HERE and cmd not in ELSEWHERE}
    assert not unaccounted, f"commands nobody runs: {unaccounted}"
    # and no entry outlives the command it accounts for (a flight RUN_HERE runs for a
    # quickstart line is shown as that line's second half)
    parts = {cmd.split(" && ", 1)[1] for cmd, where in ELSEWHERE.items()
             if where == ".ci/run + RUN_HERE" and cmd in shown}
    stale = (set(RUN_HERE) | set(ELSEWHERE)) - set(shown) - parts
    assert not stale, f"listed, but shown nowhere: {sorted(stale)}"


def test_where_a_command_runs_elsewhere_it_does_run() -> None:
    ci = (REPO / ".ci" / "run").read_text()
    for cmd, where in ELSEWHERE.items():
        if where.startswith(".ci/run"):
            # .ci/run installs the test and docs extras (which install -e . too) and runs
            # the tests after building the documentation
            assert "pip install -e '.[test,docs]'" in ci, cmd
            assert "python -m pytest" in ci and "mkdocs build --strict" in ci, cmd
            if where == ".ci/run + RUN_HERE":
                assert cmd.split(" && ", 1)[1] in RUN_HERE, cmd
        elif where == "benchmark":
            tool = shlex.split(cmd)[1]
            assert tool.startswith("tools/bench_") and (REPO / tool).is_file(), cmd
        elif where == "by hand":  # what it runs is in the checkout
            argv = shlex.split(cmd)
            target = argv[1] if argv[0] == "python" else argv[2] if argv[0] == "offboard" \
                else "mkdocs.yml"
            assert (REPO / target).exists(), cmd
        else:
            source = _test_exists(where)
            argv = shlex.split(cmd)
            named = Path(argv[1]).stem if argv[0] == "python" else argv[0]
            assert named.split(".")[0] in source, f"{where} does not run {named}"
    mavproxy_test = (REPO / "tests/integration/test_mavproxy.py").read_text()
    assert '"--master={master}"' in mavproxy_test and 'f"udpin:127.0.0.1:' in mavproxy_test


def test_the_readme_is_short_and_links_into_the_docs() -> None:
    assert len(README.splitlines()) <= 200
    for target in re.findall(r"\]\((docs/[^)#]+)", README):
        assert (REPO / target).is_file(), target


@pytest.mark.slow
def test_the_docs_build_strict(tmp_path: Path) -> None:
    """``mkdocs build --strict``: every page in the navigation, every link and anchor
    between the pages found, every API page's docstrings rendered, without a warning."""
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip("mkdocs is not installed (pip install -e '.[docs]'; .ci/run does)")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict",
                        "--site-dir", str(tmp_path / "site")],
                       cwd=REPO, capture_output=True, text=True, timeout=280,
                       env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert not re.search(r"^(WARNING|ERROR)\b", r.stderr, re.M), r.stderr[-3000:]
    for page in DOCS:
        html = Path(page).relative_to("docs").with_suffix("")
        built = tmp_path / "site" / ("index.html" if html.name == "index"
                                     else html / "index.html")
        assert built.is_file(), page


@pytest.mark.slow
@pytest.mark.fixed_ports  # as written: the default ports
@pytest.mark.timeout(300)
@pytest.mark.parametrize("cmd", sorted(RUN_HERE))
def test_the_shown_command_runs_as_written(cmd: str, tmp_path: Path) -> None:
    argv = shlex.split(cmd)
    exe = {"offboard": [sys.executable, "-m", "offboard"],
           "python": [sys.executable]}[argv[0]]
    if argv[:2] == ["offboard", "fly"]:
        # as written, but the logs go to this test's directory (the mission's log_path
        # would write logs/ into the checkout)
        argv += ["--log", str(tmp_path / "demo.mcap"), "--no-live"]
    r = subprocess.run(exe + argv[1:], cwd=REPO, capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for expected in RUN_HERE[cmd]:
        assert expected in r.stdout, (expected, r.stdout[-3000:])
    if argv[:2] == ["offboard", "fly"]:  # the flight, judged on the simulator's truth
        import numpy as np

        from offboard.mission import load_mission
        from tests.integration.truthlog import read_truth

        truth = read_truth(tmp_path / "demo.truth.mcap")
        mission = load_mission(REPO / argv[2])
        closest = np.linalg.norm(truth.pos_ned_m - mission.final_slots_ned_m()[None],
                                 axis=2).min(axis=0)
        assert np.all(closest <= mission.goal.radius_m), closest
        assert truth.collisions == [] and truth.landed_and_disarmed()
