"""A formation through a cluttered, moving world, flown by every planner with its
defaults, judged on the simulator's truth log.

Four vehicles in a line, 5 m apart, fly 120 m north through eight pillars while two
spheres shuttle across the corridor at 4 m/s (``config/missions/corridor_declared.toml``
and ``corridor_sensed.toml``: the spheres declared, or only sensed). Each planner gets
the whole fleet into its goal slots within the 120 s limit, with no contact of any
kind, every pair at 0.9 ``d_safe_vehicle_m`` or more and every vehicle centre 1 m or
more from every surface, and lands it. (Before the safety layer none did: NSB stalled
at each shuttle and timed out, DMPC timed out 0.45 m from a surface, the geometric
method collided twice, repulsion timed out, and A* lost the formation; DMPC then
failed its own formation bound, giving way to the pillars without saying so.)
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from offboard.harness.evaluate import Job, run_job
from sitl_sim.scenario import parse_scenario
from sitl_sim.world import obstacle_clearance_m
from tests.integration.truthlog import read_truth

REPO = Path(__file__).resolve().parents[2]
PLANNERS = ["nsb", "dmpc", "geometric", "repulsion", "astar"]


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize("world", ["declared", "sensed"])
@pytest.mark.parametrize("planner", PLANNERS)
def test_the_formation_gets_through_the_corridor_safely(tmp_path: Path, planner: str,
                                                        world: str) -> None:
    src = REPO / "config" / "missions" / f"corridor_{world}.toml"
    text = src.read_text()
    data = tomllib.loads(text)
    truth_path = tmp_path / "truth.mcap"
    row = run_job(Job(src.stem, text, str(src), planner, 0, 3.0, 1.0,
                      truth_path=str(truth_path)))
    assert not row["failed"], row["failure"]
    truth = read_truth(truth_path)
    assert truth.collisions == [], truth.collisions
    # the mission phase, and each vehicle's true distance from every surface in it
    t0, t1 = row["truth_window_s"]
    phase = (truth.t_s >= t0) & (truth.t_s <= t1)
    pos, t = truth.pos_ned_m[phase], truth.t_s[phase]
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=3)
    iu = np.triu_indices(pos.shape[1], 1)
    d_safe = data["safety"]["d_safe_vehicle_m"]
    assert float(d[:, iu[0], iu[1]].min()) >= 0.9 * d_safe
    scenario = parse_scenario(data, str(src), src.parent)
    clear = min(float(obstacle_clearance_m(p, scenario.obstacles, tt).min())
                for p, tt in zip(pos, t))
    assert clear >= 1.0, clear
    # every vehicle held its slot at the goal (its offset from the goal point) for
    # hold_s, within the time limit
    slots = np.array(data["goal"]["point_ned_m"]) + np.array(data["formation"]["offsets_ned_m"])
    inside = np.all(np.linalg.norm(pos - slots[None], axis=2) <= data["goal"]["radius_m"],
                    axis=1)
    hold = data["goal"]["hold_s"]
    limit = data["mission"]["time_limit_s"]
    held = False
    since = None
    for tt, ok in zip(t - t[0], inside):
        since = (tt if since is None else since) if ok else None
        if since is not None and tt - since >= hold and tt <= limit:
            held = True
            break
    assert held, f"not in the goal slots for {hold} s within {limit} s"
    assert truth.landed_and_disarmed()
    # and the service saw it so: no bound of its own (the formation's) failed the flight
    assert row["success"], row["reason"]
