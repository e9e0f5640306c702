"""Four broken planners flown in lockstep: the guard catches each, the fleet lands safely.

Each planner flies the mission's NSB for 4 s of the mission, then misbehaves every tick.
Judged on the simulator's truth (no contact, everyone landed and disarmed) and on the
flight log's raw records (the fallbacks are recorded), not only on the service's summary.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from offboard.domain import FleetState, Setpoints, World
from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from offboard.planning.base import Planner
from offboard.service import build_planner
from tests.integration.truthlog import json_messages, read_truth

REPO = Path(__file__).resolve().parents[2]
MISSION = REPO / "config" / "missions" / "demo_triangle.toml"
GOOD_FOR_S = 4.0


class Breaks:
    """The mission's planner, until ``GOOD_FOR_S`` into the mission; then ``bad`` each tick."""

    name = "breaks"

    def __init__(self, inner: Planner, bad: Callable[[Setpoints], Setpoints]) -> None:
        self.inner = inner
        self.bad = bad
        self.t0: float | None = None

    def reset(self, fleet: FleetState, world: World) -> None:
        self.inner.reset(fleet, world)

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        if self.t0 is None:
            self.t0 = t_s
        sp = self.inner.plan(t_s, fleet, world)
        return sp if t_s - self.t0 < GOOD_FOR_S else self.bad(sp)


def _nan(sp: Setpoints) -> Setpoints:
    v = sp.vel_ned_m_s.copy()
    v[1, 0] = math.nan
    return Setpoints(v, sp.yaw_rad)


def _raise(sp: Setpoints) -> Setpoints:
    raise RuntimeError("solver diverged")


def _too_fast(sp: Setpoints) -> Setpoints:
    return Setpoints(np.tile([6.0, 0.0, 0.0], (len(sp.yaw_rad), 1)), sp.yaw_rad)  # v_max is 4


SLEEP_BUDGET_S = 0.1  # the sleeping case's budget (the mission's is 20 ms) ...


def _sleep(sp: Setpoints) -> Setpoints:
    time.sleep(3 * SLEEP_BUDGET_S)  # ... which each call overruns three times over
    return sp


CASES = [
    ("nan", _nan, "non-finite velocity for uav2"),
    ("raises", _raise, "planner raised RuntimeError: solver diverged"),
    ("too_fast", _too_fast, "6.00 m/s to uav1, above v_max_m_s = 4"),
    ("sleeps", _sleep, "budget"),
]


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("name,bad,words", CASES, ids=[c[0] for c in CASES])
def test_a_broken_planner_gets_the_fallback_and_the_fleet_lands(
        tmp_path: Path, name: str, bad: Callable[[Setpoints], Setpoints], words: str) -> None:
    mission = load_mission(MISSION)
    if name == "sleeps":
        # the sleeping planner: the budget judged on the machine's clock, as in real time
        # (in lockstep's own vehicle time a call takes none), and 100 ms, not the mission's
        # 20 ms: the good planner's calls before it (about 1 ms) stay within it however
        # loaded the machine, so that every fallback is the sleeper's. The others are
        # judged on vehicle time, where a loaded machine adds no fallback of its own
        mission = replace(mission, planner=replace(mission.planner, budget_s=SLEEP_BUDGET_S))
    log, truth_path = tmp_path / "flight.mcap", tmp_path / "truth.mcap"
    planner = Breaks(build_planner(mission), bad)
    flight = fly_lockstep(mission, log, planner=planner, truth_path=truth_path,
                          enforce_budget=name == "sleeps")
    r = flight.result
    assert not r.success
    assert r.reason.startswith(f"planner fault: {mission.safety.max_fallbacks} fallbacks in a row")
    assert words in r.reason, r.reason
    assert r.fallbacks == mission.safety.max_fallbacks
    assert r.left_armed == []
    # the fallbacks are in the log: brake-to-zero setpoints, flagged, with the reason
    ticks = [d for topic, _t, d in json_messages(log, ["/planner/tick"])]
    fallbacks = [d for d in ticks if d["fallback"]]
    assert len(fallbacks) == mission.safety.max_fallbacks - 1  # the last one aborts instead
    assert all(words in d["reason"] for d in fallbacks)
    assert ticks.index(fallbacks[0]) > 0.9 * GOOD_FOR_S * mission.planner.rate_hz
    phases = [d["phase"] for _topic, _t, d in json_messages(log, ["/planner/phase"])]
    assert phases[-2:] == ["abort", "aborted"] and "mission" in phases
    # truth: nothing touched anything, and every vehicle is down and disarmed
    truth = read_truth(truth_path)
    assert truth.collisions == []
    assert truth.landed_and_disarmed()
    assert truth.min_separation_m() > 1.0
