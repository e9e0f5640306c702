"""Obstacles nobody declared, moving across the fleet's path, flown over UDP.

``offboard fly --sitl`` flies ``config/missions/undeclared_crossing.toml``: three vehicles
with NSB, two 1 m spheres crossing at 2 m/s that the mission does not declare. The
vehicles' sensors report them, the tracker makes tracks of the reports, and NSB avoids
the tracks. Judged on the simulator's truth log: no contact, and every vehicle's centre
at least 1 m from every obstacle's surface at every sample.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.integration.sitl import port_free
from tests.integration.truthlog import json_messages, read_truth
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
MISSION = REPO / "config" / "missions" / "undeclared_crossing.toml"
BASE = next_ports().client_base  # this worker's block (tests/ports.py)


@pytest.mark.realtime  # over UDP against the wall clock
@pytest.mark.slow
@pytest.mark.timeout(200)
def test_nsb_flies_round_undeclared_moving_spheres_over_udp(tmp_path: Path) -> None:
    mission = tmp_path / "crossing.toml"
    mission.write_text(MISSION.read_text().replace(
        "[mission]\n", f"[mission]\nclient_base_port = {BASE}\n", 1))
    log = tmp_path / "flight.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mission), "--sitl",
                        "--speed", "2", "--no-live", "--log", str(log)],
                       capture_output=True, text=True, timeout=180, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    truth = read_truth(tmp_path / "flight.truth.mcap")
    assert truth.collisions == [] and truth.landed_and_disarmed()
    # every obstacle's true centre at every truth sample, from the truth log itself
    t_obs = np.array([t for t, _ in truth.obstacles])
    declared = truth.obstacles[0][1]
    assert len(declared) == 2
    # confirmed tracks: (vehicle time, position), vehicle time being the simulator's here
    confirmed = [(d["vehicle_time_s"], np.array(tr["position_ned_m"]))
                 for _topic, _t, d in json_messages(log, ["/tracks"])
                 for tr in d["tracks"] if tr["status"] == "confirmed"]
    met = []
    for j, ob in enumerate(declared):
        c = np.array([obs[j]["center_ned_m"] for _, obs in truth.obstacles])
        at = np.column_stack([np.interp(truth.t_s, t_obs, c[:, k]) for k in range(3)])
        dist = np.linalg.norm(truth.pos_ned_m - at[:, None, :], axis=2)
        clearance = dist - ob["radius_m"]
        assert clearance.min() >= 1.0, (ob["id"], float(clearance.min()))
        assert np.ptp(c[:, 1]) > 20.0  # it did move across
        # an obstacle that came within 7 m of a vehicle (the sensors reach 10 m) was
        # tracked: a confirmed track lay within 0.5 m of its true centre at the time.
        # Where the fleet meets the to-and-fro sphere depends on how the first crossing
        # went (over UDP its timing varies by seconds), and it may be 10 m off the path
        # then, out of reach; the first sphere is met in every flight
        if dist.min() <= 7.0:
            met.append(j)
            near = [float(np.linalg.norm(p - [np.interp(t, t_obs, c[:, k]) for k in range(3)]))
                    for t, p in confirmed]
            assert near and min(near) <= 0.5, (ob["id"], min(near, default=None))
    assert 0 in met, "the fleet never met the first sphere"
    # the planner knew of them only as tracks
    planned = {o["id"] for _topic, _t, d in json_messages(log, ["/planner/inputs"])
               for o in d["obstacles"]}
    assert planned and all(i >= 100_000 for i in planned)
    for port in [BASE + i for i in range(3)] + [BASE + 40 + i for i in range(3)]:
        assert port_free(port), port
