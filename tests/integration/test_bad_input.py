"""Every bad input to either command line: one line naming it, the documented exit code
(2 bad input, 1 a runtime failure), no traceback, and nothing left running or bound."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.integration.sitl import port_free
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"
BASE = next_ports().client_base  # this worker's block (tests/ports.py)


def _mission(tmp: Path, edit: Callable[[str], str] = lambda s: s, name: str = "m.toml") -> str:
    text = DEMO.read_text().replace("[mission]\n", f"[mission]\nclient_base_port = {BASE}\n", 1)
    text = text.replace('log_path = "logs/demo_triangle.mcap"', f'log_path = "{tmp}/f.mcap"')
    path = tmp / name
    path.write_text(edit(text))
    return str(path)


def _sub(old: str, new: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)
    return edit


def _not_utf8(tmp: Path) -> str:
    path = tmp / "latin1.toml"
    path.write_bytes('[mission]\nname = "caf\u00e9"\n'.encode("latin-1"))
    return str(path)


def _a_file(tmp: Path) -> str:
    (tmp / "plain").write_text("not a directory")
    return str(tmp / "plain")


@dataclass(frozen=True)
class Case:
    id: str
    argv: Callable[[Path], list[str]]  # after the program name
    words: tuple[str, ...]  # in the one line, besides "PROG: error:"
    code: int = 2
    prog: str = "offboard"
    busy: int | None = None  # a UDP port another process holds during the run


OFFBOARD = [
    Case("mission-missing", lambda t: ["fly", str(t / "none.toml")], ("none.toml", "no such file")),
    Case("mission-is-a-directory", lambda t: ["fly", str(t)], ("is a directory",)),
    Case("mission-not-utf8", lambda t: ["fly", _not_utf8(t)], ("latin1.toml", "not UTF-8")),
    Case("mission-not-toml", lambda t: ["fly", _mission(t, _sub("[goal]", "[goal"))],
         ("m.toml", "not valid TOML")),
    Case("mission-unknown-key", lambda t: ["fly", _mission(t, _sub("[safety]", "[safety]\nv_max = 3"))],
         ("safety.v_max", "unknown key")),
    Case("mission-wrong-type", lambda t: ["fly", _mission(t, _sub("hold_s = 1.0", 'hold_s = "one"'))],
         ("goal.hold_s", "expected a number")),
    Case("mission-unknown-planner", lambda t: ["fly", _mission(t, _sub('kind = "nsb"', 'kind = "nope"'))],
         ("planner.kind", "nope")),
    Case("spawn-identical", lambda t: ["fly", _mission(t, _sub("[0.0, 4.0, 0.0]", "[0.0, 0.0, 0.0]")),
                                       "--lockstep"], ("vehicles[1].spawn_ned_m",)),
    Case("log-is-a-directory", lambda t: ["fly", _mission(t), "--lockstep", "--log", str(t)],
         ("--log", "is a directory")),
    Case("log-under-a-file", lambda t: ["fly", _mission(t), "--lockstep", "--log",
                                        _a_file(t) + "/f.mcap"], ("--log", "not a directory")),
    Case("log-unwritable", lambda t: ["fly", _mission(t), "--lockstep", "--log", "/proc/no/f.mcap"],
         ("--log", "cannot be created")),
    Case("mission-log-path-unwritable",
         lambda t: ["fly", _mission(t, _sub(f'log_path = "{t}/f.mcap"', 'log_path = "/proc/f.mcap"')),
                    "--lockstep"], ("mission.log_path", "cannot be created")),
    Case("speed-zero", lambda t: ["fly", _mission(t), "--sitl", "--speed", "0"], ("--speed", "> 0")),
    Case("speed-nan", lambda t: ["fly", _mission(t), "--sitl", "--speed", "nan"], ("--speed", "finite")),
    Case("loss-above-one", lambda t: ["fly", _mission(t), "--lockstep", "--loss", "2"],
         ("--loss", "<= 1")),
    Case("latency-negative", lambda t: ["fly", _mission(t), "--sitl", "--latency-ms", "-1"],
         ("--latency-ms", ">= 0")),
    Case("loss-without-a-simulator", lambda t: ["fly", _mission(t), "--loss", "0.1"],
         ("--loss", "needs --sitl or --lockstep")),
    Case("seed-not-an-int", lambda t: ["fly", _mission(t), "--seed", "x"], ("--seed", "integer")),
    Case("seed-negative", lambda t: ["fly", _mission(t), "--lockstep", "--seed", "-1"],
         ("--seed", ">= 0")),
    Case("sitl-ports-past-65535",
         lambda t: ["fly", _mission(t, _sub(f"client_base_port = {BASE}", "client_base_port = 65000")),
                    "--sitl"], ("client_base_port", "too high")),
    Case("sitl-port-in-use", lambda t: ["fly", _mission(t), "--sitl", "--no-live"],
         (f"127.0.0.1:{BASE}", "uav1's link", "in use"), code=1, busy=BASE),
    Case("unknown-command", lambda t: ["hover"], ("invalid choice",)),
    # the demo's sphere is at [20, 1, -4], radius 1.5, and uav1's slot 3 m ahead of the
    # centre: a goal that puts uav1 there is never reached
    Case("goal-inside-a-sphere",
         lambda t: ["fly", _mission(t, _sub("point_ned_m = [40.0, 0.0, -4.0]",
                                            "point_ned_m = [17.0, 1.0, -4.0]")), "--lockstep"],
         ("goal.point_ned_m", "uav1", "inside obstacle 1", "unreachable")),
    Case("goal-inside-the-filter-margin",
         lambda t: ["fly", _mission(t, _sub("point_ned_m = [40.0, 0.0, -4.0]",
                                            "point_ned_m = [17.0, 2.8, -4.0]")), "--lockstep"],
         ("goal.point_ned_m", "obstacle_margin_m", "unreachable")),
    Case("goal-under-the-ground",
         lambda t: ["fly", _mission(t, _sub("point_ned_m = [40.0, 0.0, -4.0]",
                                            "point_ned_m = [40.0, 0.0, 1.0]"))],
         ("goal.point_ned_m", "under the ground", "unreachable")),
    Case("goal-inside-a-no-fly-zone",
         lambda t: ["fly", _mission(t, lambda x: x + "\n[[world.no_fly_zones]]\n"
                                    "center_ne_m = [40.0, 0.0]\nradius_m = 5.0\n")],
         ("goal.point_ned_m", "inside no-fly zone 1", "unreachable")),
]

SITL = [
    Case("sim-mission-missing", lambda t: ["--mission", str(t / "none.toml")], ("no such file",)),
    Case("sim-mission-is-a-directory", lambda t: ["--mission", str(t)], ("is a directory",)),
    Case("sim-mission-not-utf8", lambda t: ["--mission", _not_utf8(t)], ("not UTF-8",)),
    Case("sim-mission-unknown-service-key",
         lambda t: ["--mission", _mission(t, _sub("[goal]", "[goal]\ncolour = 1"))],
         ("goal.colour", "unknown key")),
    Case("sim-mission-wrong-type-in-safety",
         lambda t: ["--mission", _mission(t, _sub("v_max_m_s = 4.0", 'v_max_m_s = "fast"'))],
         ("safety.v_max_m_s", "expected a number")),
    Case("sim-spawn-identical",
         lambda t: ["--mission", _mission(t, _sub("[0.0, 4.0, 0.0]", "[0.0, 0.0, 0.0]"))],
         ("vehicles[1].spawn_ned_m",)),
    Case("sim-mission-failsafe-not-simulated",
         lambda t: ["--mission", _mission(t, lambda x: x + "\n[sim.params]\nCOM_OBL_RC_ACT = 3\n")],
         ("sim.params.COM_OBL_RC_ACT", "not simulated")),
    Case("sim-truth-log-under-a-file", lambda t: ["--truth-log", _a_file(t) + "/t.mcap"],
         ("--truth-log", "not a directory")),
    Case("sim-truth-log-is-a-directory", lambda t: ["--truth-log", str(t)],
         ("--truth-log", "is a directory")),
    Case("sim-truth-log-unwritable", lambda t: ["--truth-log", "/proc/no/t.mcap"],
         ("--truth-log", "cannot be created")),
    Case("sim-base-port-70000", lambda t: ["--base-port", "70000"], ("--base-port", "1..65535")),
    Case("sim-ports-run-past-65535", lambda t: ["--vehicles", "10", "--base-port", "65530"],
         ("--base-port", "runs past 65535")),
    Case("sim-vehicles-256", lambda t: ["--vehicles", "256"], ("--vehicles", "1..255")),
    Case("sim-vehicles-5000", lambda t: ["--vehicles", "5000"], ("--vehicles", "1..255")),
    Case("sim-vehicles-0", lambda t: ["--vehicles", "0"], ("--vehicles", "1..255")),
    Case("sim-duration-negative", lambda t: ["--duration", "-5"], ("--duration", "> 0")),
    Case("sim-duration-nan", lambda t: ["--duration", "nan"], ("--duration", "finite")),
    Case("sim-speed-zero", lambda t: ["--speed", "0"], ("--speed", "> 0")),
    Case("sim-seed-negative", lambda t: ["--seed", "-1"], ("--seed", ">= 0")),
    Case("sim-exit-with-parent-not-a-pipe", lambda t: ["--exit-with-parent"],
         ("--exit-with-parent", "must be a pipe")),
    Case("sim-loss-above-one", lambda t: ["--loss", "1.5"], ("--loss", "<= 1")),
    Case("sim-gcs-bind-in-vehicle-range", lambda t: ["--vehicles", "20", "--gcs-bind-port", "14590"],
         ("--gcs-bind-port", "vehicle 11's port")),
    Case("sim-vehicle-ports-overlap-clients",
         lambda t: ["--vehicles", "5", "--base-port", "14542"], ("--base-port", "overlap")),
    Case("sim-host-not-an-address", lambda t: ["--host", "nowhere"], ("--host", "IPv4")),
    Case("sim-airframe-unknown", lambda t: ["--airframe", "no_such_frame"], ("no_such_frame",)),
    Case("sim-port-in-use", lambda t: ["--base-port", str(BASE + 40), "--gcs-port", "0"],
         (f"127.0.0.1:{BASE + 40}", "cannot bind"), code=1, busy=BASE + 40),
]

CASES = OFFBOARD + [Case(c.id, c.argv, c.words, c.code, "sitl-sim", c.busy) for c in SITL]
MODULE = {"offboard": "offboard", "sitl-sim": "sitl_sim"}


def _processes_naming(text: str) -> list[str]:
    """Command lines of running processes that mention ``text``."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = (Path("/proc") / pid / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if text in cmd:
            found.append(cmd)
    return found


@pytest.mark.slow
@pytest.mark.timeout(60)
@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_line_and_the_exit_code(case: Case, tmp_path: Path) -> None:
    argv = case.argv(tmp_path)
    holder = None
    if case.busy is not None:
        holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        holder.bind(("127.0.0.1", case.busy))
    try:
        r = subprocess.run([sys.executable, "-m", MODULE[case.prog], *argv], cwd=tmp_path,
                           stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=45)
    finally:
        if holder is not None:
            holder.close()
    out = r.stdout + r.stderr
    assert r.returncode == case.code, out
    assert "Traceback" not in out, out
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, out
    assert lines[0].startswith(f"{case.prog}: error: "), lines[0]
    for w in case.words:
        assert w in lines[0], (w, lines[0])
    assert "ready" not in r.stdout and "SUCCESS" not in r.stdout
    # nothing left running or bound, no log begun
    assert _processes_naming(str(tmp_path)) == []
    # the ports of this test's block; not the simulator's defaults (14580, 18570), which the
    # real autopilots' tests may hold beside this one (an exited process holds no port,
    # and a child left running is found above)
    for port in (BASE, BASE + 1, BASE + 2, BASE + 40, BASE + 41, BASE + 42, BASE + 4030):
        assert port_free(port), port
    assert not list(tmp_path.rglob("*.mcap"))
