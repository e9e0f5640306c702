"""Ground-truth MCAP log of the simulator: true vehicle and obstacle states, collisions.

Topics (JSON messages, ``log_time`` = vehicle time in ns since sim start):

* ``/truth/vehicles`` at 50 Hz: ``t_s``, and per vehicle ``pos_ned_m``, ``vel_ned_m_s``,
  ``euler_rad``, ``rotor_speed_rad_s``, ``armed``, ``on_ground``, ``mode``;
* ``/truth/obstacles`` at 50 Hz when any obstacle moves, and once at start:
  ``id``, ``kind``, ``center_ned_m``, ``radius_m``, ``height_m``;
* ``/truth/collisions``: one message per contact onset (``kind``, ``vehicle``, ``other``).

Metadata ``sitl_sim`` holds the vehicle names and homes; the mission file, when
there is one, is attached as ``mission.toml``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from sitl_sim.core import Simulation

__all__ = ["TruthRecorder"]

_SCHEMA_VEHICLES = {
    "type": "object",
    "properties": {"t_s": {"type": "number"}, "vehicles": {"type": "array"}},
}
_SCHEMA_GENERIC = {"type": "object"}


_VEHICLE_ROW = ('{"name":%s,"pos_ned_m":[%r,%r,%r],"vel_ned_m_s":[%r,%r,%r],'
                '"euler_rad":[%r,%r,%r],"rotor_speed_rad_s":[%r,%r,%r,%r],'
                '"armed":%s,"on_ground":%s,"mode":"%s"}')


class TruthRecorder:
    """Writes a :class:`Simulation`'s ground truth. Call :meth:`sample` often; it decimates."""

    def __init__(self, path: str | Path, sim: Simulation, rate_hz: float = 50.0,
                 mission_text: str | None = None) -> None:
        self.path = Path(path)
        self.sim = sim
        self.period_s = 1.0 / rate_hz
        self._next_t = 0.0
        self._last_t = -1.0
        self._n_collisions = 0
        self._mission_text = mission_text
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._moving = any(o.moving for o in sim.scenario.obstacles)
        self._ch: dict[str, int] = {}
        self._names_json = [json.dumps(v.name) for v in sim.scenario.vehicles]

    def open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        w = Writer(self._file, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start(profile="", library="sitl-sim")
        for topic, schema in (("/truth/vehicles", _SCHEMA_VEHICLES),
                              ("/truth/obstacles", _SCHEMA_GENERIC),
                              ("/truth/collisions", _SCHEMA_GENERIC)):
            sid = w.register_schema(name=topic.strip("/").replace("/", "."), encoding="jsonschema",
                                    data=json.dumps(schema).encode())
            self._ch[topic] = w.register_channel(topic=topic, message_encoding="json",
                                                 schema_id=sid)
        sim = self.sim
        w.add_metadata("sitl_sim", {
            "vehicles": json.dumps([v.name for v in sim.scenario.vehicles]),
            "home_ned_m": json.dumps(sim.home_ned_m.tolist()),
            "physics_rate_hz": str(sim.scenario.physics_rate_hz),
            "airframe": sim.scenario.airframe.name,
            "vehicle_radius_m": str(sim.scenario.vehicle_radius_m),
        })
        if self._mission_text is not None:
            w.add_attachment(0, 0, "mission.toml", "application/toml",
                             self._mission_text.encode())
        self._writer = w
        self._write_obstacles()

    def _emit(self, topic: str, payload: dict[str, Any]) -> None:
        assert self._writer is not None
        t_ns = int(round(self.sim.t_s * 1e9))
        self._writer.add_message(self._ch[topic], log_time=t_ns, publish_time=t_ns,
                                 data=json.dumps(payload, separators=(",", ":")).encode())

    def _write_obstacles(self) -> None:
        sim = self.sim
        if not sim.scenario.obstacles:
            return
        centres = sim.obstacle_positions()
        self._emit("/truth/obstacles", {"t_s": sim.t_s, "obstacles": [
            {"id": o.obstacle_id, "kind": o.kind, "center_ned_m": centres[j].tolist(),
             "radius_m": o.radius_m,
             "height_m": None if math.isinf(o.height_m) else o.height_m}
            for j, o in enumerate(sim.scenario.obstacles)]})

    def sample(self, force: bool = False) -> None:
        """Write what is due at the current vehicle time (``force``: the state now, due or
        not, unless it was just written)."""
        if self._writer is None:
            return
        sim = self.sim
        events = sim.collisions
        while self._n_collisions < len(events):
            ev = events[self._n_collisions]
            self._n_collisions += 1
            self._emit("/truth/collisions", {"t_s": ev.t_s, "kind": ev.kind,
                                             "vehicle": ev.vehicle, "other": ev.other,
                                             "distance_m": ev.distance_m})
        if force and sim.t_s > self._last_t:
            self._next_t = sim.t_s
        if sim.t_s + 1e-9 < self._next_t:
            return
        self._last_t = sim.t_s
        self._next_t += self.period_s
        if self._next_t < sim.t_s:
            self._next_t = sim.t_s + self.period_s
        self._write_vehicles()
        if self._moving:
            self._write_obstacles()

    def _write_vehicles(self) -> None:
        sim = self.sim
        x, w = sim.x, sim.w
        if not (np.isfinite(x).all() and np.isfinite(w).all()):  # JSON's NaN and Infinity
            self._emit("/truth/vehicles", {"t_s": sim.t_s, "vehicles": [
                {"name": sim.scenario.vehicles[i].name,
                 "pos_ned_m": x[i, 0:3].tolist(), "vel_ned_m_s": x[i, 3:6].tolist(),
                 "euler_rad": x[i, 6:9].tolist(), "rotor_speed_rad_s": w[i].tolist(),
                 "armed": bool(sim.autopilots[i].armed), "on_ground": bool(sim.on_ground[i]),
                 "mode": sim.autopilots[i].mode.name}
                for i in range(sim.n)]})
            return
        # the same JSON as json.dumps(separators=(",", ":")) writes (floats by repr),
        # formatted directly: this runs at 50 Hz for every vehicle
        rows = np.concatenate([x[:, 0:9], w], axis=1).tolist()
        grounded = sim.on_ground.tolist()
        parts = [_VEHICLE_ROW % (self._names_json[i], *rows[i],
                                 "true" if ap.armed else "false",
                                 "true" if grounded[i] else "false", ap.mode.name)
                 for i, ap in enumerate(sim.autopilots)]
        data = '{"t_s":%r,"vehicles":[%s]}' % (sim.t_s, ",".join(parts))
        assert self._writer is not None
        t_ns = int(round(sim.t_s * 1e9))
        self._writer.add_message(self._ch["/truth/vehicles"], log_time=t_ns, publish_time=t_ns,
                                 data=data.encode())

    def close(self) -> None:
        if self._writer is not None:
            self.sample(force=True)  # the last state is in the log, whatever the rate
            self._writer.finish()
            self._writer = None
        if self._file is not None:
            self._file.close()
            self._file = None
