"""``offboard agent`` against real PX4 v1.16 SITL with SIH: one agent flies one instance,
and three agents, one per instance, fly a formation exchanging their plans over Zenoh.
Judged on the raw frames of each agent's log, decoded with plain pymavlink."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from offboard.mission import load_mission
from tests.conformance.peers import REPO_ROOT, mission_toml, px4_fleet
from tests.conformance.rawlog import assert_landed_at_goal, of_type, raw_frames
from tests.ports import next_ports

CACHE = Path(__file__).resolve().parents[2] / ".pytest_cache" / "peers"
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("px4_peer")]

SPAWNS = [(0.0, -4.0, 0.0), (0.0, 0.0, 0.0), (0.0, 4.0, 0.0)]
FIRST = 5  # PX4 instances 5, 6, 7: system ids 6, 7, 8, sending to 14545..14547


def _mission(tmp: Path, n: int, planner: str) -> Path:
    conns = [f"udpin:127.0.0.1:{14540 + FIRST + i}" for i in range(n)]
    parts = mission_toml("px4_agents", SPAWNS[:n], "px4", conns).split("[[vehicles]]\n")
    for i in range(n):
        parts[i + 1] = f"sysid = {FIRST + i + 1}\n" + parts[i + 1]
    text = "[[vehicles]]\n".join(parts)
    if planner == "dmpc":
        text = text.replace('[planner]\nkind = "nsb"\nrate_hz = 20\n',
                            '[planner]\nkind = "dmpc"\nrate_hz = 20\n')
        assert 'kind = "dmpc"' in text
    path = tmp / "mission.toml"
    path.write_text(text)
    return path


def _agents(mission_path: Path, tmp: Path, base: int) -> list[subprocess.Popen[str]]:
    mission = load_mission(mission_path)
    ports = [base + v.index for v in mission.vehicles]
    procs = []
    for v in mission.vehicles:
        cmd = [sys.executable, "-m", "offboard", "agent", str(mission_path), "--vehicle",
               v.name, "--log", str(tmp / f"{v.name}.mcap"), "--json",
               "--listen", str(ports[v.index])]
        for p in ports:
            if p != ports[v.index]:
                cmd += ["--peer", str(p)]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True, cwd=REPO_ROOT))
    return procs


def _results(procs: list[subprocess.Popen[str]], timeout_s: float) -> list[dict[str, object]]:
    out = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=timeout_s)
            lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
            assert p.returncode == 0 and lines, stdout[-2000:] + stderr[-3000:]
            out.append(json.loads(lines[-1]))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate(timeout=10)
    return out


@pytest.mark.timeout(240)
def test_one_agent_flies_one_px4_instance(tmp_path: Path) -> None:
    mpath = _mission(tmp_path, 1, "nsb")
    mission = load_mission(mpath)
    with px4_fleet(CACHE, tmp_path, SPAWNS[:1], FIRST):
        (r,) = _results(_agents(mpath, tmp_path, next_ports().port(200)), timeout_s=180)
    assert r["success"], r["reason"]
    log = tmp_path / "uav1.mcap"
    # (see test_px4.py: PX4 SIH's estimate wanders up to 1.5 m in the landing)
    assert_landed_at_goal(log, mission, autopilot_id=12, landing_drift_m=1.5)
    tx = raw_frames(log)["/mavlink/uav1/tx"]
    assert {c.target_system for c in of_type(tx, "COMMAND_LONG")} == {6}
    assert of_type(tx, "SET_POSITION_TARGET_LOCAL_NED")


@pytest.mark.timeout(300)
def test_three_agents_fly_three_px4_instances_exchanging_plans(tmp_path: Path) -> None:
    mpath = _mission(tmp_path, 3, "dmpc")
    mission = load_mission(mpath)
    with px4_fleet(CACHE, tmp_path, SPAWNS, FIRST):
        results = _results(_agents(mpath, tmp_path, next_ports().port(200)), timeout_s=240)
    for v, r in zip(mission.vehicles, results, strict=True):
        assert r["success"], (v.name, r["reason"])
        # each heard the others' states and plans (dmpc: its committed plans)
        received = r["messages"]["received"]  # type: ignore[index]
        assert received.get("state", 0) > 100 and received.get("prediction", 0) > 10, received
        log = tmp_path / f"{v.name}.mcap"
        assert_landed_at_goal(log, mission, autopilot_id=12, landing_drift_m=1.5,
                              only=v.name)
        frames = raw_frames(log)
        # its log holds its own vehicle's traffic only
        assert {k.split("/")[2] for k in frames if k.startswith("/mavlink/")} == {v.name}
        tx = frames[f"/mavlink/{v.name}/tx"]
        assert {c.target_system for c in of_type(tx, "COMMAND_LONG")} == {v.sysid}
