"""How close seed 004's head-on obstacle (mission b) must come, whatever the planner.

An oracle flies the mission in lockstep with the bundled simulator: it knows the
obstacle's true position from the start, flies at the mission's speed limit straight to
the goal, and at the first instant a sensor could see the obstacle (its centre within
the sensor's range) switches to one fixed escape: full speed in a horizontal direction
``heading`` degrees from the direction of flight (90 is straight to the side, 180 straight
back), level or climbing. Nothing a planner does with the same sensor can start earlier
or, among constant commands, do better than the best escape of the sweep. The closest
approach to the obstacle's centre is taken from the simulator's truth at every physics
step.

    python tools/headon_bound.py [--mission config/suites/seed004/b_head_on.toml] [--range M]
"""

from __future__ import annotations

import argparse
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from offboard.common.geometry import obstacle_centres
from offboard.domain import FleetState, Setpoints, World
from offboard.fleet import Fleet
from offboard.harness.lockstep import Lockstep
from offboard.mission import parse_mission
from sitl_sim.scenario import parse_scenario


class Oracle:
    name = "oracle"

    def __init__(self, harness: Lockstep, heading_deg: float, climb_m_s: float,
                 range_m: float) -> None:
        self.h, self.heading, self.climb, self.range_m = harness, heading_deg, climb_m_s, range_m
        self.escaping_at: float | None = None

    def reset(self, fleet: FleetState, world: World) -> None:
        self.escaping_at = None

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        v = float(world.v_max_m_s)
        sim = self.h.sim
        pos = sim.x[0, 0:3]
        c = obstacle_centres(sim.scenario.obstacles, sim.t_s)
        if self.escaping_at is None and float(np.linalg.norm(c[0] - pos)) <= self.range_m:
            self.escaping_at = sim.t_s
        goal = world.goal.final_slots_ned_m(world.formation_offsets_ned_m)[0]
        if self.escaping_at is None:
            d = goal - np.asarray(fleet.pos_ned_m[0], dtype=float)
            cmd = d / max(float(np.linalg.norm(d)), 1e-9) * min(v, float(np.linalg.norm(d)))
        else:
            vz = -min(self.climb, v)
            vh = math.sqrt(max(v * v - vz * vz, 0.0))
            a = math.radians(self.heading)
            cmd = np.array([vh * math.cos(a), vh * math.sin(a), vz])
        return Setpoints(cmd[None, :], np.full(1, np.nan), {})


def closest(mission_path: Path, heading: float, climb: float, range_m: float | None = None
            ) -> tuple[float, float | None]:
    text = mission_path.read_text()
    data = tomllib.loads(text)
    data["mission"]["time_limit_s"] = 40.0
    mission = parse_mission(data, str(mission_path), text, mission_path.parent)
    mission = replace(mission, planner=replace(mission.planner, budget_s=3600.0))
    scenario = parse_scenario(tomllib.loads(text), str(mission_path), mission_path.parent)
    harness = Lockstep(mission, scenario, seed=0)
    oracle = Oracle(harness, heading, climb,
                    scenario.sensor.range_m if range_m is None else range_m)
    best = [math.inf]

    def sample() -> None:
        sim = harness.sim
        if not sim.on_ground[0]:
            c = obstacle_centres(sim.scenario.obstacles, sim.t_s)[0]
            best[0] = min(best[0], float(np.linalg.norm(sim.x[0, 0:3] - c)))
        if oracle.escaping_at is not None and sim.t_s > oracle.escaping_at + 4.0:
            fleet.request_stop()

    harness.open()
    try:
        fleet = Fleet(mission, harness.links(), oracle, clock=harness.clock)
        harness.on_step = sample
        fleet.run()
    finally:
        harness.close()
    return best[0], oracle.escaping_at


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", type=Path,
                    default=Path("config/suites/seed004/b_head_on.toml"))
    ap.add_argument("--range", type=float, default=None,
                    help="escape from this range (m; default: the sensor's)")
    args = ap.parse_args()
    rows = []
    for climb in (0.0, 3.0):
        for heading in range(45, 181, 15):
            d, t0 = closest(args.mission, float(heading), climb, args.range)
            rows.append((d, heading, climb))
            print(f"escape {heading:3d} deg, climb {climb:.1f} m/s: closest {d:.2f} m "
                  f"(escape from t = {t0:.2f} s)")
    d, heading, climb = max(rows)
    print(f"best: {d:.2f} m to the centre (heading {heading} deg, climb {climb:.1f} m/s)")


if __name__ == "__main__":
    main()
