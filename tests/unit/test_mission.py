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
                    ("seed002_tetrahedron.toml", "demo_triangle.toml")]


@pytest.mark.parametrize("path", PLANNER_MISSIONS, ids=lambda p: p.stem)
def test_shipped_missions_load(path: Path) -> None:
    m = load_mission(path)
    assert len(m.vehicles) == len(m.formation_offsets_ned_m)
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
     "unknown planner kind 'magic' (known: nsb"),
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
    ("[[vehicles]]\nname = \"uav2\"", "[[vehicles]]\nname = \"uav2\"\nconnection = \"tcp:x:1\"",
     "vehicles[1].connection", "udpin:HOST:PORT"),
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


@pytest.mark.parametrize("old,new,key,words", BAD[:6], ids=[b[2] for b in BAD[:6]])
def test_offboard_fly_exits_2_with_one_line_and_touches_no_vehicle(
    tmp_path: Path, old: str, new: str, key: str, words: str
) -> None:
    # a "vehicle" listening where vehicle 0 would be reached; nothing may arrive
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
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
    vehicle.close()
