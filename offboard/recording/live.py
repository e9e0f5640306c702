"""The flight's Foxglove views served live over Foxglove's WebSocket protocol.

:class:`FoxgloveLive` runs the Foxglove SDK's WebSocket server on 127.0.0.1 (by
default) and logs to it what the recorder writes to ``/scene``, ``/tf`` and
``/location/<vehicle>``, the same encoded bytes, with the SDK's schemas. Foxglove (the
app, "Open connection", ``ws://127.0.0.1:8765``) then shows the flight while it flies;
``offboard replay LOG --live`` serves a recorded one through the same class.
"""

from __future__ import annotations

import threading
from typing import Any

import foxglove

from offboard.recording.foxglove_views import schema_of

__all__ = ["FoxgloveLive", "DEFAULT_PORT"]

DEFAULT_PORT = 8765  # Foxglove's


class FoxgloveLive:
    """A Foxglove WebSocket server with one channel per topic, created on first use."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 name: str = "offboard") -> None:
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port,
                                            context=self.context)
        self.port = int(self.server.port)
        self._channels: dict[str, foxglove.Channel] = {}
        self._lock = threading.Lock()

    def channel(self, topic: str, schema: tuple[str, str, bytes] | None,
                encoding: str) -> foxglove.Channel:
        """The channel of ``topic``: ``schema`` (name, encoding, data) for a new one."""
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None:
                fs = None if schema is None else foxglove.Schema(
                    name=schema[0], encoding=schema[1], data=schema[2])
                ch = foxglove.Channel(topic, schema=fs, message_encoding=encoding,
                                      context=self.context)
                self._channels[topic] = ch
            return ch

    def log(self, topic: str, cls: Any, data: bytes, t_ns: int) -> None:
        """One message of an SDK message class ``cls``, already encoded."""
        self.channel(topic, schema_of(cls), "protobuf").log(data, log_time=int(t_ns))

    def log_raw(self, topic: str, schema: tuple[str, str, bytes] | None, encoding: str,
                data: bytes, t_ns: int) -> None:
        """One recorded message, with its recorded schema and encoding (replay)."""
        self.channel(topic, schema, encoding).log(data, log_time=int(t_ns))

    def close(self) -> None:
        self.server.stop()
