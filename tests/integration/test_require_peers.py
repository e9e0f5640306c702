"""The conformance tests and the real autopilots: with the peers gone, a conformance test
skips and says why; with ``OFFBOARD_REQUIRE_PEERS=1`` (as ``.ci/run`` runs) it fails,
named, instead. Finding out whether an autopilot runs happens at its first test, never
while the tests are collected: a stand-in ``px4`` and ``arducopter`` that leave a mark
when run leave none at collection."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow


def _pytest(args: list[str], peers: Path, require: bool) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, OFFBOARD_PEERS_DIR=str(peers))
    env.pop("OFFBOARD_REQUIRE_PEERS", None)
    if require:
        env["OFFBOARD_REQUIRE_PEERS"] = "1"
    # one process (-n 0): the inner run's few tests need no workers of their own
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-n", "0",
                           "-q", "-rfEs", *args], capture_output=True, text=True,
                          timeout=240, cwd=REPO, env=env)


@pytest.mark.timeout(300)
def test_without_the_peers_a_conformance_test_skips_or_fails_when_they_are_required(
        tmp_path: Path) -> None:
    test = "tests/conformance/test_px4.py"
    r = _pytest([test], tmp_path, require=False)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "skipped" in r.stdout and "PX4 SITL not found" in r.stdout, r.stdout
    assert "passed" not in r.stdout and "failed" not in r.stdout, r.stdout

    r = _pytest([test], tmp_path, require=True)
    assert r.returncode == 1, r.stdout + r.stderr
    assert f"ERROR {test}::" in r.stdout, r.stdout  # each test, by name
    assert "OFFBOARD_REQUIRE_PEERS is set and PX4 SITL not found" in r.stdout, r.stdout
    assert "skipped" not in r.stdout, r.stdout


@pytest.mark.timeout(300)
def test_collecting_the_conformance_tests_runs_no_autopilot(tmp_path: Path) -> None:
    mark = tmp_path / "ran"
    script = f"#!/bin/sh\necho \"$0 $*\" >> {mark}\necho px4 speedup\n"
    for rel in ("px4/bin/px4", "ardupilot/arducopter"):
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(script)
        path.chmod(0o755)
    r = _pytest(["--collect-only", "tests/conformance"], tmp_path, require=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "test_ardupilot.py" in r.stdout and "test_px4.py" in r.stdout, r.stdout
    assert not mark.exists(), mark.read_text()
