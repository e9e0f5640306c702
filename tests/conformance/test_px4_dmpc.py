"""The distributed MPC flies three real PX4 v1.16 SITL (SIH) instances while the machine
is loaded: two CPU burners spin on both cores for the whole flight.

Before the decisions ran off the tick, the same planner against six PX4 instances
aborted after five budget overruns in a row (the tick's p99 21.9 ms against a 20 ms
budget). Now a decision runs in a worker process and the tick only follows the last
committed plan, so a late decision costs the tick nothing. The three vehicles swap
places through the centre of a circle. Judged on PX4's own telemetry: each vehicle's
GLOBAL_POSITION_INT, decoded with plain pymavlink from the log's raw frames, keeps the
separation; every vehicle lands at its goal; the guard never fell back.
"""

from __future__ import annotations

import json
import math
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offboard.mission import load_mission
from tests.conformance.peers import ORIGIN, REPO_ROOT, px4_fleet
from tests.conformance.rawlog import assert_landed_at_goal, of_type, raw_frames
from tests.integration.truthlog import json_messages

CACHE = REPO_ROOT / ".pytest_cache" / "peers"
pytestmark = [pytest.mark.slow,
              pytest.mark.usefixtures("px4_peer")]

FIRST = 2  # PX4 instances 2, 3, 4: system ids 3, 4, 5, sending to 14542..14544
RADIUS_M = 5.0
SPAWNS = [(round(RADIUS_M * math.cos(a), 3), round(RADIUS_M * math.sin(a), 3), 0.0)
          for a in (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)]
D_SAFE_M = 2.0
BURNERS = 2
FLIGHT_TIMEOUT_S = 240.0


def _mission_text() -> str:
    vehicles = "".join(
        f'[[vehicles]]\nname = "uav{i + 1}"\nsysid = {FIRST + i + 1}\n'
        f'spawn_ned_m = [{s[0]}, {s[1]}, 0.0]\ngoal_ned_m = [{-s[0]}, {-s[1]}, -3.0]\n'
        f'autopilot = "px4"\nconnection = "udpin:127.0.0.1:{14540 + FIRST + i}"\n'
        for i, s in enumerate(SPAWNS))
    return f"""
[mission]
name = "px4_dmpc_swap"
origin = {{ lat_deg = {ORIGIN[0]}, lon_deg = {ORIGIN[1]}, alt_m = {ORIGIN[2]} }}
takeoff_alt_m = 3.0
time_limit_s = 90.0
log_path = "flight.mcap"

{vehicles}
# a GPS-grade goal: PX4 SIH's estimate wanders by up to a metre
[goal]
radius_m = 2.0
hold_s = 3.0

[planner]
kind = "dmpc"
rate_hz = 20

[safety]
v_max_m_s = 2.5
d_safe_obstacle_m = 3.0
d_safe_vehicle_m = {D_SAFE_M}
min_separation_m = {0.9 * D_SAFE_M}
"""


BURN = "import os\nos.setpriority(os.PRIO_PROCESS, 0, 19)\nwhile True:\n    pass\n"


def _burn() -> list[subprocess.Popen[bytes]]:
    """Processes that spin on every core until they are killed, at nice 19: every core is
    busy for the whole flight, so each time the service or an autopilot wakes it must
    take a core from a burner, as on a companion computer with other work, without the
    burners outranking anything (the three PX4 instances each simulate their vehicle in
    real time: starved, the autopilots themselves would lag, which is not what is
    tested). The niceness is absolute: 5 more than this test's own (which runs ahead, at
    -10) put them ahead of the other workers' tests, which they starved. At nice 0, on a
    machine with other work besides, the service's tick once waited 100-140 ms for a
    core, three times in a flight."""
    return [subprocess.Popen([sys.executable, "-c", BURN],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL) for _ in range(BURNERS)]


def _fly_loaded(mpath: Path, log: Path, stderr_path: Path) -> dict[str, Any]:
    """``offboard fly --json`` with the burners spinning from its start until the fleet
    is done (landed and disarmed, or aborted): its result event. (They stop then, not
    when it exits: the flight recorder runs on idle cycles only and, under the burners,
    writes the log once they stop.)"""
    with open(stderr_path, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "offboard", "fly", str(mpath), "--json",
                                 "--log", str(log)], stdout=subprocess.PIPE, stderr=err,
                                text=True, cwd=REPO_ROOT)
    lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    burners = _burn()
    result: dict[str, Any] = {}
    phases: list[str] = []
    deadline = time.monotonic() + FLIGHT_TIMEOUT_S
    try:
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                continue
            if line is None:
                break
            ev = json.loads(line)
            if ev.get("event") == "state" and ev.get("phase") not in phases[-1:]:
                phases.append(ev["phase"])
                if ev["phase"] in ("done", "aborted"):
                    _stop(burners)
            elif ev.get("event") == "result":
                result = ev
        proc.wait(timeout=max(deadline - time.monotonic(), 1.0))
    finally:
        _stop(burners)
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        reader.join(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    assert proc.returncode == 0, (phases, result, stderr_path.read_text())
    assert "mission" in phases and phases[-1] == "done", phases
    return result


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


def _positions(frames: dict[str, list[tuple[int, Any]]], names: list[str],
               origin: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Each vehicle's GLOBAL_POSITION_INT in the mission's world NED, linearly
    interpolated onto one grid of receive times (10 Hz): (T,), (T, V, 3)."""
    from offboard.common.geodesy import geodetic_to_ned

    tracks = []
    for name in names:
        rx = frames[f"/mavlink/{name}/rx"]
        t = np.array([ts for ts, m in rx if m.get_type() == "GLOBAL_POSITION_INT"], float)
        p = np.array([geodetic_to_ned(*origin, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
                      for m in of_type(rx, "GLOBAL_POSITION_INT")], float)
        tracks.append((t * 1e-9, p))
    lo = max(t[0] for t, _ in tracks)
    hi = min(t[-1] for t, _ in tracks)
    grid = np.arange(lo, hi, 0.1)
    pos = np.stack([np.stack([np.interp(grid, t, p[:, k]) for k in range(3)], axis=1)
                    for t, p in tracks], axis=1)
    return grid, pos


@pytest.mark.timeout(420)
def test_dmpc_flies_three_px4_instances_on_a_loaded_machine(tmp_path: Path) -> None:
    mpath = tmp_path / "mission.toml"
    mpath.write_text(_mission_text())
    mission = load_mission(mpath)
    log = tmp_path / "px4_dmpc.mcap"
    with px4_fleet(CACHE, tmp_path, SPAWNS, FIRST):
        result = _fly_loaded(mpath, log, tmp_path / "fly.stderr")
    assert result.get("success") and result.get("fallbacks") == 0, result
    # no tick fell back to the guard's brake, and the decisions ran in the worker
    ticks = [d for _topic, _t, d in json_messages(log, ["/planner/tick"])
             if d.get("planner") == "dmpc"]
    assert ticks and not any(t["fallback"] for t in ticks)
    assert {t["diagnostics"].get("runs") for t in ticks} == {"worker process"}
    assert max(t["diagnostics"]["decisions"] for t in ticks) >= 5
    # PX4's own telemetry: landed at its goal, each vehicle, and the separation kept
    assert_landed_at_goal(log, mission, autopilot_id=12, landing_drift_m=1.5)
    frames = raw_frames(log)
    names = [v.name for v in mission.vehicles]
    _t, pos = _positions(frames, names, mission.origin.lat_lon_alt)
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=3)
    iu = np.triu_indices(len(names), 1)
    least = float(d[:, iu[0], iu[1]].min())
    assert least >= 0.9 * D_SAFE_M, least
    # the three met in the middle: each passed within 0.7 radii of the centre
    inner = np.linalg.norm(pos[:, :, :2], axis=2).min(axis=0)
    assert np.all(inner < 0.7 * RADIUS_M), inner
