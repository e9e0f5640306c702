"""The log path rules as the documentation states them (docs/guide/fly.md), checked by
running them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_relative_log_path_is_relative_to_the_working_directory(tmp_path: Path) -> None:
    missions, work = tmp_path / "missions", tmp_path / "work"
    missions.mkdir()
    work.mkdir()
    mission = missions / "demo.toml"
    mission.write_text(DEMO.read_text().replace('log_path = "logs/demo_triangle.mcap"',
                                                'log_path = "logs/demo.mcap"'))
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(mission), "--lockstep",
                        "--no-live"], cwd=work, capture_output=True, text=True, timeout=100)
    assert r.returncode == 0, r.stdout + r.stderr
    # the flight log where the mission says, from the working directory; the truth log
    # beside it with the stem's name: demo.mcap -> demo.truth.mcap
    assert sorted(p.name for p in (work / "logs").iterdir()) == ["demo.mcap", "demo.truth.mcap"]
    assert not (missions / "logs").exists()
    assert f"flight log              logs{Path('/')}demo.mcap" in r.stdout
