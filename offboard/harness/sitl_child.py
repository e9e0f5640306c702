"""The bundled simulator as a child process, for ``offboard fly --sitl``.

The simulator runs as a separate program (``python -m sitl_sim``), as a real vehicle
would, so this module imports nothing of ``sitl_sim``: it chooses the simulator's ports,
starts it on the flight's mission, waits for its ready line, and stops it after the
flight. The child does not outlive the service: it is in its own session (a terminal's
Ctrl-C reaches only the service, which lands the fleet first), and it watches a pipe on
its standard input that only the service holds (``--exit-with-parent``): once the
service has ended, however it ended, the simulator lets the vehicles land by their
failsafes, then exits.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from offboard.mission import Mission

__all__ = ["sitl_ports", "sitl_problem", "start_sitl", "stop_sitl"]


def sitl_ports(mission: Mission) -> tuple[int, int, int]:
    """(vehicle bind base, GCS port, GCS bind port) for the bundled simulator.

    Up to 10 vehicles this is PX4 SITL's layout about ``client_base_port`` (14580+i,
    14550, 18570). Larger fleets would overlap it, so the simulator's ports move past
    the links' range.
    """
    c, n = mission.client_base_port, len(mission.vehicles)
    if n <= 10:
        return c + 40, c + 10, c + 4030
    return c + n + 100, c + n + 50, c + 2 * n + 200


def sitl_problem(mission: Mission) -> str | None:
    """Why ``--sitl`` cannot fly this mission (its connections must be the defaults)."""
    c = mission.client_base_port
    for v in mission.vehicles:
        want = f"udpin:127.0.0.1:{c + v.index}"
        if v.connection != want:
            return (f"{mission.source}: vehicles[{v.index}].connection: with --sitl it must be "
                    f"{want!r} (the simulator sends vehicle i to client_base_port + i)")
    if max(sitl_ports(mission)) + len(mission.vehicles) > 65535:
        return f"{mission.source}: mission.client_base_port: too high for {len(mission.vehicles)} vehicles"
    return None


def start_sitl(mission: Mission, truth_log: Path, speed: float, seed: int,
               loss: float | None = None,
               latency_ms: float | None = None) -> subprocess.Popen[str]:
    """The simulator on ``mission``, started and ready (its ports :func:`sitl_ports`'s),
    writing its truth log to ``truth_log``; ``loss`` and ``latency_ms`` on every link.

    Raises :class:`RuntimeError` if it exits or says nothing ready within 60 s.
    """
    base = mission.client_base_port
    bind, gcs, gcs_bind = sitl_ports(mission)
    cmd = [sys.executable, "-m", "sitl_sim", "--mission", mission.source,
           "--speed", str(speed), "--seed", str(seed),
           "--client-base-port", str(base), "--base-port", str(bind),
           "--gcs-port", str(gcs), "--gcs-bind-port", str(gcs_bind),
           "--truth-log", str(truth_log), "--exit-with-parent"]
    if loss is not None:
        cmd += ["--loss", str(loss)]
    if latency_ms is not None:
        cmd += ["--latency-ms", str(latency_ms)]
    # its own session: a Ctrl-C in the terminal reaches only this service, which then
    # lands the fleet before it stops the simulator. Its standard input is a pipe this
    # process holds open and never writes: when this process ends, however it ends, the
    # pipe closes and the simulator lets the vehicles land by their failsafes, then exits.
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=None,
                            text=True, start_new_session=True)
    assert proc.stdout is not None
    deadline = time.monotonic() + 60.0
    line = proc.stdout.readline()
    while "sitl-sim ready" not in line:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            proc.wait(timeout=10)
            for pipe in (proc.stdin, proc.stdout):
                if pipe is not None:
                    pipe.close()
            raise RuntimeError(f"the simulator did not start ({line.strip() or 'no output'})")
        line = proc.stdout.readline()
    return proc


def stop_sitl(proc: subprocess.Popen[str]) -> None:
    """Stop a simulator child: SIGTERM (it closes its truth log), then kill after 15 s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    for pipe in (proc.stdin, proc.stdout):
        if pipe is not None:
            pipe.close()
