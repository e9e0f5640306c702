"""Mission files for the planner: good ones parse; bad ones get one line, exit 2, nothing flown."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offboard.mission import MissionError, formation_offsets, load_mission

REPO = Path(__file__).resolve().parents[2]
SEED002 = REPO / "config" / "missions" / "seed002_tetrahedron.toml"
PLANNER_MISSIONS = [REPO / "config" / "missions" / f for f in
                    ("seed002_tetrahedron.toml", "demo_triangle.toml", "swap_8.toml")]


@pytest.mark.parametrize("path", PLANNER_MISSIONS, ids=lambda p: p.stem)
def test_shipped_missions_load(path: Path) -> None:
    m = load_mission(path)
    if m.formation_offsets_ned_m is not None:
        assert len(m.vehicles) == len(m.formation_offsets_ned_m)
    else:  # a goal per vehicle
        assert all(v.route is not None for v in m.vehicles)
    assert m.final_slots_ned_m().shape == (len(m.vehicles), 3)
    assert m.planner.kind == "nsb"


def test_seed002_mission_has_the_seeds_parameters() -> None:
    m = load_mission(SEED002)
    gains = m.planner.params
    assert gains.lambda_o == 5.0 and gains.lambda_f == 5.0 and gains.r_d_m == 1.0
    assert m.safety.d_safe_obstacle_m == 7.0 and m.safety.v_max_m_s == 8.0
    assert len(m.vehicles) == 4 and [o.kind for o in m.world.obstacles] == ["sphere"] * 2
    # a regular tetrahedron of edge 6 m, centroid at the formation centre
    offs = m.offsets_array
    d = [math.dist(offs[i], offs[j]) for i in range(4) for j in range(i)]
    assert d == pytest.approx([6.0] * 6)
    assert offs.mean(axis=0) == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert m.vehicles[2].connection == "udpin:127.0.0.1:14542"  # from the index, per DESIGN
    assert [v.sysid for v in m.vehicles] == [1, 2, 3, 4] and {v.compid for v in m.vehicles} == {1}


def test_connections_are_pymavlinks_strings_and_ids_come_from_the_mission(
        tmp_path: Path) -> None:
    text = SEED002.read_text().replace(
        '[[vehicles]]\nname = "uav2"',
        '[[vehicles]]\nname = "uav2"\nconnection = "tcp:127.0.0.1:5770"\nsysid = 7\ncompid = 1',
        1).replace('[[vehicles]]\nname = "uav3"',
                   '[[vehicles]]\nname = "uav3"\nconnection = "/dev/ttyACM0:57600"', 1)
    path = tmp_path / "m.toml"
    path.write_text(text)
    m = load_mission(path)
    assert m.vehicles[1].connection == "tcp:127.0.0.1:5770" and m.vehicles[1].sysid == 7
    assert m.vehicles[2].connection == "/dev/ttyACM0:57600" and m.vehicles[2].sysid == 3


def test_formation_shapes() -> None:
    line = formation_offsets("line", 3, 2.0)
    assert line == [(0.0, -2.0, 0.0), (0.0, 0.0, 0.0), (0.0, 2.0, 0.0)]
    poly = formation_offsets("polygon", 4, 3.0)
    assert [math.hypot(p[0], p[1]) for p in poly] == pytest.approx([3.0] * 4)
    with pytest.raises(ValueError, match="4 vehicles"):
        formation_offsets("tetrahedron", 3, 5.0)


# (what to change in the seed 002 mission, the dotted key the error must name, words it must say)
BAD = [
    ("[planner]\nkind = \"nsb\"", "[planner]\nkind = \"magic\"", "planner.kind",
     "unknown planner kind 'magic' (known: astar, dmpc, geometric, nsb, repulsion, trajectory)"),
    ("v_max_m_s = 8.0", "v_max_m_s = -8.0", "safety.v_max_m_s", "must be >"),
    ("v_max_m_s = 8.0", 'v_max_m_s = "fast"', "safety.v_max_m_s", "expected a number"),
    ("size_m = 6.0", "size_m = 1.0", "formation.size_m", "inside d_safe_vehicle_m"),
    ("shape = \"tetrahedron\"", "shape = \"cube\"", "formation.shape", "unknown shape"),
    ("point_ned_m = [120.0, 0.0, -9.0]", "point_ned_m = [120.0, 0.0]", "goal.point_ned_m",
     "list of 3"),
    ("point_ned_m = [120.0, 0.0, -9.0]", "", "goal.point_ned_m", "missing"),
    ("lambda_o = 5.0", "lambda_0 = 5.0", "planner.nsb.lambda_0", "unknown parameter"),
    ("takeoff_alt_m = 5.0", "takeoff_alt_m = 0.2", "mission.takeoff_alt_m", "must be >="),
    ("[[vehicles]]\nname = \"uav2\"", "[[vehicles]]\nname = \"uav2\"\nautopilot = \"inav\"",
     "vehicles[1].autopilot", "must be one of"),
    ("[[vehicles]]\nname = \"uav2\"", "[[vehicles]]\nname = \"uav2\"\nconnection = \"ftp:x:1\"",
     "vehicles[1].connection", "udpin:HOST:PORT"),
    ("[[vehicles]]\nname = \"uav2\"", "[[vehicles]]\nname = \"uav2\"\nconnection = \"tcp:x:0\"",
     "vehicles[1].connection", "port must be in 1..65535"),
    ("[[vehicles]]\nname = \"uav2\"", "[[vehicles]]\nname = \"uav2\"\nsysid = 1",
     "vehicles[1].sysid", "own MAVLink system id"),
    ("[[vehicles]]\nname = \"uav2\"", "[[vehicles]]\nname = \"uav2\"\nsysid = 300",
     "vehicles[1].sysid", "must be <="),
    ("[[vehicles]]\nname = \"uav2\"", "[[vehicles]]\nname = \"uav1\"", "vehicles[1].name",
     "duplicate"),
    ("radius_m = 2.0\n\n[[world.obstacles]]", "radius_m = 0.0\n\n[[world.obstacles]]",
     "world.obstacles[0].radius_m", "must be >"),
    ("[safety]", "[safety]\nmax_speed = 3.0", "safety.max_speed", "unknown key"),
    ("[mission]", "[missions]", "missions", "unknown key"),
    ("[goal]", "[goal", "<toml>", "not valid TOML"),
]


def _bad_file(tmp_path: Path, old: str, new: str) -> Path:
    text = SEED002.read_text()
    assert old in text, old
    f = tmp_path / "bad.toml"
    f.write_text(text.replace(old, new, 1))
    return f


@pytest.mark.parametrize("old,new,key,words", BAD, ids=[b[2] for b in BAD])
def test_bad_mission_raises_an_error_naming_the_key(tmp_path: Path, old: str, new: str,
                                                    key: str, words: str) -> None:
    with pytest.raises(MissionError) as info:
        load_mission(_bad_file(tmp_path, old, new))
    assert info.value.key == key, str(info.value)
    assert words in str(info.value)


@pytest.mark.slow
@pytest.mark.parametrize("old,new,key,words", BAD[:6], ids=[b[2] for b in BAD[:6]])
def test_offboard_fly_exits_2_with_one_line_and_touches_no_vehicle(
    tmp_path: Path, old: str, new: str, key: str, words: str
) -> None:
    # a "vehicle" listening where vehicle 0 would be reached; nothing may arrive (closed
    # however the test ends: a socket left open would warn in a later test)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
        vehicle.bind(("127.0.0.1", 0))
        vehicle.settimeout(0.2)
        f = _bad_file(tmp_path, old, new)
        text = f.read_text().replace("[mission]\n", "[mission]\nclient_base_port = 31540\n", 1)
        text = text.replace('name = "uav1"\n',
                            f'name = "uav1"\nconnection = "udpout:127.0.0.1:{vehicle.getsockname()[1]}"\n', 1)
        f.write_text(text)
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(f), "--sitl", "--no-live"],
                           capture_output=True, text=True, timeout=60, cwd=REPO)
        assert r.returncode == 2, r.stdout + r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and key in lines[0] and words in lines[0], r.stderr
        assert r.stdout == ""  # no simulator was started, no summary
        assert time.monotonic() - t0 < 30
        with pytest.raises(socket.timeout):
            vehicle.recv(100)


SWAP = REPO / "config" / "missions" / "swap_8.toml"

# per-vehicle goals, no-fly zones and the new [safety] and [planner] keys
BAD_NEW = [
    (SEED002, '[[vehicles]]\nname = "uav2"',
     '[[vehicles]]\nname = "uav2"\ngoal_ned_m = [1.0, 2.0, -3.0]', "vehicles[1].goal_ned_m",
     "either a goal for the formation centre"),
    (SWAP, 'goal_ned_m = [-10.0, 0.0, -5.0]\n', "", "vehicles[0].goal_ned_m",
     "every vehicle needs one"),
    (SWAP, "[goal]", '[formation]\nshape = "line"\nsize_m = 3.0\n\n[goal]', "formation.shape",
     "no formation"),
    (SWAP, 'goal_ned_m = [-10.0, 0.0, -5.0]', 'goal_ned_m = [-7.0, -7.0, -5.0]',
     "vehicles[1].goal_ned_m", "inside d_safe_vehicle_m"),
    (SWAP, 'spawn_ned_m = [7.071, 7.071, 0.0]', 'spawn_ned_m = [10.0, 0.5, 0.0]',
     "vehicles[1].spawn_ned_m", "at least 1.0 m apart"),
    (SEED002, "[safety]", "[safety]\nmax_fallbacks = 0", "safety.max_fallbacks", "must be >= 1"),
    (SEED002, "rate_hz = 25", "rate_hz = 25\nbudget_s = 0.1", "planner.budget_s", "must be <="),
    (SEED002, "[planner.nsb]", '[planner.nsb]\nneighbour_rule = "polite"',
     "planner.nsb.neighbour_rule", "must be one of 'reciprocal', 'lower_id'"),
    (SEED002, "lambda_f = 5.0", "lambda_f = -1.0", "planner.nsb.lambda_f", "must be > 0.0"),
    (SEED002, "[[world.obstacles]]", "[[world.no_fly_zones]]\ncenter_ne_m = [1.0, 2.0, 3.0]\n"
     "radius_m = 2.0\n\n[[world.obstacles]]", "world.no_fly_zones[0].center_ne_m", "list of 2"),
    (SEED002, "takeoff_alt_m = 5.0", "takeoff_alt_m = 5.0\nlink_timeout_s = 0.1",
     "mission.link_timeout_s", "must be >= 0.5"),
]


@pytest.mark.parametrize("path,old,new,key,words", BAD_NEW, ids=[b[3] for b in BAD_NEW])
def test_bad_goals_zones_and_guard_settings_name_the_key(tmp_path: Path, path: Path, old: str,
                                                          new: str, key: str,
                                                          words: str) -> None:
    text = path.read_text()
    assert old in text, old
    f = tmp_path / "bad.toml"
    f.write_text(text.replace(old, new, 1))
    with pytest.raises(MissionError) as info:
        load_mission(f)
    assert info.value.key == key, str(info.value)
    assert words in str(info.value), str(info.value)


def test_every_nsb_parameter_can_be_set_from_the_mission(tmp_path: Path) -> None:
    """Each field of NsbParams, set to a value other than its default, reaches the planner."""
    import dataclasses

    from offboard.planning.nsb import NsbParams

    changed = {"lambda_o": 4.0, "lambda_f": 3.0, "r_d_m": 2.0, "leader_wait_error_m": 1.0,
               "tracking_gain": 0.5, "reference_leash_m": 1.5, "integrate_reference": False,
               "rcond": 1e-7, "saturation": "priority", "stacked_projectors": True,
               "feedforward_obstacle_velocity": False, "feedforward_neighbour_velocity": False,
               "avoid_closer_position": False, "neighbour_rule": "lower_id",
               "braking_m_s2": 3.0, "reaction_s": 0.5, "sidestep_gain": 0.5,
               "track_margin_sigma": 1.0, "track_as_column": False, "face_velocity": True,
               "goal_aware_d_safe": False, "project_slots": False, "leader_path": False,
               "leader_clearance_m": 2.0, "leader_lookahead_m": 4.0, "leader_replan_s": 2.0,
               "leader_min_speed_fraction": 0.1}
    assert set(changed) == {f.name for f in dataclasses.fields(NsbParams)}
    lines = [f"{k} = {v!r}".replace("'", '"').replace("True", "true").replace("False", "false")
             for k, v in changed.items()]
    table = SEED002.read_text().split("[planner.nsb]\n", 1)[1].split("\n\n", 1)[0]
    text = SEED002.read_text().replace("[planner.nsb]\n" + table,
                                       "[planner.nsb]\n" + "\n".join(lines))
    f = tmp_path / "all.toml"
    f.write_text(text)
    params = load_mission(f).planner.params
    assert dataclasses.asdict(params) == changed


def test_a_world_for_the_simulator_alone_has_no_goal_but_every_key_is_checked(
        tmp_path: Path) -> None:
    world = REPO / "config" / "missions" / "sitl_world_demo.toml"
    with pytest.raises(MissionError, match="goal.point_ned_m: missing"):
        load_mission(world)  # offboard cannot fly it
    m = load_mission(world, world_only=True)  # sitl-sim --mission takes it
    assert [v.route.final_ned_m for v in m.vehicles if v.route] == [v.spawn_ned_m for v in m.vehicles]
    bad = tmp_path / "w.toml"
    bad.write_text(world.read_text().replace("[mission]\n", "[mission]\nspeed = 3\n", 1))
    with pytest.raises(MissionError) as info:
        load_mission(bad, world_only=True)
    assert info.value.key == "mission.speed"


@pytest.mark.slow
def test_reading_a_mission_file_loads_no_compiler_and_no_filter_library(
        tmp_path: Path) -> None:
    """``offboard --help``, a mistyped path or a malformed table answer in a fraction of a
    second: the mission module brings neither numba (the geometry's compiled loop) nor
    filterpy and scipy.stats (the tracker). A fresh interpreter, so that nothing the
    test session imported counts."""
    probe = ("import sys\n"
             "import offboard.cli, offboard.mission\n"
             "heavy = sorted(m for m in ('numba', 'filterpy', 'scipy.stats') if m in sys.modules)\n"
             "print(','.join(heavy))\n")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", r.stdout
