"""One ``offboard agent`` process per vehicle on this machine: ``fly --agents`` over UDP.

Each agent is a program of its own (``python -m offboard agent``), as on a companion
computer: its own MAVLink link to its vehicle (the mission's connection), its own Zenoh
session (a peer on 127.0.0.1, port ``agent_base_port + i``, connected to every other
agent's: no scouting), its own log. This module starts them, waits for them, and reads
each one's result (its last line of JSON). An agent that does not finish within the
mission's time is stopped (SIGTERM: its safe stop), then killed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.mission import Mission

__all__ = ["AgentProcess", "start_agents", "wait_agents", "agent_ports"]

DEFAULT_AGENT_BASE_PORT = 17447  # Zenoh's own port is 7447


def agent_ports(mission: Mission, base: int) -> list[int]:
    return [base + v.index for v in mission.vehicles]


@dataclass
class AgentProcess:
    name: str
    proc: subprocess.Popen[str]
    log_path: Path
    result: dict[str, Any] | None = None
    stderr: str = ""
    returncode: int | None = None
    lines: list[str] = field(default_factory=list)


def start_agents(mission: Mission, log_dir: Path, speed: float, base_port: int,
                 delay_budget_ms: float | None = None,
                 extra_env: dict[str, str] | None = None) -> list[AgentProcess]:
    """Start every vehicle's agent; logs ``log_dir/<vehicle>.mcap``."""
    ports = agent_ports(mission, base_port)
    out = []
    env = dict(os.environ, **(extra_env or {}))
    for v in mission.vehicles:
        log = log_dir / f"{v.name}.mcap"
        cmd = [sys.executable, "-m", "offboard", "agent", mission.source, "--vehicle", v.name,
               "--log", str(log), "--speed", str(speed), "--json",
               "--listen", str(ports[v.index])]
        for p in ports:
            if p != ports[v.index]:
                cmd += ["--peer", str(p)]
        if delay_budget_ms is not None:
            cmd += ["--delay-budget-ms", str(delay_budget_ms)]
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env,
                                start_new_session=True)
        out.append(AgentProcess(v.name, proc, log))
    return out


def stop_agent(a: AgentProcess, sig: int = signal.SIGTERM, grace_s: float = 30.0) -> None:
    if a.proc.poll() is None:
        a.proc.send_signal(sig)
        try:
            a.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            a.proc.kill()
            a.proc.wait(timeout=10)


def wait_agents(agents: list[AgentProcess], timeout_s: float) -> None:
    """Wait for every agent (SIGTERM past ``timeout_s`` of wall time, then kill); read
    each one's output and result."""
    deadline = time.monotonic() + timeout_s
    for a in agents:
        try:
            out, err = a.proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            stop_agent(a)
            out, err = a.proc.communicate(timeout=30)
        a.returncode = a.proc.returncode
        a.stderr = err or ""
        a.lines = (out or "").splitlines()
        for line in reversed(a.lines):
            if line.startswith("{"):
                try:
                    a.result = json.loads(line)
                except json.JSONDecodeError:
                    continue
                break
