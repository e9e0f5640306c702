"""``offboard`` on a machine without the simulator: a companion computer carries no physics.

The project is built into a wheel and installed (not editable) into a folder, and the
``sitl_sim`` package is deleted from it. A Python started there without ``site`` (so the
editable install of the source tree is not on the path) must not be able to import
``sitl_sim``, yet imports the CLI, the fleet and every planner, finds the bundled
airframes as package data, and flies a mission against a simulator that runs as a
separate program, as a real vehicle would be. The flight is judged on that simulator's
truth log.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np
import pytest

from offboard.mission import load_mission
from tests.integration.truthlog import read_truth
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"
BASE = next_ports().client_base  # this worker's block (tests/ports.py)

CHECK = """
import importlib.util, sys
assert importlib.util.find_spec("sitl_sim") is None, "sitl_sim is importable"
try:
    import sitl_sim  # noqa: F401
except ImportError:
    pass
else:
    raise SystemExit("sitl_sim imported")
import offboard, offboard.cli, offboard.fleet, offboard.service
from offboard.planning import registry
from offboard.common.airframe import load_airframe
for kind in registry.kinds():
    spec = registry.get_spec(kind)
    __import__(spec.factory.__module__)
print("kinds", ",".join(registry.kinds()))
print("airframe", load_airframe("seed002_1p4kg").mass_kg)
print("offboard", offboard.__file__)
print("modules", ",".join(sorted(m for m in sys.modules if m.split(".")[0] == "sitl_sim")))
"""


@pytest.fixture(scope="module")
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("standalone")
    wheels, site = tmp / "wheels", tmp / "site"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(wheels), str(REPO)], check=True, timeout=240,
                   capture_output=True)
    wheel = next(wheels.glob("offboard_formation-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(site), str(wheel)], check=True, timeout=240, capture_output=True)
    shutil.rmtree(site / "sitl_sim")
    return site


def _env(site: Path) -> dict[str, str]:
    env = dict(os.environ)
    # the installed copy first, then the third-party packages; no site: no editable finder
    env["PYTHONPATH"] = os.pathsep.join([str(site), sysconfig.get_paths()["purelib"]])
    # numba's cache of this install beside it, as on a fresh machine: not in a cache the
    # run was given (.ci/run's is kept between runs, and this folder's kernels would be
    # left in it, under a path no later run has)
    env["NUMBA_CACHE_DIR"] = str(site.parent / "numba-cache")
    return env


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_service_imports_without_the_simulator(install: Path, tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-S", "-c", CHECK], env=_env(install), cwd=tmp_path,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = dict(line.split(" ", 1) for line in r.stdout.splitlines())
    assert "nsb" in lines["kinds"].split(",")
    assert float(lines["airframe"]) == 1.4  # package data of the installed wheel
    assert lines["offboard"].startswith(str(install))
    assert lines.get("modules", "") == ""


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_offboard_fly_without_the_simulator_flies_an_external_one(install: Path,
                                                                  tmp_path: Path) -> None:
    mission_path = tmp_path / "demo.toml"
    mission_path.write_text(DEMO.read_text().replace(
        "[mission]\n", f"[mission]\nclient_base_port = {BASE}\n", 1))
    truth_path = tmp_path / "truth.mcap"
    sim = subprocess.Popen(
        [sys.executable, "-m", "sitl_sim", "--mission", str(mission_path), "--speed", "4",
         "--client-base-port", str(BASE), "--base-port", str(BASE + 40),
         "--gcs-port", str(BASE + 10), "--gcs-bind-port", str(BASE + 4030),
         "--truth-log", str(truth_path)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert sim.stdout is not None
        deadline = time.monotonic() + 60
        while "sitl-sim ready" not in sim.stdout.readline():
            assert sim.poll() is None and time.monotonic() < deadline, "no simulator"
        r = subprocess.run([sys.executable, "-S", "-m", "offboard", "fly", str(mission_path),
                            "--speed", "4", "--no-live", "--log", str(tmp_path / "f.mcap")],
                           env=_env(install), cwd=tmp_path, capture_output=True, text=True,
                           timeout=200)
    finally:
        sim.terminate()
        sim.wait(timeout=20)
        if sim.stdout is not None:
            sim.stdout.close()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout
    # a fresh install compiles the planner's and the safety filter's kernels first, and
    # says so; then they are in numba's cache beside the installed copy, and the next
    # run would not
    assert ("compiling the NSB planner's and the safety filter's kernels first"
            in r.stderr), r.stderr
    for module in ("offboard.planning.nsb", "offboard.safety.filter"):
        cached = subprocess.run([sys.executable, "-S", "-c", f"from {module} import "
                                 "kernels_cached; print(kernels_cached())"],
                                env=_env(install), cwd=tmp_path, capture_output=True,
                                text=True, timeout=60)
        assert cached.stdout.strip() == "True", module + cached.stdout + cached.stderr
    truth = read_truth(truth_path)
    mission = load_mission(mission_path)
    slots = mission.final_slots_ned_m()
    closest = np.linalg.norm(truth.pos_ned_m - slots[None], axis=2).min(axis=0)
    assert np.all(closest <= mission.goal.radius_m), closest
    assert truth.collisions == [] and truth.landed_and_disarmed()
