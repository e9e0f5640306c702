"""Mission files: the simulator's tables parse into dataclasses; bad ones name the key."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from offboard.common.config import ConfigError
from sitl_sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
MISSIONS = sorted((REPO / "config" / "missions").glob("*.toml"))

GOOD = """
[mission]
origin = { lat_deg = 47.0, lon_deg = 8.0, alt_m = 400.0 }
[[vehicles]]
name = "a"
spawn_ned_m = [0.0, 0.0, 0.0]
[[world.obstacles]]
kind = "sphere"
center_ned_m = [10.0, 0.0, -3.0]
radius_m = 2.0
[sim]
airframe = "seed004_0p5kg"
[sim.params]
MIS_TAKEOFF_ALT = 4.0
"""


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_every_bundled_mission_loads(path: Path) -> None:
    sc = load_scenario(path)
    assert len(sc.vehicles) >= 1


def test_good_mission_parses_every_table(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    f.write_text(GOOD)
    sc = load_scenario(f)
    assert sc.origin.alt_m == 400.0
    assert sc.airframe.name == "seed004_0p5kg"
    assert sc.obstacles[0].radius_m == 2.0
    assert dict(sc.params) == {"MIS_TAKEOFF_ALT": 4.0}


BAD = [
    ("vehicles", lambda s: s.replace('[[vehicles]]\nname = "a"\nspawn_ned_m = [0.0, 0.0, 0.0]\n', "")),
    ("vehicles[0].spawn_ned_m", lambda s: s.replace("spawn_ned_m = [0.0, 0.0, 0.0]", "spawn_ned_m = [0.0, 0.0]")),
    ("vehicles[0].spawn_ned_m[1]", lambda s: s.replace("spawn_ned_m = [0.0, 0.0, 0.0]", 'spawn_ned_m = [0.0, "x", 0.0]')),
    ("world.obstacles[0].radius_m", lambda s: s.replace("radius_m = 2.0", "radius_m = -1.0")),
    ("world.obstacles[0].kind", lambda s: s.replace('kind = "sphere"', 'kind = "cube"')),
    ("sim.airframe", lambda s: s.replace("seed004_0p5kg", "no_such_frame")),
    ("sim.params.MIS_TAKEOF_ALT", lambda s: s.replace("MIS_TAKEOFF_ALT", "MIS_TAKEOF_ALT")),
    ("mission.origin.lat_deg", lambda s: s.replace("lat_deg = 47.0", "lat_deg = 123.0")),
    ("sim.physics_rate_hz", lambda s: s.replace("[sim]\n", "[sim]\nphysics_rate_hz = 100\n")),
    ("sim.sensor.fov_deg", lambda s: s + "\n[sim.sensor]\nfov_deg = 720.0\n"),
    ("<toml>", lambda s: s.replace("[sim]", "[sim")),
    ("world.colour", lambda s: s.replace("[[world.obstacles]]", "[world]\ncolour = 1\n[[world.obstacles]]")),
    # 3 m below the first: the simulator lifts it onto the ground, onto the first one
    ("vehicles[1].spawn_ned_m", lambda s: s.replace(
        "[[world.obstacles]]", '[[vehicles]]\nname = "b"\nspawn_ned_m = [0.0, 0.0, 3.0]\n'
        "[[world.obstacles]]", 1)),
]


@pytest.mark.parametrize("key,edit", BAD, ids=[b[0] for b in BAD])
def test_bad_mission_raises_one_error_naming_the_key(tmp_path: Path, key: str, edit) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "m.toml"
    f.write_text(edit(GOOD))
    with pytest.raises(ConfigError) as info:
        load_scenario(f)
    assert info.value.key == key, str(info.value)
    assert str(f) in str(info.value)


@pytest.mark.slow
def test_cli_exits_2_with_one_line_naming_the_key(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    f.write_text(GOOD.replace("radius_m = 2.0", 'radius_m = "big"'))
    r = subprocess.run([sys.executable, "-m", "sitl_sim", "--mission", str(f)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "world.obstacles[0].radius_m" in lines[0] and "expected a number" in lines[0]
    assert "sitl-sim ready" not in r.stdout


@pytest.mark.slow
def test_cli_rejects_a_missing_file_and_bad_speed(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "sitl_sim", "--mission", str(tmp_path / "none.toml")],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "no such file" in r.stderr
    r = subprocess.run([sys.executable, "-m", "sitl_sim", "--speed", "fast"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "--speed" in r.stderr


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[2] / "config"
                                         / "missions").glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_mission_loads_in_the_simulator(path: Path) -> None:
    scenario = load_scenario(path)
    assert len(scenario.vehicles) >= 1


@pytest.mark.slow
def test_the_simulators_arguments_and_mission_are_checked_without_its_compiled_code(
        tmp_path: Path) -> None:
    """``sitl-sim --help``, a bad argument or a malformed mission are answered before
    the simulator's numba-compiled dynamics load (about a second): the command line and
    the mission reader bring no numba. A fresh interpreter, so that nothing the test
    session imported counts; then a bad mission through the command itself."""
    mission = REPO / "config" / "missions" / "swap_10.toml"
    probe = ("import sys\n"
             "import sitl_sim.cli\n"
             "from sitl_sim.scenario import load_scenario\n"
             f"load_scenario({str(mission)!r})\n"
             "print('numba' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False", r.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text(mission.read_text().replace("d_safe_vehicle_m = 2.5", 'd_safe_vehicle_m = "x"'))
    r = subprocess.run([sys.executable, "-m", "sitl_sim", "--mission", str(bad)],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and "safety.d_safe_vehicle_m" in r.stderr, r.stderr
