"""A flight is a success only if the simulator's truth agrees.

The demo mission gets an obstacle on the apex vehicle's track that the planner is not
told about (``known = false``). The service's own figures look fine, as they only count
obstacles it knows; the truth log holds the collision, and ``offboard fly`` must exit
non-zero naming it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.truthlog import json_messages, read_truth

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"

UNKNOWN = """
[[world.obstacles]]
id = 7
kind = "sphere"
center_ned_m = [14.0, 0.0, -3.5]   # on uav1's track (the triangle's apex)
radius_m = 1.0
known = false
"""


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_hitting_an_obstacle_the_planner_did_not_know_fails_the_flight(tmp_path: Path) -> None:
    mission = tmp_path / "demo_unknown.toml"
    mission.write_text(DEMO.read_text() + UNKNOWN)
    log = tmp_path / "flight.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mission), "--lockstep",
                        "--no-live", "--log", str(log)],
                       capture_output=True, text=True, timeout=100, cwd=REPO)
    out = r.stdout
    assert r.returncode == 1, out + r.stderr
    assert "FAILED" in out and "collision(s) in the simulator's truth" in out, out
    assert "uav1 hit obstacle 7 (not known to the planner)" in out, out
    # the truth log, read independently, holds the same contact
    truth = read_truth(tmp_path / "flight.truth.mcap")
    hits = [c for c in truth.collisions if c["kind"] == "obstacle" and c["other"] == 7]
    assert hits and {c["vehicle"] for c in hits} == {0}
    assert truth.landed_and_disarmed()
    # what uav1's sensor reported reached the planner's world (unlabelled, body FRD),
    # before the contact: the estimate stage passes detections on
    first_hit_s = min(c["t_s"] for c in hits)
    seen = [det for _topic, _t, d in json_messages(log, ["/planner/inputs"])
            for det in d["detections"] if det["vehicle"] == 0 and det["t_s"] < first_hit_s]
    assert seen and all(det["obstacle_id"] == 65535 for det in seen)
    assert min(sum(x * x for x in det["rel_frd_m"]) ** 0.5 for det in seen) < 3.0
