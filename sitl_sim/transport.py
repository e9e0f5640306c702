"""Datagram ports under the simulator's MAVLink endpoint: UDP sockets, or injected ones.

The endpoint asks a port factory for one bound port per vehicle (and one for the GCS).
:func:`udp_port` is the real one; the lockstep harness passes in-memory ports that carry
the same bytes to the planner service in the same process.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from typing import Protocol

__all__ = ["Address", "DatagramPort", "PortFactory", "UdpPort", "udp_port"]

Address = tuple[str, int]


class DatagramPort(Protocol):
    def fileno(self) -> int | None:
        """A descriptor to wait on, or None (then the endpoint polls without waiting)."""
        ...

    def recv(self) -> tuple[bytes, Address] | None:
        """The next datagram and its sender, without blocking; None when there is none."""
        ...

    def send(self, data: bytes, addr: Address) -> bool: ...

    def close(self) -> None: ...


PortFactory = Callable[[str, int], DatagramPort]  # (host, port) -> a bound port


class UdpPort:
    """A bound, non-blocking UDP socket with a 1 MiB receive buffer."""

    def __init__(self, host: str, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, f"cannot bind UDP {host}:{port}: {exc.strerror}") from exc
        sock.setblocking(False)
        self._sock = sock

    def fileno(self) -> int | None:
        return self._sock.fileno()

    def recv(self) -> tuple[bytes, Address] | None:
        try:
            data, addr = self._sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. ICMP port unreachable surfaced as ECONNREFUSED
            return None
        return data, addr

    def send(self, data: bytes, addr: Address) -> bool:
        try:
            self._sock.sendto(data, addr)
        except OSError:  # nobody listening (ECONNREFUSED) or buffer full: UDP semantics
            return False
        return True

    def close(self) -> None:
        self._sock.close()


def udp_port(host: str, port: int) -> DatagramPort:
    return UdpPort(host, port)
