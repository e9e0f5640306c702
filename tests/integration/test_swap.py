"""Eight vehicles exchange places through the centre of a circle (``swap_8.toml``), flown in
lockstep with the bundled simulator and judged on the simulator's truth log."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import cast

import numpy as np
import pytest
from mcap.reader import make_reader

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import Mission, load_mission
from offboard.planning.nsb import NsbParams, NsbPlanner

REPO = Path(__file__).resolve().parents[2]
MISSION = REPO / "config" / "missions" / "swap_8.toml"


def read_truth(path: Path) -> tuple[np.ndarray, np.ndarray, list[dict[str, object]]]:
    """(t (T,), pos (T, N, 3), the /truth/collisions messages)."""
    ts, pos = [], []
    with open(path, "rb") as f:
        for _s, _ch, msg in make_reader(f).iter_messages(topics=["/truth/vehicles"]):
            d = json.loads(msg.data)
            ts.append(d["t_s"])
            pos.append([v["pos_ned_m"] for v in d["vehicles"]])
    with open(path, "rb") as f:
        collisions = [json.loads(msg.data) for _s, _ch, msg
                      in make_reader(f).iter_messages(topics=["/truth/collisions"])]
    return np.array(ts), np.array(pos), collisions


def min_separation(pos: np.ndarray) -> float:
    """Smallest distance between any two vehicles over the whole log, (T, N, 3) -> m."""
    n = pos.shape[1]
    d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=3)
    iu = np.triu_indices(n, 1)
    return float(d[:, iu[0], iu[1]].min())


def test_swap_mission_is_the_exchange_it_describes() -> None:
    m = load_mission(MISSION)
    spawn = np.array([v.spawn_ned_m for v in m.vehicles])
    goals = m.final_slots_ned_m()
    assert len(m.vehicles) == 8 and not m.has_formation
    # every goal is the opposite point of the circle, at one altitude
    np.testing.assert_allclose(goals[:, :2], -spawn[:, :2], atol=1e-3)
    assert np.ptp(goals[:, 2]) == 0.0 and np.ptp(np.linalg.norm(spawn[:, :2], axis=1)) < 1e-3
    assert m.planner.params.neighbour_rule == "reciprocal"
    # on the ground the vehicles already keep the flight's bound
    assert min_separation(spawn[None]) >= 0.9 * m.safety.d_safe_vehicle_m


def fly(mission: Mission, tmp_path: Path, planner: NsbPlanner | None = None
        ) -> tuple[bool, str, np.ndarray, np.ndarray, list[dict[str, object]]]:
    truth = tmp_path / "truth.mcap"
    flight = fly_lockstep(mission, log_path=None, truth_path=truth, planner=planner)
    t, pos, collisions = read_truth(truth)
    return flight.result.success, flight.result.reason, t, pos, collisions


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_swap_8_keeps_d_safe_and_every_vehicle_reaches_its_goal(tmp_path: Path) -> None:
    m = load_mission(MISSION)
    ok, reason, t, pos, collisions = fly(m, tmp_path)
    assert ok, reason
    assert not collisions, collisions
    d_safe = m.safety.d_safe_vehicle_m
    sep = min_separation(pos)
    assert sep >= 0.9 * d_safe, sep  # measured 6.30 m (lockstep, seed 0)
    goals = m.final_slots_ned_m()
    closest = np.linalg.norm(pos - goals[None], axis=2).min(axis=0)
    assert np.all(closest <= m.goal.radius_m), closest
    # the symmetric meeting was resolved by the roundabout: every vehicle went half way
    # round the centre, all the same way (measured -3.12 rad each)
    swept = np.unwrap(np.arctan2(pos[:, :, 1], pos[:, :, 0]), axis=0)
    swept = swept[-1] - swept[0]
    assert np.all(np.abs(np.abs(swept) - np.pi) < 0.3), swept
    assert np.all(np.sign(swept) == np.sign(swept[0])), swept


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_swap_8_with_the_lower_id_rule_loses_separation(tmp_path: Path) -> None:
    """The same flight with seed 002's rule, as published (no safety filter): uav1 flies
    straight at v_max and the others cannot keep clear alone (the defect the reciprocal
    rule removes)."""
    m = load_mission(MISSION)
    bare = dataclasses.replace(m, safety=dataclasses.replace(
        m.safety, filter=dataclasses.replace(m.safety.filter, enabled=False)))
    seed_rule = dataclasses.replace(cast(NsbParams, m.planner.params), neighbour_rule="lower_id")
    _ok, _reason, _t, pos, _collisions = fly(bare, tmp_path, NsbPlanner(seed_rule))
    assert min_separation(pos) < 0.9 * m.safety.d_safe_vehicle_m
