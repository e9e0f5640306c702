"""A planner from outside the package: registered, typed parameters from the mission, flown.

``RoutePlanner`` flies the formation through the points of a CSV file (a path
parameter), ``laps`` times (an int parameter), then to the mission's goal. The flight
is judged on the simulator's truth: the formation's centre really visited each point,
lap after lap, so the parameters reached the planner.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from offboard.common.config import ConfigError
from offboard.domain import FleetState, Setpoints, World
from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from offboard.planning import registry
from offboard.planning.base import PlannerContext
from offboard.planning.params import param
from tests.integration.truthlog import read_truth


@dataclass(frozen=True)
class RouteParams:
    route_file: Path = param(exists=True, doc="CSV of n,e,d points for the formation centre")
    laps: int = param(1, ge=1, doc="times through the route")
    gain: float = param(0.8, gt=0.0, doc="position gain (1/s)")
    reach_m: float = param(0.8, gt=0.0, doc="when a point counts as reached")


class RoutePlanner:
    name = "route"

    def __init__(self, params: RouteParams, ctx: PlannerContext) -> None:
        pts = np.loadtxt(params.route_file, delimiter=",", ndmin=2)
        self.route = np.tile(pts, (params.laps, 1))
        self.p = params
        self.k = 0

    def reset(self, fleet: FleetState, world: World) -> None:
        self.k = 0

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        off = np.asarray(world.formation_offsets_ned_m)
        centre = world.goal.centre.final_ned_m if world.goal.centre is not None else None
        target = self.route[self.k] if self.k < len(self.route) else centre
        err = target + off - fleet.pos_ned_m
        if self.k < len(self.route) and np.all(np.linalg.norm(err, axis=1) < self.p.reach_m):
            self.k += 1
        v = self.p.gain * err
        speed = np.linalg.norm(v, axis=1, keepdims=True)
        v = np.where(speed > world.v_max_m_s, v * (world.v_max_m_s / np.maximum(speed, 1e-9)), v)
        return Setpoints(v, np.full(fleet.n, np.nan), {"route_index": self.k})


SPEC = registry.PlannerSpec("route", RouteParams, RoutePlanner, "fly a CSV route")

MISSION = """
[mission]
name = "route"
takeoff_alt_m = 3.0
time_limit_s = 120.0

[[vehicles]]
name = "a"
spawn_ned_m = [0.0, -3.0, 0.0]
[[vehicles]]
name = "b"
spawn_ned_m = [0.0, 3.0, 0.0]

[formation]
shape = "line"
size_m = 4.0

[goal]
point_ned_m = [0.0, 0.0, -3.0]
radius_m = 0.8
hold_s = 1.0

[planner]
kind = "route"

[planner.route]
route_file = "route.csv"
laps = 2

[safety]
v_max_m_s = 3.0
d_safe_vehicle_m = 2.0
"""


@pytest.fixture
def route_planner():  # type: ignore[no-untyped-def]
    registry.register(SPEC)
    yield SPEC
    registry.unregister("route")


def _mission(tmp_path: Path, text: str = MISSION) -> Path:
    (tmp_path / "route.csv").write_text("12.0,0.0,-3.0\n12.0,10.0,-3.0\n")
    path = tmp_path / "route.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_registered_planner_flies_with_its_typed_parameters(tmp_path: Path,
                                                              route_planner) -> None:  # type: ignore[no-untyped-def]
    mission = load_mission(_mission(tmp_path))
    assert mission.planner.params == RouteParams(route_file=tmp_path / "route.csv", laps=2)
    flight = fly_lockstep(mission, None, truth_path=tmp_path / "truth.mcap")
    assert flight.result.success, flight.result.reason
    truth = read_truth(tmp_path / "truth.mcap")
    assert truth.collisions == [] and truth.landed_and_disarmed()
    centre = truth.pos_ned_m.mean(axis=1)
    # visits of the route's points, in order: two laps of (12, 0) then (12, 10)
    points = {0: np.array([12.0, 0.0, -3.0]), 1: np.array([12.0, 10.0, -3.0])}
    visits: list[int] = []
    for c in centre:
        for k, p in points.items():
            if np.linalg.norm(c - p) < 1.0 and (not visits or visits[-1] != k):
                visits.append(k)
    assert visits == [0, 1, 0, 1]


@pytest.mark.parametrize("old,new,key,words", [
    ("laps = 2", "laps = 1.5", "planner.route.laps", "expected an integer, got 1.5"),
    ("laps = 2", "laps = 0", "planner.route.laps", "must be >= 1, got 0"),
    ('route_file = "route.csv"', 'route_file = "nope.csv"', "planner.route.route_file",
     "no such file"),
    ('route_file = "route.csv"\n', "", "planner.route.route_file", "missing"),
    ("laps = 2", "lapz = 2", "planner.route.lapz", "unknown parameter"),
])
def test_the_planners_parameters_are_checked_naming_the_key(
        tmp_path: Path, route_planner, old: str, new: str, key: str, words: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError) as info:
        load_mission(_mission(tmp_path, MISSION.replace(old, new)))
    assert info.value.key == key and words in str(info.value), str(info.value)


def test_a_planner_of_another_package_registers_through_the_entry_point_group(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A distribution on the path that declares ``offboard.planners`` is found by kind."""
    pkg = tmp_path / "site" / "extra_planner"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(textwrap.dedent("""
        from dataclasses import dataclass
        from offboard.planning.params import param
        from offboard.planning.registry import PlannerSpec

        @dataclass(frozen=True)
        class HoverParams:
            steps: int = param(3, ge=1)

        class Hover:
            name = "hover"
            def __init__(self, params, ctx):
                self.params = params
            def reset(self, fleet, world):
                pass
            def plan(self, t_s, fleet, world):
                raise NotImplementedError

        def spec():
            return PlannerSpec("hover", HoverParams, Hover)
    """))
    dist = tmp_path / "site" / "extra_planner-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: extra-planner\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[offboard.planners]\nhover = extra_planner:spec\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    assert "hover" in registry.kinds()
    spec = registry.get_spec("hover")
    text = MISSION.replace('kind = "route"', 'kind = "hover"').replace(
        '[planner.route]\nroute_file = "route.csv"\nlaps = 2', "[planner.hover]\nsteps = 7")
    mission = load_mission(_mission(tmp_path, text))
    assert mission.planner.kind == "hover" and mission.planner.params.steps == 7
    planner = spec.build(mission.planner.params, PlannerContext(("a", "b"), 25.0))
    assert planner.name == "hover"
