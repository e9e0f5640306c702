"""The obstacle tracker held against simulated truth.

Detections come from the simulator's own sensor model (:func:`sitl_sim.world.detect`,
body FRD, unlabelled, Gaussian noise) for vehicles that fly, roll and pitch; the truth
is where the simulator put each obstacle. Every random generator is seeded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from offboard.common.geometry import Obstacle
from offboard.domain import FleetState, ObstacleEstimate, SensedObstacle
from offboard.estimation.tracker import (
    TRACK_ID_BASE,
    Tracker,
    TrackerConfig,
    rotation_frd_to_ned,
    rotations_frd_to_ned,
    world_point,
)
from sitl_sim.world import SensorConfig, detect

RATE_HZ = 10.0
DT = 1.0 / RATE_HZ


def sensed(det: list, t_s: float, pos: np.ndarray, euler: np.ndarray) -> list[SensedObstacle]:
    """The simulator's detections as the service gets them: with the sensing vehicle's
    pose (world NED position; roll, pitch, yaw) at the detection's time."""
    return [SensedObstacle(d.vehicle, t_s, d.obstacle_id, d.rel_frd_m, 10.0,
                           tuple(float(v) for v in pos[d.vehicle]),
                           tuple(float(a) for a in euler[d.vehicle])) for d in det]


def fleet_at(t_s: float, pos: np.ndarray, vel: np.ndarray, euler: np.ndarray) -> FleetState:
    n = len(pos)
    return FleetState(t_s, tuple(f"uav{i + 1}" for i in range(n)), pos.copy(), vel.copy(),
                      euler[:, 2].copy(), np.ones(n, dtype=bool))


def fly(obstacles: tuple[Obstacle, ...], duration_s: float, cfg: TrackerConfig,
        vehicles: np.ndarray, vehicle_vel: np.ndarray | None = None,
        sensor: SensorConfig | None = None, seed: int = 7,
        wobble: bool = True) -> tuple[Tracker, list[tuple[float, tuple[ObstacleEstimate, ...]]]]:
    """Run the tracker on the simulator's sensor for ``duration_s``; the vehicles start at
    ``vehicles`` (N, 3), fly at ``vehicle_vel`` and rock in roll and pitch (``wobble``)."""
    rng = np.random.default_rng(seed)
    sensor = sensor or SensorConfig(range_m=10.0, fov_deg=180.0, noise_std_m=0.2,
                                    report="centre")
    n = len(vehicles)
    vv = np.zeros((n, 3)) if vehicle_vel is None else vehicle_vel
    tracker = Tracker(cfg)
    out = []
    for k in range(int(duration_s * RATE_HZ) + 1):
        t = k * DT
        pos = vehicles + vv * t
        euler = np.zeros((n, 3))
        if wobble:  # a vehicle rocks about 10 deg in roll and pitch, and yaws slowly
            euler[:, 0] = np.radians(10.0) * np.sin(1.3 * t + np.arange(n))
            euler[:, 1] = np.radians(8.0) * np.sin(0.9 * t + 2 * np.arange(n))
            euler[:, 2] = 0.1 * np.sin(0.3 * t)
        det = detect(pos, euler, obstacles, t, sensor, rng)
        tracker.step(t, sensed(det, t, pos, euler), fleet_at(t, pos, vv, euler))
        out.append((t, tracker.estimates(t)))
    return tracker, out


def test_the_frame_change_is_the_simulators_body_to_world_rotation() -> None:
    rng = np.random.default_rng(3)
    euler = rng.uniform(-1.0, 1.0, (20, 3))
    batched = rotations_frd_to_ned(euler)
    for e, r in zip(euler, batched):
        # scipy's intrinsic Z-Y-X (yaw, pitch, roll) is MAVLink's ATTITUDE convention
        ref = Rotation.from_euler("ZYX", [e[2], e[1], e[0]]).as_matrix()
        assert np.allclose(rotation_frd_to_ned(*e), ref, atol=1e-12)
        assert np.allclose(r, ref, atol=1e-12)
    d = SensedObstacle(0, 0.0, 65535, (1.0, 0.0, 0.0), 10.0, (5.0, 5.0, -2.0),
                       (0.0, 0.0, math.pi / 2))
    assert np.allclose(world_point(d), [5.0, 6.0, -2.0])  # ahead of a vehicle facing east
    assert world_point(SensedObstacle(0, 0.0, 65535, (1.0, 0.0, 0.0), 10.0)) is None


@pytest.mark.parametrize("model", ["cv", "imm"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_tracks_of_5_m_s_obstacles_meet_the_accuracy_bounds(model: str, seed: int) -> None:
    """0.2 m measurement noise: position RMSE <= 0.3 m, velocity RMSE <= 0.5 m/s, over
    every confirmed track from 1 s after the first detection (the velocity's settling)."""
    obstacles = (  # in view from the start, apart all the time
        Obstacle(1, "sphere", (8.0, -5.0, -5.0), 0.5, velocity_ned_m_s=(0.0, 5.0, 0.0)),
        Obstacle(2, "sphere", (3.0, 8.0, -3.0), 0.5, velocity_ned_m_s=(4.0, -3.0, 0.0)),
        Obstacle(3, "sphere", (5.0, 2.0, -8.0), 0.5, velocity_ned_m_s=(-3.0, 0.0, 4.0)),
    )
    vehicles = np.array([[0.0, 0.0, -5.0], [0.0, 5.0, -5.0]])
    _tracker, out = fly(obstacles, 3.0, TrackerConfig(model=model), vehicles,
                        vehicle_vel=np.array([[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]), seed=seed)
    pos_err, vel_err = [], []
    for t, est in out:
        truth = np.array([o.centre_at(t) for o in obstacles])
        assert len(est) <= len(obstacles), (t, est)
        if t < 1.0:
            continue
        assert len(est) == len(obstacles), (t, est)
        for e in est:
            k = int(np.argmin(np.linalg.norm(truth - e.center_ned_m, axis=1)))
            pos_err.append(float(np.linalg.norm(e.center_ned_m - truth[k])))
            vel_err.append(float(np.linalg.norm(e.velocity_ned_m_s - obstacles[k].velocity_at(t))))
    assert len(pos_err) >= 60, len(pos_err)
    rmse_p = math.sqrt(np.mean(np.square(pos_err)))
    rmse_v = math.sqrt(np.mean(np.square(vel_err)))
    assert rmse_p <= 0.3, rmse_p
    assert rmse_v <= 0.5, rmse_v
    assert all(e.position_cov_m2 is not None and e.source == "track" for _t, es in out for e in es)


def test_two_obstacles_that_cross_keep_their_identities() -> None:
    """Two 5 m/s obstacles cross at right angles through one point, 0.2 m noise: each
    track follows its own obstacle before and after."""
    t_cross = 1.6
    meet = np.array([8.0, 0.0, -5.0])
    a = Obstacle(1, "sphere", tuple(meet - np.array([5.0, 0.0, 0.0]) * t_cross), 0.5,
                 velocity_ned_m_s=(5.0, 0.0, 0.0))
    b = Obstacle(2, "sphere", tuple(meet - np.array([0.0, 5.0, 0.0]) * t_cross), 0.5,
                 velocity_ned_m_s=(0.0, 5.0, 0.0))
    vehicles = np.array([[-4.0, 0.0, -5.0]])
    sensor = SensorConfig(range_m=30.0, fov_deg=180.0, noise_std_m=0.2, report="centre")
    cfg = TrackerConfig(sensor_range_m=30.0)
    for seed in range(5):
        _tracker, out = fly((a, b), 3.2, cfg, vehicles, sensor=sensor, seed=seed)
        owner: dict[int, int] = {}  # track id -> obstacle id, from before the crossing
        for t, est in out:
            for e in est:
                nearest = min((a, b), key=lambda o: np.linalg.norm(e.center_ned_m - o.centre_at(t)))
                if t < t_cross - 0.5:
                    owner.setdefault(e.obstacle_id, nearest.obstacle_id)
                elif t > t_cross + 0.5 and e.obstacle_id in owner:
                    assert owner[e.obstacle_id] == nearest.obstacle_id, (seed, t)
        assert sorted(owner.values()) == [1, 2], (seed, owner)
        last = out[-1][1]
        assert {e.obstacle_id for e in last} == set(owner), (seed, last)  # still the same two


def test_a_track_is_deleted_after_its_obstacle_leaves_the_field_of_view() -> None:
    """An obstacle flies past a still vehicle facing north and out of its front half: no
    track is left max_unseen_s after it left, and none while it was behind."""
    o = Obstacle(1, "sphere", (4.0, -3.0, -5.0), 0.5, velocity_ned_m_s=(-5.0, 0.0, 0.0))
    cfg = TrackerConfig(max_unseen_s=1.0)
    tracker, out = fly((o,), 4.0, cfg, np.array([[0.0, 0.0, -5.0]]), wobble=False)
    left_s = 0.8 + 0.1  # the centre crosses the vehicle's y-z plane at 0.8 s
    assert any(est for t, est in out if t < left_s)
    assert all(not est for t, est in out if t > left_s + cfg.max_unseen_s + 0.2)
    assert tracker.tracks == [] and tracker.deleted >= 1


def test_a_track_is_deleted_when_its_obstacle_vanishes_in_view() -> None:
    """In plain view, no hit for max_silent_s: gone."""
    o = Obstacle(1, "sphere", (6.0, 0.0, -5.0), 0.5)
    rng = np.random.default_rng(1)
    sensor = SensorConfig(noise_std_m=0.2, report="centre")
    tracker = Tracker(TrackerConfig(max_silent_s=0.5))
    pos, euler, vel = np.array([[0.0, 0.0, -5.0]]), np.zeros((1, 3)), np.zeros((1, 3))
    for k in range(40):
        t = k * DT
        det = detect(pos, euler, (o,) if t < 2.0 else (), t, sensor, rng)
        tracker.step(t, sensed(det, t, pos, euler), fleet_at(t, pos, vel, euler))
        if 1.0 < t < 2.0:
            assert len(tracker.estimates(t)) == 1
        if t > 2.0 + 0.5 + 0.15:
            assert tracker.estimates(t) == ()


def test_two_vehicles_seeing_one_obstacle_make_one_track() -> None:
    o = Obstacle(1, "sphere", (6.0, 0.0, -5.0), 0.5, velocity_ned_m_s=(0.0, 2.0, 0.0))
    vehicles = np.array([[0.0, -3.0, -5.0], [0.0, 3.0, -5.0], [2.0, 0.0, -9.0]])
    tracker, out = fly((o,), 3.0, TrackerConfig(), vehicles)
    for t, est in out[5:]:
        assert len(est) == 1, (t, est)
        assert np.linalg.norm(est[0].center_ned_m - o.centre_at(t)) < 0.6
    assert len({e.obstacle_id for _t, est in out for e in est}) == 1
    assert all(tr.track_id >= TRACK_ID_BASE for tr in tracker.tracks)


def test_fleet_members_are_never_tracked() -> None:
    """Vehicles that sense each other (and a real obstacle): one track, the obstacle's."""
    o = Obstacle(1, "sphere", (7.0, 0.0, -5.0), 0.5)
    vehicles = np.array([[0.0, -2.0, -5.0], [2.0, 2.0, -5.0], [4.0, -1.0, -5.0]])
    vel = np.array([[1.0, 0.0, 0.0]] * 3)
    sensor = SensorConfig(noise_std_m=0.2, report="centre", detect_vehicles=True)
    tracker, out = fly((o,), 3.0, TrackerConfig(), vehicles, vel, sensor=sensor)
    assert tracker.excluded_fleet > 50  # they did see each other
    for t, est in out[5:]:
        assert len(est) == 1 and np.linalg.norm(est[0].center_ned_m - o.centre_at(t)) < 0.6


def test_declared_obstacles_are_not_tracked_again() -> None:
    o = Obstacle(1, "sphere", (7.0, 0.0, -5.0), 1.0)
    declared = (ObstacleEstimate(1, "sphere", np.array(o.center_ned_m), 1.0),)
    rng = np.random.default_rng(2)
    sensor = SensorConfig(noise_std_m=0.1)  # the nearest surface point
    tracker = Tracker(TrackerConfig())
    pos, euler, vel = np.array([[0.0, 0.0, -5.0]]), np.zeros((1, 3)), np.zeros((1, 3))
    for k in range(20):
        t = k * DT
        det = detect(pos, euler, (o,), t, sensor, rng)
        tracker.step(t, sensed(det, t, pos, euler), fleet_at(t, pos, vel, euler), declared)
    assert tracker.tracks == [] and tracker.excluded_declared == 20


def test_a_track_predicts_ahead_with_growing_covariance() -> None:
    o = Obstacle(1, "sphere", (8.0, -4.0, -5.0), 0.5, velocity_ned_m_s=(0.0, 4.0, 0.0))
    tracker, out = fly((o,), 2.0, TrackerConfig(), np.array([[0.0, 0.0, -5.0]]))
    t_end = out[-1][0]
    tr = tracker.tracks[0]
    p_now, c_now = tr.position_at(t_end)
    p_later, c_later = tr.position_at(t_end + 1.0)
    assert np.linalg.norm(p_later - o.centre_at(t_end + 1.0)) < 0.8
    assert np.trace(c_later) > np.trace(c_now)
    # and asking does not move the filter
    assert np.allclose(tr.position_at(t_end)[0], p_now)


def test_the_mission_table_sets_the_tracker(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from pathlib import Path

    from offboard.mission import MissionError, load_mission
    demo = Path(__file__).resolve().parents[2] / "config" / "missions" / "demo_triangle.toml"
    f = tmp_path / "m.toml"
    f.write_text(demo.read_text() + '\n[tracking]\nmodel = "imm"\nconfirm_hits = 2\n')
    m = load_mission(f)
    assert m.tracking is not None and m.tracking.model == "imm" and m.tracking.confirm_hits == 2
    f.write_text(demo.read_text() + "\n[tracking]\nenabled = false\n")
    assert load_mission(f).tracking is None
    f.write_text(demo.read_text() + "\n[tracking]\nconfirm_hits = 9\n")
    with pytest.raises(MissionError) as info:
        load_mission(f)
    assert info.value.key == "tracking.confirm_hits"
    assert load_mission(demo).tracking == TrackerConfig()  # on by default


def _one_scan(tracker: Tracker, t: float, rel: tuple[float, float, float],
              fleet: FleetState, declared: tuple[ObstacleEstimate, ...] = ()) -> None:
    d = SensedObstacle(0, t, 65535, rel, 10.0, tuple(fleet.pos_ned_m[0]), (0.0, 0.0, 0.0))
    tracker.step(t, [d], fleet, declared)


def test_what_a_vehicle_sees_close_by_is_not_itself() -> None:
    """A surface 0.8 m ahead of the sensing vehicle is an obstacle, not the vehicle."""
    tracker = Tracker(TrackerConfig())
    pos, vel, euler = np.array([[0.0, 0.0, -5.0]]), np.zeros((1, 3)), np.zeros((1, 3))
    for k in range(5):
        _one_scan(tracker, k * DT, (0.8, 0.0, 0.0), fleet_at(k * DT, pos, vel, euler))
    assert tracker.excluded_fleet == 0 and len(tracker.estimates(0.4)) == 1


def test_a_track_back_in_view_is_not_deleted_before_the_sensor_scans() -> None:
    """Out of view for 1 s (less than max_unseen_s), then in view again: kept until it
    has been silent in view for max_silent_s."""
    tracker = Tracker(TrackerConfig(max_silent_s=0.6, max_unseen_s=2.0))
    pos, vel = np.array([[0.0, 0.0, -5.0]]), np.zeros((1, 3))
    north, south = np.zeros((1, 3)), np.array([[0.0, 0.0, math.pi]])
    for k in range(5):  # confirmed, ahead
        _one_scan(tracker, k * DT, (6.0, 0.0, 0.0), fleet_at(k * DT, pos, vel, north))
    for k in range(5, 15):  # facing away for 1 s: no scans of it
        tracker.step(k * DT, [], fleet_at(k * DT, pos, vel, south))
    assert len(tracker.tracks) == 1
    tracker.step(1.5, [], fleet_at(1.5, pos, vel, north))  # back in view, not scanned yet
    assert len(tracker.tracks) == 1
    tracker.step(1.5 + 0.7, [], fleet_at(2.2, pos, vel, north))  # silent in view: gone
    assert tracker.tracks == []


def test_a_declared_obstacle_is_recognised_before_the_surface_shift() -> None:
    """Surface detections of a declared 0.5 m sphere, with tracks taken as 3 m spheres:
    the detection is compared where it was seen, so it is the declared one."""
    tracker = Tracker(TrackerConfig(obstacle_radius_m=3.0))
    declared = (ObstacleEstimate(1, "sphere", np.array([6.5, 0.0, -5.0]), 0.5),)
    pos, vel, euler = np.array([[0.0, 0.0, -5.0]]), np.zeros((1, 3)), np.zeros((1, 3))
    for k in range(6):
        _one_scan(tracker, k * DT, (6.0, 0.0, 0.0), fleet_at(k * DT, pos, vel, euler), declared)
    assert tracker.tracks == [] and tracker.excluded_declared == 6


def test_one_hit_of_m_confirms_at_the_first_detection() -> None:
    """confirm_hits = 1: the first detection is a confirmed track at once (with the
    initial velocity's uncertainty); 2 of 3 waits for the second."""
    pos, vel, euler = np.array([[0.0, 0.0, -5.0]]), np.zeros((1, 3)), np.zeros((1, 3))
    for hits, seen_after in ((1, 0), (2, 1)):
        tracker = Tracker(TrackerConfig(confirm_hits=hits, confirm_window=3,
                                        detection_point="centre"))
        for k in range(3):
            _one_scan(tracker, k * DT, (9.0 - k, 0.0, 0.0), fleet_at(k * DT, pos, vel, euler))
            est = tracker.estimates(k * DT)
            assert len(est) == (1 if k >= seen_after else 0), (hits, k)
        if hits == 1:
            first = Tracker(TrackerConfig(confirm_hits=1, confirm_window=3,
                                          detection_point="centre"))
            _one_scan(first, 0.0, (9.0, 0.0, 0.0), fleet_at(0.0, pos, vel, euler))
            (e,) = first.estimates(0.0)
            sigma_v = float(np.sqrt(np.linalg.eigvalsh(e.velocity_cov_m2_s2)[-1]))
            assert abs(sigma_v - TrackerConfig().initial_speed_m_s) < 1e-6


FIRST_DETECTIONS = """
import sys
import numpy as np
from offboard.domain import FleetState, SensedObstacle
from offboard.estimation.tracker import Tracker, TrackerConfig
for model in ("cv", "imm"):
    tracker = Tracker(TrackerConfig(model=model))
    before = set(sys.modules)
    fleet = FleetState(0.0, ("uav1",), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1),
                       np.ones(1, dtype=bool))
    for k in range(5):  # a first detection, then associations to its track
        t = 0.1 * k
        hit = SensedObstacle(0, t, 65535, (5.0 + 0.1 * k, 0.0, 0.0), 10.0, (0.0, 0.0, -5.0),
                             (0.0, 0.0, 0.0))
        tracker.step(t, [hit, hit], fleet)
        tracker.estimates(t)
        tracker.to_json(t)
    assert tracker.tracks, "no track"
    print(model, sorted(set(sys.modules) - before))
"""


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_first_detections_import_nothing() -> None:
    """Everything the tracker needs is imported when it is made, before the flight: an
    import inside a tick (filterpy and scipy.stats take most of a second) would stall the
    setpoint stream past an autopilot's offboard timeout. In a fresh interpreter, since
    this one has imported everything already."""
    import subprocess
    import sys
    from pathlib import Path

    r = subprocess.run([sys.executable, "-c", FIRST_DETECTIONS], capture_output=True,
                       text=True, timeout=100, cwd=Path(__file__).resolve().parents[2])
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:2] == ["cv []", "imm []"], r.stdout
