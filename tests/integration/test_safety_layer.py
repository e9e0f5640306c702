"""The safety layer holds whatever the planner asks, a plug-in's included.

A planner from another package, registered through the ``offboard.planners`` entry
point, flies every vehicle straight at its goal at v_max and knows nothing of
obstacles or other vehicles. With the safety filter on (the default), a swap of eight
through one point and a head-on pass of a declared sphere keep the separation and the
clearance in the simulator's truth, and every vehicle gets there; with it off
(``[safety.filter] enabled = false``) the same planner collides. Lockstep, judged on
the truth log.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from offboard.planning import registry
from tests.integration.truthlog import read_truth

PLUGIN = '''
from dataclasses import dataclass

import numpy as np

from offboard.domain import Setpoints
from offboard.planning.params import param
from offboard.planning.registry import PlannerSpec


@dataclass(frozen=True)
class StraightParams:
    slow_m: float = param(2.0, gt=0.0, doc="slows down within this of its goal")


class Straight:
    """Straight at each vehicle's goal at v_max; nothing else."""

    name = "straight"

    def __init__(self, params, ctx):
        self.params = params

    def reset(self, fleet, world):
        off = world.formation_offsets_ned_m
        self.goals = world.goal.final_slots_ned_m(None if off is None else np.asarray(off))

    def plan(self, t_s, fleet, world):
        d = self.goals - fleet.pos_ned_m
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        speed = world.v_max_m_s * np.minimum(1.0, dist / self.params.slow_m)
        v = d / np.maximum(dist, 1e-9) * speed
        return Setpoints(np.where(fleet.active[:, None], v, 0.0), np.full(fleet.n, np.nan))


def spec():
    return PlannerSpec("straight", StraightParams, Straight, "straight at the goal")
'''


@pytest.fixture
def straight(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    site = tmp_path / "site"
    (site / "straight_planner").mkdir(parents=True)
    (site / "straight_planner" / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    dist = site / "straight_planner-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: straight-planner\n"
                                   "Version: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[offboard.planners]\nstraight = straight_planner:spec\n")
    monkeypatch.syspath_prepend(str(site))
    assert "straight" in registry.kinds()
    yield
    registry.unregister("straight")


def swap_mission(n: int, radius_m: float) -> str:
    lines = ['[mission]\nname = "straight_swap"\ntakeoff_alt_m = 4.0\ntime_limit_s = 60.0\n']
    for i in range(n):
        a = 2 * math.pi * i / n
        x, y = radius_m * math.cos(a), radius_m * math.sin(a)
        lines.append(f'[[vehicles]]\nname = "uav{i + 1}"\nspawn_ned_m = [{x:.3f}, {y:.3f}, 0.0]\n'
                     f'goal_ned_m = [{-x:.3f}, {-y:.3f}, -4.0]\n')
    lines.append('[goal]\nradius_m = 1.0\nhold_s = 1.0\n\n[planner]\nkind = "straight"\n\n'
                 '[safety]\nv_max_m_s = 5.0\nd_safe_vehicle_m = 2.5\nmin_separation_m = 2.25\n'
                 '\n[sim]\nairframe = "seed002_1p4kg"\n')
    return "\n".join(lines)


SPHERE = """
[mission]
name = "straight_sphere"
takeoff_alt_m = 5.0
time_limit_s = 60.0

[[vehicles]]
name = "uav1"
spawn_ned_m = [0.0, 0.0, 0.0]
goal_ned_m = [60.0, 0.0, -5.0]
[[vehicles]]
name = "uav2"
spawn_ned_m = [0.0, 6.0, 0.0]
goal_ned_m = [60.0, 6.0, -5.0]

[goal]
radius_m = 1.0
hold_s = 1.0

[planner]
kind = "straight"

[safety]
v_max_m_s = 5.0
d_safe_obstacle_m = 3.0
d_safe_vehicle_m = 2.5
min_separation_m = 2.25
min_obstacle_clearance_m = 1.0

[sim]
airframe = "seed002_1p4kg"

[[world.obstacles]]
kind = "sphere"            # on uav1's line, head-on
center_ned_m = [30.0, 0.0, -5.0]
radius_m = 2.0
"""


def _fly(tmp_path: Path, name: str, text: str, filtered: bool):  # type: ignore[no-untyped-def]
    if not filtered:
        text += "\n[safety.filter]\nenabled = false\n"
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    truth_path = tmp_path / f"{name}.truth.mcap"
    flight = fly_lockstep(load_mission(path), None, truth_path=truth_path)
    return flight.result, read_truth(truth_path)


def _surface_clearance(truth, centre: np.ndarray, radius: float) -> float:  # type: ignore[no-untyped-def]
    return float((np.linalg.norm(truth.pos_ned_m - centre, axis=2) - radius).min())


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_plug_in_flown_straight_through_a_swap_of_eight_is_held_apart(
        tmp_path: Path, straight) -> None:  # type: ignore[no-untyped-def]
    text = swap_mission(8, 10.0)
    result, truth = _fly(tmp_path, "swap_on", text, filtered=True)
    assert truth.collisions == [], truth.collisions
    assert truth.min_separation_m() >= 0.9 * 2.5, truth.min_separation_m()
    assert result.success, result.reason  # every vehicle got to its goal
    assert result.safety["active_share"] > 0.0  # and the filter said where it acted
    _, bare = _fly(tmp_path, "swap_off", text, filtered=False)
    assert bare.collisions, "without the filter the straight planner should collide"


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_plug_in_flown_head_on_at_a_declared_sphere_keeps_its_clearance(
        tmp_path: Path, straight) -> None:  # type: ignore[no-untyped-def]
    centre, radius = np.array([30.0, 0.0, -5.0]), 2.0
    result, truth = _fly(tmp_path, "sphere_on", SPHERE, filtered=True)
    assert truth.collisions == [], truth.collisions
    assert _surface_clearance(truth, centre, radius) >= 1.0
    assert truth.min_separation_m() >= 0.9 * 2.5
    assert result.success, result.reason
    _, bare = _fly(tmp_path, "sphere_off", SPHERE, filtered=False)
    assert any(c["kind"] == "obstacle" for c in bare.collisions), bare.collisions


HEAD_ON = """
[mission]
name = "nsb_head_on"
takeoff_alt_m = 5.0
time_limit_s = 60.0

[[vehicles]]
name = "uav1"
spawn_ned_m = [0.0, 0.0, 0.0]
goal_ned_m = [60.0, 0.0, -5.0]

[goal]
radius_m = 1.0
hold_s = 1.0

[planner]
kind = "nsb"

[safety]
v_max_m_s = 5.8
d_safe_obstacle_m = 2.0
min_obstacle_clearance_m = 1.0

[sim]
airframe = "seed002_1p4kg"

[[world.obstacles]]
kind = "cylinder"
center_ned_m = [30.0, 0.0, 0.0]
radius_m = 0.8
"""


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_nsb_flown_head_on_at_a_declared_column_at_v_max_keeps_a_metre(tmp_path: Path) -> None:
    """NSB's row comes on at d_safe (2 m here) and lets the vehicle close at v_max (5.8
    m/s) until then: the safety layer's barrier brakes it in time. Before the layer held
    declared obstacles as it holds tracks, the stress suite's head-on mission (these
    figures) came within 0.24 m of the surface."""
    result, truth = _fly(tmp_path, "head_on", HEAD_ON, filtered=True)
    assert truth.collisions == []
    p = truth.pos_ned_m
    clearance = float((np.hypot(p[..., 0] - 30.0, p[..., 1]) - 0.8).min())
    assert clearance >= 1.0, clearance
    assert result.success, result.reason
