"""The lockstep harness: deterministic for a seed, one clock for everything, the real log.

A lockstep flight runs the same codec, link, fleet, guard and planner code as a UDP
flight; the simulator's MAVLink bytes go through an in-memory network.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from offboard.harness.lockstep import fly_lockstep, load_sim_scenario
from offboard.mission import load_mission
from tests.integration.truthlog import json_messages, read_truth

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"


def _channel(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with open(path, "rb") as f:
        return [(m.log_time, bytes(m.data))
                for _s, _c, m in make_reader(f).iter_messages(topics=[topic])]


def _fly(tmp: Path, name: str, seed: int) -> tuple[Path, int]:
    """(log, guard fallbacks) of one lockstep flight of the demo with lossy links."""
    mission = load_mission(DEMO)
    # lossy, delayed links: the seeded fault generator is part of what must repeat
    scenario = load_sim_scenario(mission, loss=0.1, latency_ms=20.0)
    log = tmp / f"{name}.mcap"
    flight = fly_lockstep(mission, log, seed=seed, scenario=scenario,
                          truth_path=tmp / f"{name}.truth.mcap")
    assert flight.result.mission_time_s > 10.0, flight.result.reason
    return log, flight.result.fallbacks


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_runs_with_one_seed_record_byte_identical_setpoints(tmp_path: Path) -> None:
    # in lockstep the budget is judged in vehicle time, in which a call takes none: a
    # loaded machine makes no tick a fallback, and the pair repeats however long it took
    (a, fa), (b, fb) = _fly(tmp_path, "a", 7), _fly(tmp_path, "b", 7)
    assert fa == fb == 0, (fa, fb)
    c, _ = _fly(tmp_path, "c", 8)
    sp_a, sp_b = _channel(a, "/planner/setpoints"), _channel(b, "/planner/setpoints")
    assert len(sp_a) > 500
    assert sp_a == sp_b  # log time and bytes, message by message
    for topic in ("/planner/inputs", "/mavlink/uav2/tx"):
        assert _channel(a, topic) == _channel(b, topic), topic
    assert _channel(a.with_suffix(".truth.mcap"), "/truth/vehicles") == _channel(
        b.with_suffix(".truth.mcap"), "/truth/vehicles")
    # another seed loses other frames: the flight differs (the comparison can fail)
    assert _channel(c, "/planner/setpoints") != sp_a


MOVING = """
[[world.obstacles]]
id = 5
kind = "sphere"
center_ned_m = [30.0, -12.0, -8.0]   # patrols well clear of the formation's track
radius_m = 0.5
path_ned_m = [[30.0, -20.0, -8.0], [36.0, -20.0, -8.0]]
path_speed_m_s = 1.5
"""


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_moving_obstacles_reach_the_planner_on_the_vehicles_clock_with_their_velocity(
        tmp_path: Path) -> None:
    path = tmp_path / "moving.toml"
    path.write_text(DEMO.read_text() + MOVING)
    mission = load_mission(path)
    log, truth_path = tmp_path / "f.mcap", tmp_path / "truth.mcap"
    flight = fly_lockstep(mission, log, truth_path=truth_path)
    assert flight.result.mission_time_s > 10.0, flight.result.reason
    samples = read_truth(truth_path).obstacles
    t_truth = np.array([t for t, _ in samples])
    c_truth = np.array([{o["id"]: o for o in obs}[5]["center_ned_m"] for _, obs in samples])
    compared = 0
    for _topic, _t, d in json_messages(log, ["/planner/inputs"]):
        t = d["vehicle_time_s"]
        seen = {o["id"]: o for o in d["obstacles"]}[5]
        k = int(np.searchsorted(t_truth, t))
        if not 0 < k < len(t_truth):
            continue
        # the truth between its samples on either side, where both lie on one leg of the
        # path (a straight line at the path speed): exact by linear interpolation
        t0, t1, c0, c1 = t_truth[k - 1], t_truth[k], c_truth[k - 1], c_truth[k]
        if abs(np.linalg.norm(c1 - c0) - 1.5 * (t1 - t0)) > 1e-9:
            continue  # a turn of the path between the samples
        true = c0 + (c1 - c0) * (t - t0) / (t1 - t0)
        # where the planner was told it is, at the tick's vehicle time = where it was
        np.testing.assert_allclose(seen["center_ned_m"], true, atol=1e-6)
        v = np.asarray(seen["velocity_ned_m_s"])
        assert np.linalg.norm(v) == pytest.approx(1.5, abs=1e-9)  # a path obstacle moves
        compared += 1
    assert compared > 100


ZONE = """
[[world.no_fly_zones]]
id = 3
center_ne_m = [20.0, 1.5]   # on the formation's track
radius_m = 1.5
"""


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_no_fly_zone_is_known_to_the_planner_and_kept_out_of(tmp_path: Path) -> None:
    path = tmp_path / "zone.toml"
    path.write_text(DEMO.read_text().replace("[[world.obstacles]]", "[[world.obstacles_]]")
                    .replace("[[world.obstacles_]]\nkind = \"sphere\"\ncenter_ned_m = "
                             "[20.0, 1.0, -4.0]\nradius_m = 1.5\n", "") + ZONE)
    mission = load_mission(path)
    assert mission.world.obstacles == () and mission.no_fly_zones[0].zone_id == 3
    log, truth_path = tmp_path / "f.mcap", tmp_path / "truth.mcap"
    flight = fly_lockstep(mission, log, truth_path=truth_path)
    assert flight.result.mission_time_s > 10.0, flight.result.reason
    truth = read_truth(truth_path)
    assert [c for c in truth.collisions if c["kind"] == "no_fly_zone"] == []
    # the zone was really in the way: someone came within d_safe of its boundary
    horiz = np.linalg.norm(truth.pos_ned_m[:, :, :2] - np.array([20.0, 1.5]), axis=2) - 1.5
    assert 0.0 < horiz.min() < mission.safety.d_safe_obstacle_m
    # and the planner's diagnostics went out with the ticks: avoidance rows were active
    # (a tick the guard replaced, on a loaded machine, has no planner diagnostics)
    ticks = [d for _topic, _t, d in json_messages(log, ["/planner/tick"]) if not d["fallback"]]
    assert max(d["diagnostics"]["avoidance_rows"] for d in ticks) >= 1
