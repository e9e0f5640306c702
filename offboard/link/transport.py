"""Datagram transports under a :class:`~offboard.link.mavlink_link.MavlinkLink`.

The link owns the MAVLink codec and hands whole datagrams to a :class:`Transport`.
:class:`UdpTransport` is a UDP socket; the lockstep harness passes in-memory transports
that carry the same bytes to the simulator without the network (as httpx's
MockTransport does for HTTP), so the codec, link, fleet and planner code are the same.
"""

from __future__ import annotations

import socket
from typing import Protocol

__all__ = ["Address", "Transport", "UdpTransport"]

Address = tuple[str, int]


class Transport(Protocol):
    """One local datagram endpoint. Nothing happens before :meth:`open`."""

    def open(self) -> None:
        """Bind; raises OSError naming the address if it cannot."""
        ...

    def close(self) -> None: ...

    def fileno(self) -> int | None:
        """A descriptor to wait on, or None (then the caller polls)."""
        ...

    def recv(self) -> tuple[bytes, Address] | None:
        """The next datagram and its sender, without blocking; None when there is none."""
        ...

    def send(self, data: bytes, addr: Address) -> bool:
        """Send one datagram; False if the network refused it (UDP semantics: no retry)."""
        ...


class UdpTransport:
    """A non-blocking UDP socket bound to ``bind`` (port 0: any free port)."""

    def __init__(self, bind: Address, recv_buffer_bytes: int = 1 << 20) -> None:
        self.bind = bind
        self._recv_buffer = recv_buffer_bytes
        self._sock: socket.socket | None = None

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._recv_buffer)
            sock.bind(self.bind)
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, f"cannot bind UDP {self.bind[0]}:{self.bind[1]}: "
                                     f"{exc.strerror}") from exc
        sock.setblocking(False)
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def fileno(self) -> int | None:
        return self._sock.fileno() if self._sock is not None else None

    def recv(self) -> tuple[bytes, Address] | None:
        if self._sock is None:
            return None
        try:
            data, addr = self._sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. an ICMP port-unreachable surfaced as ECONNREFUSED
            return None
        return data, addr

    def send(self, data: bytes, addr: Address) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto(data, addr)
        except OSError:
            return False
        return True
