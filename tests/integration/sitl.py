"""Start ``sitl-sim`` as a subprocess for a test, and talk to it with plain pymavlink."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass
class SitlProcess:
    proc: subprocess.Popen[str]
    base_port: int
    client_base_port: int
    gcs_port: int
    log_path: Path
    conns: list[Any] = field(default_factory=list)

    def log(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def listen(self, port: int) -> Any:
        """A pymavlink connection listening on ``port``, closed when the simulator stops."""
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                          source_component=190, dialect="ardupilotmega")
        self.conns.append(conn)
        return conn

    def connect(self, vehicle: int, timeout_s: float = 10.0) -> Any:
        """A pymavlink connection on vehicle ``vehicle``'s client port, after its first heartbeat."""
        conn = self.listen(self.client_base_port + vehicle)
        hb = conn.wait_heartbeat(timeout=timeout_s)
        assert hb is not None, f"no heartbeat from vehicle {vehicle}\n{self.log()[-2000:]}"
        return conn


@contextmanager
def sitl(*args: str, base_port: int, speed: float = 1.0, vehicles: int | None = 1,
         tmp_path: Path, ready_timeout_s: float = 30.0) -> Iterator[SitlProcess]:
    """Run ``python -m sitl_sim`` with its ports moved to ``base_port`` (+ offsets)."""
    client_base = base_port - 40
    gcs_port = base_port - 30
    cmd = [sys.executable, "-m", "sitl_sim", "--speed", str(speed),
           "--base-port", str(base_port), "--client-base-port", str(client_base),
           "--gcs-port", str(gcs_port), "--gcs-bind-port", str(base_port + 200), *args]
    if vehicles is not None:
        cmd += ["--vehicles", str(vehicles)]
    log_path = tmp_path / f"sitl_{base_port}.log"
    log = open(log_path, "w")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, cwd=REPO_ROOT)
    try:
        deadline = time.monotonic() + ready_timeout_s
        assert proc.stdout is not None
        line = proc.stdout.readline()
        while "sitl-sim ready" not in line:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"sitl-sim did not start: {line!r}\n{log_path.read_text()}")
            line = proc.stdout.readline()
        handle = SitlProcess(proc, base_port, client_base, gcs_port, log_path)
        try:
            yield handle
        finally:
            for conn in handle.conns:
                conn.close()
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        if proc.stdout is not None:
            proc.stdout.close()
        log.close()


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a UDP port can be bound now (nothing holds it)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def command_long(conn: Any, target: int, command: int, *params: float, timeout_s: float = 10.0,
                 retries: int = 3) -> Any:
    """Send COMMAND_LONG until its COMMAND_ACK arrives (``retries`` tries in ``timeout_s``
    of wall time, room for a loaded machine); returns the ACK."""
    p = list(params) + [0.0] * (7 - len(params))
    for _ in range(retries):
        conn.mav.command_long_send(target, 1, command, 0, *p)
        deadline = time.monotonic() + timeout_s / retries
        while time.monotonic() < deadline:
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if ack is not None and ack.command == command and ack.get_srcSystem() == target:
                return ack
    raise AssertionError(f"no COMMAND_ACK for command {command} from system {target}")


def wait_for(conn: Any, msg_type: str, predicate: Any = lambda m: True,
             timeout_s: float = 10.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=msg_type, blocking=True, timeout=0.1)
        if m is not None and predicate(m):
            return m
    raise AssertionError(f"timed out waiting for {msg_type}")
