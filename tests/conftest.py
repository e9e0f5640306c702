"""Test session set-up: the compiled kernels are loaded (compiled and cached on a fresh
clone) once, before the first test, so that no flight test spends its time limit on
numba's first compilation."""

from __future__ import annotations

import os

# One BLAS and OpenMP thread per process, as the service runs (offboard/cli.py), before
# anything loads numpy, for the tests' own process and every process they start: on 2
# cores shared by three workers a second thread only waits for the first (spinning: the
# trajectory optimiser's tests spent a third of their CPU time in the kernel doing so).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from tests.ports import FIXED_PORTS_GROUP  # noqa: E402
from tests.realtime import ahead_of_the_other_workers  # noqa: E402

# The longest work units, started first (``--no-loadscope-reorder`` keeps this order):
# the real autopilots' group (6-8 minutes, PX4's differential test alone 1.5-3.5 at
# real time), then seed 001's solve and the standalone wheel's flight (1.5-2.5 minutes
# each). Started last, any of them would run on alone after the others had finished.
FIRST = ("conformance/test_differential.py", "unit/test_trajopt_seed001.py",
         "integration/test_standalone.py")


def _first(item: pytest.Item) -> int:
    path = item.path.as_posix()
    return next((k for k, tail in enumerate(FIRST) if path.endswith(tail)), len(FIRST))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The longest tests first (:data:`FIXED_PORTS_GROUP`'s, then :data:`FIRST`; the rest
    keep their order).

    The tests on ports that cannot move share one xdist group, which ``--dist
    loadgroup`` runs one test at a time on one worker: the real autopilots' (PX4's
    instance ports are fixed and its GCS link sends to 14550; ArduPilot's TCP and
    simulator ports are fixed) and those marked ``fixed_ports`` (the README's commands as
    a user types them, on the default ports, which PX4's instances send to). One group,
    not one per autopilot: three PX4 instances and three ArduPilot ones at once, each
    with a service at real time, leave 2 cores too little, and PX4 then fails its own
    checks (an instance went to CRITICAL and landed during its take-off). The tests
    marked ``alone`` (a real-time flight of many processes: six agents and a simulator;
    the dmpc and seed 002 flights over UDP at ``--speed 5``) join that group too: beside
    PX4's instances, whose threads run SCHED_FIFO, the agents starved, overran their
    budgets and lost their links, and a speed-5 flight's tick stalled past a vehicle's
    offboard timeout or its planner's budget. Every other
    test that binds a port takes a block of its worker's own (tests/ports.py)."""
    items.sort(key=_first)  # stable
    for item in items:
        if ("conformance" in item.path.parts or item.get_closest_marker("fixed_ports")
                or item.get_closest_marker("alone")):
            item.add_marker(pytest.mark.xdist_group(FIXED_PORTS_GROUP))
        elif _shares_a_module_fixture(item):
            # a fixture the module's tests share (a flight, a build) is made once per
            # worker: its tests go to one worker, so that it is made once
            item.add_marker(pytest.mark.xdist_group(f"module:{item.path.name}"))


@pytest.fixture(autouse=True)
def _realtime_ahead(request: pytest.FixtureRequest) -> Iterator[None]:
    if request.node.get_closest_marker("realtime") is None:
        yield
        return
    with ahead_of_the_other_workers():
        yield


def _shares_a_module_fixture(item: pytest.Item) -> bool:
    """Whether ``item`` uses a module- or session-scoped fixture its own module defines."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    module_id = item.nodeid.split("::")[0]
    return any(d.scope in ("module", "package", "session") and d.baseid == module_id
               for defs in info.name2fixturedefs.values() for d in defs)


def _flies(paths: list[Path]) -> bool:
    """Whether tests under ``paths`` include flights (integration, conformance)."""
    return any(part in ("integration", "conformance") for p in paths for part in p.parts)


def _warm_up_planners() -> None:
    from offboard.planning.nsb import NsbPlanner
    from offboard.planning.reactive.astar import AstarPlanner

    NsbPlanner()  # its kernels and the leader's path search
    AstarPlanner()


def _warm_up_vehicles() -> None:
    from offboard.harness.lockstep import Lockstep, load_sim_scenario
    from offboard.mission import load_mission
    from offboard.safety.filter import warm_up

    warm_up()  # the safety filter's
    mission = load_mission(Path(__file__).resolve().parents[1] / "config" / "missions"
                           / "demo_triangle.toml")
    harness = Lockstep(mission, load_sim_scenario(mission))  # the simulator's
    harness.open()
    harness.close()


def _warm_up() -> float:
    """Load the compiled kernels (compile and cache them on a fresh clone); seconds."""
    t0 = time.perf_counter()
    _warm_up_planners()
    _warm_up_vehicles()
    return time.perf_counter() - t0


def _warm_up_in_two_processes() -> float:
    """:func:`_warm_up`'s two halves (about 25 s and 30 s of compilation on a fresh
    clone) in two processes at once, one per core; seconds. numba writes each kernel's
    cache file whole, so a kernel both compile is cached once, by either."""
    t0 = time.perf_counter()
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(root), *filter(None, [os.environ.get("PYTHONPATH")])]))
    procs = [subprocess.Popen([sys.executable, "-c", f"import tests.conftest as c; c.{name}()"],
                              cwd=root, env=env)
             for name in ("_warm_up_planners", "_warm_up_vehicles")]
    try:
        codes = [p.wait(timeout=600) for p in procs]
    finally:
        for p in procs:
            p.kill()
    if any(codes):
        raise RuntimeError(f"compiling the kernels failed (exit codes {codes})")
    return time.perf_counter() - t0


def pytest_configure(config: pytest.Config) -> None:
    """With xdist, the controller compiles the kernels once before its workers start:
    on a fresh clone each worker would otherwise compile them all at once. (And the
    ``alone`` marker, registered here: a change to pyproject.toml's list makes CI install
    a fresh environment.)"""
    config.addinivalue_line(
        "markers", "alone: a real-time flight of many processes; runs one at a time with "
                   "the conformance tests, never beside a real autopilot's real-time threads")
    if hasattr(config, "workerinput") or not config.getoption("numprocesses", None):
        return
    if config.getoption("collectonly"):
        return
    root = Path(str(config.rootpath))
    paths = [root / a.split("::")[0] for a in config.args] or [root / "tests"]
    if _flies(paths) or any(p == root / "tests" or p == root for p in paths):
        took = _warm_up_in_two_processes()
        print(f"compiled kernels loaded before the workers started, in {took:.1f} s")


def pytest_collection_finish(session: pytest.Session) -> None:
    if not _flies([item.path for item in session.items]):
        return
    took = _warm_up()
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line(f"compiled kernels loaded in {took:.1f} s")
