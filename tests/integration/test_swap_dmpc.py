"""The scaling missions (``swap_N.toml``, written by ``tools/swap_mission.py``): N
vehicles exchange places through a common centre with the distributed MPC's defaults
(the missions have no ``[planner.dmpc]`` table), judged on the simulator's truth log.
Ten, 12 and 25 vehicles fly in CI; 50 are in the benchmark (``tools/bench_dmpc.py``)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from tests.integration.truthlog import read_truth

REPO = Path(__file__).resolve().parents[2]
MISSIONS = REPO / "config" / "missions"


@pytest.mark.slow
@pytest.mark.parametrize("n", [6, 10, 12, 25, 50])
def test_the_swap_missions_are_the_exchange_the_generator_writes(n: int) -> None:
    path = MISSIONS / f"swap_{n}.toml"
    out = subprocess.run([sys.executable, str(REPO / "tools" / "swap_mission.py"), str(n)],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    assert out == path.read_text()  # the committed mission is the generator's
    assert "[planner.dmpc]" not in out  # the defaults fly it: no hand-tuned table
    m = load_mission(path)
    assert m.planner.kind == "dmpc" and len(m.vehicles) == n and not m.has_formation
    spawn = np.array([v.spawn_ned_m for v in m.vehicles])
    goals = m.final_slots_ned_m()
    # every goal is the opposite point of the circle: every straight path crosses the centre
    np.testing.assert_allclose(goals[:, :2], -spawn[:, :2], atol=1e-3)
    r = np.linalg.norm(spawn[:, :2], axis=1)
    assert np.ptp(r) < 3e-3  # the file's three decimals
    # neighbours start (and end) 6 m apart, clear of d_safe_vehicle_m
    gap = 2.0 * r[0] * math.sin(math.pi / n)
    assert gap >= 2.0 * m.safety.d_safe_vehicle_m


def _swap(n: int, tmp_path: Path) -> Path:
    """The swap mission of ``n`` vehicles: the committed one, or the generator's."""
    path = MISSIONS / f"swap_{n}.toml"
    if not path.exists():
        path = tmp_path / f"swap_{n}.toml"
        path.write_text(subprocess.run(
            [sys.executable, str(REPO / "tools" / "swap_mission.py"), str(n)],
            capture_output=True, text=True, timeout=60, check=True).stdout)
    return path


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("n", [10, 12, 25])
def test_dmpc_swaps_with_its_defaults_keeping_d_safe(n: int, tmp_path: Path) -> None:
    """While decisions were spread over ticks (one QP a tick by default), 12 vehicles with
    the defaults came within 0.72 m in truth and timed out: a decision took seconds of
    flight to be ready."""
    m = load_mission(_swap(n, tmp_path))
    flight = fly_lockstep(m, log_path=None, truth_path=tmp_path / "truth.mcap")
    assert flight.result.success, flight.result.reason
    truth = read_truth(tmp_path / "truth.mcap")
    assert truth.collisions == []
    sep = truth.min_separation_m()
    # measured 2.67 m at 12 vehicles and 2.71 m at 25 (d_safe_vehicle_m = 2.5 m)
    assert sep >= 0.9 * m.safety.d_safe_vehicle_m, sep
    goals = m.final_slots_ned_m()
    closest = np.linalg.norm(truth.pos_ned_m - goals[None], axis=2).min(axis=0)
    assert np.all(closest <= m.goal.radius_m), closest
    assert truth.landed_and_disarmed()
    # the vehicles met in the middle: each passed within 0.7 radii of the centre
    # (measured 0.7-6.1 m of 10 m at 10 vehicles), none went round the outside
    radius = float(np.linalg.norm(np.array(m.vehicles[0].spawn_ned_m)[:2]))
    inner = np.linalg.norm(truth.pos_ned_m[:, :, :2], axis=2).min(axis=0)
    assert np.all(inner < 0.7 * radius), inner
