"""Flight recorder: every MAVLink frame in or out, plus the planner's channels, in one MCAP.

This module implements the log contract of ``DESIGN.md`` (public: users write tools
against it). Topics, all ``log_time`` = ``publish_time`` = wall time in ns
(``time.time_ns()``, given by the caller):

* ``/mavlink/<vehicle>/rx`` and ``/mavlink/<vehicle>/tx``: message encoding
  ``mavlink``, schema id 0 (no schema); the data is one frame's exact wire bytes.
  Channel metadata: ``sysid``, ``compid``, ``direction`` (``rx``/``tx``), ``remote``,
  ``signing`` (``on``: MAVLink 2 signing was required on this link, the frames carry
  their signatures; ``off``). The key is never recorded.
* ``/mavlink/<vehicle>/decoded``: JSON view of the same frames, decoded here with
  pymavlink: ``direction``, ``type``, ``msgid``, ``sysid``, ``compid``, ``seq``,
  ``fields``. Non-finite floats become ``null`` (JSON has no NaN); char arrays are
  strings; a frame pymavlink rejects gets ``type`` ``BAD_DATA`` and ``fields.reason``.
* ``/planner/setpoints``, ``/planner/phase``, ``/planner/tick``: JSON with schemas;
  any other planner topic through :meth:`FlightRecorder.json` (permissive schema).
* ``/agents/<sender>/<topic>`` (an agent's log, ``offboard agent``): every message of
  the agents' network it sent (``tx``) or took in (``rx``, malformed ones too), its
  exact bytes, message encoding ``offboard-agent``, schema id 0 (the wire format of
  ``offboard.agents.messages``, versioned in its header); channel metadata
  ``direction``, ``sender``. ``/agents/liveliness`` (JSON): each change of a
  neighbour's liveliness token, ``vehicle`` and ``alive``.
* ``/scene`` (``foxglove.SceneUpdate``), ``/tf`` (``foxglove.FrameTransforms``,
  ``world`` -> ``ned``) and ``/location/<vehicle>`` (``foxglove.LocationFix``):
  protobuf, with the Foxglove SDK's own schemas (``foxglove_views.py``), so Foxglove
  shows the flight in 3D and on its map. ``/tf`` is written with the first message and
  then at least once per second of log time. With ``live_port`` the same messages are
  served live over Foxglove's WebSocket protocol (``live.py``).

Metadata record ``offboard``: ``software_version``, ``mission_name``, ``started_utc``,
``log_contract``. Attachment ``mission.toml`` (``application/toml``): the mission file.

Crash safety: chunks are closed and the file flushed at least every
``flush_interval_s`` of the injected clock (checked on every write and by a background
thread while the recorder is quiet), so a crash of the process loses at most that much.
The data is in the OS page cache, not fsynced: a power loss may lose more. With
``flush_on_log_time`` the interval is of log time instead, checked on every write and
with no background thread: a lockstep log's chunks then end at the same messages in
every run, where a machine's clock would cut them elsewhere each time.

``started_ns`` (the caller's wall clock, ns since the Unix epoch) is ``started_utc`` and
the mission attachment's time; without it, the machine's clock when the file is opened.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Callable, Mapping, Sequence

import numpy as np
from foxglove import messages as fm
from mcap.writer import CompressionType, Writer
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import ardupilotmega as _mavlink

from offboard.recording.foxglove_views import (
    DRAWN_INFINITE_HEIGHT_M,
    NED_IN_WORLD_XYZW,
    Track,
    frame_transforms,
    location_fix,
    scene_update,
    schema_of,
)
from offboard.recording.live import FoxgloveLive

__all__ = [
    "FlightRecorder",
    "LOG_CONTRACT_VERSION",
    "TOPIC_PHASE",
    "TOPIC_SCENE",
    "TOPIC_SETPOINTS",
    "TOPIC_TF",
    "TOPIC_LOCATION",
    "NED_IN_WORLD_XYZW",
    "DRAWN_INFINITE_HEIGHT_M",
    "TOPIC_TICK",
    "TOPIC_INPUTS",
    "TOPIC_TRACKS",
    "TOPIC_CLOCK",
    "TOPIC_AGENTS",
    "AGENT_ENCODING",
    "mavlink_topic",
    "force_chunk_boundary",
]

LOG_CONTRACT_VERSION = "1"

#: the agents' network messages (:meth:`FlightRecorder.agent_message`)
TOPIC_AGENTS = "/agents"
AGENT_ENCODING = "offboard-agent"

TOPIC_SETPOINTS = "/planner/setpoints"
TOPIC_PHASE = "/planner/phase"
TOPIC_TICK = "/planner/tick"
TOPIC_INPUTS = "/planner/inputs"
TOPIC_TRACKS = "/tracks"
TOPIC_CLOCK = "/planner/clock"
TOPIC_SCENE = "/scene"
TOPIC_TF = "/tf"
TOPIC_LOCATION = "/location"  # /location/<vehicle>

DIRECTIONS = ("rx", "tx")

TF_PERIOD_NS = 1_000_000_000


def mavlink_topic(vehicle: str, kind: str) -> str:
    """``/mavlink/<vehicle>/<kind>`` with kind ``rx``, ``tx`` or ``decoded``."""
    return f"/mavlink/{vehicle}/{kind}"


def force_chunk_boundary(writer: Writer, stream: IO[bytes]) -> None:
    """Close the writer's open chunk (if it holds a message) and flush ``stream``.

    mcap's Writer closes a chunk only when it outgrows ``chunk_size``. mcap >= 1.6 has
    the public ``Writer.flush()`` for this. Older releases (pyproject allows >= 1.1)
    only have the private, name-mangled ``Writer.__finalize_chunk``; we fall back to it
    here and nowhere else. ``tests/unit/test_recording.py`` checks that, after this
    call, every message written so far is readable from the bytes on disk, so a
    change in either mcap method shows up there.
    """
    public_flush = getattr(writer, "flush", None)
    if callable(public_flush):
        public_flush()
    else:  # pragma: no cover - exercised only with mcap < 1.6
        writer._Writer__finalize_chunk()  # type: ignore[attr-defined]
    stream.flush()


# --- JSON schemas ------------------------------------------------------------------------


def _obj(props: dict[str, Any], required: Sequence[str] | None = None,
         title: str | None = None) -> dict[str, Any]:
    s: dict[str, Any] = {"type": "object", "properties": props,
                         "required": list(props if required is None else required)}
    if title is not None:
        s["title"] = title
    return s


_NUM = {"type": "number"}
_STR = {"type": "string"}
SCHEMA_DECODED: dict[str, Any] = _obj({
    "direction": {"type": "string", "enum": list(DIRECTIONS)},
    "type": _STR, "msgid": {"type": ["integer", "null"]},
    "sysid": {"type": ["integer", "null"]}, "compid": {"type": ["integer", "null"]},
    "seq": {"type": ["integer", "null"]}, "fields": {"type": "object"},
}, required=["direction", "type", "fields"], title="offboard.MavlinkDecoded")

_NUM_OR_NULL = {"type": ["number", "null"]}
SCHEMA_SETPOINTS: dict[str, Any] = _obj({
    "vehicle_time_s": _NUM,
    "vehicles": {"type": "array", "items": _obj({
        "name": _STR,
        "vel_ned_m_s": {"type": "array", "items": _NUM_OR_NULL, "minItems": 3, "maxItems": 3},
        "yaw_rad": _NUM_OR_NULL})},
}, title="offboard.Setpoints")
SCHEMA_PHASE: dict[str, Any] = _obj({"phase": _STR, "detail": _STR}, title="offboard.Phase")
SCHEMA_TICK: dict[str, Any] = _obj({
    "compute_s": _NUM, "planner": _STR, "plan_s": _NUM_OR_NULL,
    "fallback": {"type": "boolean"}, "reason": _STR, "limited": {"type": "integer"},
    "diagnostics": {"type": "object"}}, required=["compute_s", "planner"],
    title="offboard.Tick")
_NUM_ARRAY = {"type": "array", "items": _NUM_OR_NULL}
SCHEMA_INPUTS: dict[str, Any] = _obj({
    "vehicle_time_s": _NUM,
    "names": {"type": "array", "items": _STR},
    "pos_ned_m": {"type": "array", "items": _NUM_ARRAY},
    "vel_ned_m_s": {"type": "array", "items": _NUM_ARRAY},
    "yaw_rad": _NUM_ARRAY,
    "active": {"type": "array", "items": {"type": "boolean"}},
    "obstacles": {"type": "array", "items": {"type": "object"}},
    "detections": {"type": "array", "items": {"type": "object"}},
}, title="offboard.TickInputs")
_MAT3 = {"type": "array", "items": _NUM_ARRAY, "minItems": 3, "maxItems": 3}
_VEC3 = {"type": "array", "items": _NUM_OR_NULL, "minItems": 3, "maxItems": 3}
SCHEMA_TRACKS: dict[str, Any] = _obj({
    "vehicle_time_s": _NUM,
    "model": {"type": "string", "enum": ["cv", "imm"]},
    "tracks": {"type": "array", "items": _obj({
        "id": {"type": "integer"},
        "status": {"type": "string", "enum": ["tentative", "confirmed"]},
        "position_ned_m": _VEC3, "velocity_ned_m_s": _VEC3,
        "position_cov_m2": _MAT3, "velocity_cov_m2_s2": _MAT3,
        "radius_m": _NUM, "hits": {"type": "integer"}, "age_s": _NUM, "since_hit_s": _NUM,
        "model_probabilities": {"type": "array", "items": _NUM},
    }, required=["id", "status", "position_ned_m", "velocity_ned_m_s", "position_cov_m2",
                 "velocity_cov_m2_s2", "radius_m", "hits", "age_s", "since_hit_s"])},
    "deleted": {"type": "integer"}, "excluded_fleet": {"type": "integer"},
    "excluded_declared": {"type": "integer"},
    "errors": {"type": "integer"}, "last_error": _STR,
}, required=["vehicle_time_s", "model", "tracks"], title="offboard.Tracks")
SCHEMA_GENERIC: dict[str, Any] = {"type": "object"}


# --- JSON helpers ------------------------------------------------------------------------


def _jsonable(v: Any) -> Any:
    """A MAVLink field value as JSON: NaN/inf -> None, char array -> str, bytes -> ints."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, bytes):
        return v.decode(errors="backslashreplace").rstrip("\x00")
    if isinstance(v, bytearray):
        return list(v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def json_safe(v: Any) -> Any:
    """Replace non-finite floats anywhere in a JSON-like value with None."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, np.ndarray):
        return json_safe(v.tolist())
    if isinstance(v, np.generic):
        return json_safe(v.item())
    return v


def _dumps(payload: Any) -> bytes:
    """Strict JSON (no NaN tokens); non-finite numbers are written as null."""
    try:
        return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
    except (ValueError, TypeError):
        return json.dumps(json_safe(payload), separators=(",", ":"), allow_nan=False).encode()


# --- the recorder ------------------------------------------------------------------------


class FlightRecorder:
    """Writes one flight's MCAP log. Thread-safe: every write takes one lock.

    Nothing touches the file until :meth:`open`; use ``with FlightRecorder(...) as rec``
    or call :meth:`open` and :meth:`close`. ``clock`` (seconds, monotonic) paces the
    crash-safety flushes only; message times are always the caller's ``t_ns``.
    """

    def __init__(self, path: str | Path, mission_text: str, software_version: str,
                 flush_interval_s: float = 1.0, *, mission_name: str = "",
                 clock: Callable[[], float] = time.monotonic,
                 chunk_size: int = 1024 * 1024, live_port: int | None = None,
                 started_ns: int | None = None, flush_on_log_time: bool = False) -> None:
        if not flush_interval_s > 0.0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        self.path = Path(path)
        self.live_port = live_port  # serve the Foxglove views live on it (0: any free port)
        self._live: FoxgloveLive | None = None
        self.mission_text = mission_text
        self.software_version = software_version
        self.mission_name = mission_name
        self.flush_interval_s = float(flush_interval_s)
        self._clock = clock
        self._started_ns = started_ns
        self._flush_on_log_time = flush_on_log_time
        self._chunk_size = chunk_size
        self._lock = threading.Lock()
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._vehicles: dict[str, tuple[int, int, int]] = {}  # name -> (rx, tx, decoded)
        self._decoder = _mavlink.MAVLink(None)
        self._last_flush_s = 0.0
        self._next_tf_ns: int | None = None
        self._n_flushes = 0
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        self._flusher_error: BaseException | None = None

    # -- lifecycle ---------------------------------------------------------------------

    def open(self) -> None:
        """Create the file and write the header, metadata, mission attachment, schemas."""
        if self._writer is not None:
            raise RuntimeError("recorder is already open")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.live_port is not None and self._live is None:
            self._live = FoxgloveLive(self.live_port)
        f = open(self.path, "wb")
        try:
            w = Writer(f, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
            w.start(profile="", library=f"offboard/{self.software_version}")
            started_ns = time.time_ns() if self._started_ns is None else int(self._started_ns)
            started = _dt.datetime.fromtimestamp(started_ns / 1e9, tz=_dt.timezone.utc)
            w.add_metadata("offboard", {
                "software_version": self.software_version,
                "mission_name": self.mission_name,
                "started_utc": started.isoformat(timespec="microseconds"),
                "log_contract": LOG_CONTRACT_VERSION,
            })
            w.add_attachment(started_ns, started_ns, "mission.toml", "application/toml",
                             self.mission_text.encode())
        except BaseException:
            f.close()
            raise
        with self._lock:
            self._file, self._writer = f, w
            self._schemas.clear()
            self._channels.clear()
            self._vehicles.clear()
            self._next_tf_ns = None
            for topic, name, schema in (
                    (TOPIC_SETPOINTS, "offboard.Setpoints", SCHEMA_SETPOINTS),
                    (TOPIC_PHASE, "offboard.Phase", SCHEMA_PHASE),
                    (TOPIC_TICK, "offboard.Tick", SCHEMA_TICK),
                    (TOPIC_INPUTS, "offboard.TickInputs", SCHEMA_INPUTS),
                    (TOPIC_TRACKS, "offboard.Tracks", SCHEMA_TRACKS)):
                self._register_json_locked(topic, name, schema)
            for topic, cls in ((TOPIC_SCENE, fm.SceneUpdate), (TOPIC_TF, fm.FrameTransforms)):
                self._register_proto_locked(topic, cls)
            self._flush_locked(math.nan if self._flush_on_log_time else self._clock())
        self._stop.clear()
        self._flusher_error = None
        if self._flush_on_log_time:
            return  # flushed as log time passes, on the writes (no clock of the machine's)
        self._flusher = threading.Thread(target=self._flush_loop, name="FlightRecorder-flush",
                                         daemon=True)
        self._flusher.start()

    def close(self) -> None:
        """Write the summary and footer and close the file. Safe to call twice."""
        if self._flusher is not None:
            self._stop.set()
            self._flusher.join()
            self._flusher = None
        with self._lock:
            w, f = self._writer, self._file
            self._writer, self._file = None, None
        try:
            if w is not None:
                w.finish()
        finally:
            if f is not None:
                f.close()
            if self._live is not None:
                self._live.close()
                self._live = None

    def __enter__(self) -> FlightRecorder:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    @property
    def flush_count(self) -> int:
        """Number of forced chunk boundaries so far (for tests and diagnostics)."""
        return self._n_flushes

    # -- MAVLink -------------------------------------------------------------------------

    def add_vehicle(self, name: str, sysid: int, compid: int, remote: str,
                    signing: bool = False) -> None:
        """Register ``/mavlink/<name>/rx``, ``/tx`` and ``/decoded``.

        ``remote`` is the peer address as text, e.g. ``"udp:127.0.0.1:14580"``.
        """
        if not name or "/" in name:
            raise ValueError(f"vehicle name must be non-empty and contain no '/': {name!r}")
        with self._lock:
            w = self._require_open()
            if name in self._vehicles:
                raise ValueError(f"vehicle {name!r} is already registered")
            ids = []
            for direction in DIRECTIONS:
                topic = mavlink_topic(name, direction)
                cid = w.register_channel(topic=topic, message_encoding="mavlink", schema_id=0,
                                         metadata={"sysid": str(int(sysid)),
                                                   "compid": str(int(compid)),
                                                   "direction": direction,
                                                   "remote": str(remote),
                                                   "signing": "on" if signing else "off"})
                self._channels[topic] = cid
                ids.append(cid)
            dec = self._register_json_locked(mavlink_topic(name, "decoded"),
                                             "offboard.MavlinkDecoded", SCHEMA_DECODED,
                                             metadata={"sysid": str(int(sysid)),
                                                       "compid": str(int(compid)),
                                                       "remote": str(remote),
                                                       "signing": "on" if signing else "off"})
            self._vehicles[name] = (ids[0], ids[1], dec)

    def frame(self, name: str, direction: str, data: bytes, t_ns: int) -> None:
        """Record one MAVLink frame's exact wire bytes, and its decoded JSON view.

        ``direction`` is ``"rx"`` (received from the vehicle) or ``"tx"`` (sent to it);
        ``t_ns`` is the receive or send wall time, ``time.time_ns()``.
        """
        try:
            rx, tx, dec = self._vehicles[name]
        except KeyError:
            raise ValueError(f"unknown vehicle {name!r}; call add_vehicle first") from None
        if direction == "rx":
            raw_id = rx
        elif direction == "tx":
            raw_id = tx
        else:
            raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
        raw = bytes(data)
        t_ns = int(t_ns)
        with self._lock:
            w = self._require_open()
            self._before_write_locked(w, t_ns)
            w.add_message(raw_id, log_time=t_ns, data=raw, publish_time=t_ns)
            w.add_message(dec, log_time=t_ns, data=self._decoded_view(direction, raw),
                          publish_time=t_ns)
            self._after_write_locked(t_ns)

    def _decoded_view(self, direction: str, raw: bytes) -> bytes:
        try:
            msg = self._decoder.decode(bytearray(raw))
        except (_mavlink.MAVError, IndexError, TypeError, ValueError) as e:
            reason = e.message if isinstance(e, _mavlink.MAVError) else str(e)
            return _dumps({"direction": direction, "type": "BAD_DATA", "msgid": None,
                           "sysid": None, "compid": None, "seq": None,
                           "fields": {"reason": reason, "data": list(raw)}})
        hdr = msg.get_header()
        fields = {fn: _jsonable(getattr(msg, fn)) for fn in msg.get_fieldnames()}
        return _dumps({"direction": direction, "type": msg.get_type(), "msgid": hdr.msgId,
                       "sysid": hdr.srcSystem, "compid": hdr.srcComponent, "seq": hdr.seq,
                       "fields": fields})

    # -- planner channels ------------------------------------------------------------------

    def setpoints(self, t_ns: int, vehicle_time_s: float, names: Sequence[str],
                  vel_ned_m_s: ArrayLike, yaw_rad: ArrayLike) -> None:
        """Velocity setpoints of one tick: ``vel_ned_m_s`` (N, 3) m/s, ``yaw_rad`` (N,)."""
        vel = np.asarray(vel_ned_m_s, dtype=float)
        yaw = np.asarray(yaw_rad, dtype=float)
        n = len(names)
        if vel.shape != (n, 3) or yaw.shape != (n,):
            raise ValueError(f"expected vel_ned_m_s ({n}, 3) and yaw_rad ({n},) for {n} names, "
                             f"got {vel.shape} and {yaw.shape}")
        vel_l, yaw_l = vel.tolist(), yaw.tolist()
        self._write_json(TOPIC_SETPOINTS, t_ns, {
            "vehicle_time_s": float(vehicle_time_s),
            "vehicles": [{"name": str(names[i]), "vel_ned_m_s": vel_l[i], "yaw_rad": yaw_l[i]}
                         for i in range(n)]})

    def phase(self, t_ns: int, phase: str, detail: str = "") -> None:
        """A mission phase change (connect, arm, takeoff, ...), with free text."""
        self._write_json(TOPIC_PHASE, t_ns, {"phase": str(phase), "detail": str(detail)})

    def tick(self, t_ns: int, compute_s: float, planner: str,
             extra: Mapping[str, Any] | None = None) -> None:
        """One planner tick: its latency ``compute_s`` (telemetry in to setpoints out, s),
        the planner's name, and ``extra``: ``plan_s`` (plan() alone), the guard's
        ``fallback``, ``reason`` and ``limited``, and the planner's ``diagnostics``."""
        payload = {"compute_s": float(compute_s), "planner": str(planner)}
        if extra:
            payload.update(extra)
        self._write_json(TOPIC_TICK, t_ns, payload)

    def inputs(self, t_ns: int, payload: Mapping[str, Any]) -> None:
        """One tick's inputs (vehicle time, fleet state, obstacles, detections), as the
        planner saw them; with the mission in the log, enough to re-run the tick."""
        self._write_json(TOPIC_INPUTS, t_ns, dict(payload))

    def tracks(self, t_ns: int, payload: Mapping[str, Any]) -> None:
        """The obstacle tracker's tracks at one tick (``Tracker.to_json``)."""
        self._write_json(TOPIC_TRACKS, t_ns, dict(payload))

    def json(self, topic: str, t_ns: int, payload: Mapping[str, Any]) -> None:
        """A JSON message on any other planner topic (tracks, solver statistics, ...).

        The channel is registered on first use with a permissive schema. Topics under
        ``/mavlink/`` belong to :meth:`frame` and are refused.
        """
        if not topic.startswith("/") or topic.startswith("/mavlink/"):
            raise ValueError(f"topic must start with '/' and not with '/mavlink/': {topic!r}")
        with self._lock:
            self._require_open()
            if topic not in self._channels:
                self._register_json_locked(topic, topic.strip("/").replace("/", "."),
                                           SCHEMA_GENERIC)
        self._write_json(topic, t_ns, dict(payload))

    # -- the agents' network ---------------------------------------------------------------

    def agent_message(self, sender: str, topic: str, direction: str, data: bytes,
                      t_ns: int) -> None:
        """Record one message of the agents' network (``offboard agent``), its exact bytes,
        on ``/agents/<sender>/<topic>``: message encoding ``offboard-agent``, schema id 0
        (the wire format of :mod:`offboard.agents.messages`, whose version its first
        bytes carry). ``direction`` is ``"tx"`` (this agent sent it) or ``"rx"``
        (received, with ``t_ns`` the time it was taken in: malformed ones too)."""
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
        if not sender or "/" in sender or not topic or "/" in topic:
            raise ValueError(f"sender and topic must be non-empty names with no '/': "
                             f"{sender!r}, {topic!r}")
        name = f"{TOPIC_AGENTS}/{sender}/{topic}"
        t_ns = int(t_ns)
        with self._lock:
            w = self._require_open()
            cid = self._channels.get(name)
            if cid is None:
                cid = w.register_channel(topic=name, message_encoding=AGENT_ENCODING,
                                         schema_id=0, metadata={"direction": direction,
                                                                "sender": sender})
                self._channels[name] = cid
            self._before_write_locked(w, t_ns)
            w.add_message(cid, log_time=t_ns, data=bytes(data), publish_time=t_ns)
            self._after_write_locked(t_ns)

    # -- Foxglove views --------------------------------------------------------------------

    def scene(self, t_ns: int, positions: Mapping[str, Sequence[float]],
              obstacles: Sequence[tuple[int, str, Sequence[float], float, float]] = (),
              vehicle_radius_m: float = 0.25, *,
              no_fly: Sequence[tuple[int, Sequence[float], float, float]] = (),
              tracks: Sequence[Track] = (),
              paths: Mapping[str, Sequence[Sequence[float]]] | None = None,
              locations: Mapping[str, Sequence[float]] | None = None) -> None:
        """The Foxglove views at ``t_ns``: a ``foxglove.SceneUpdate`` on ``/scene`` (the
        whole scene, replacing the last; see
        :func:`~offboard.recording.foxglove_views.scene_update` for the arguments) and a
        ``foxglove.LocationFix`` on ``/location/<vehicle>`` for each of ``locations``
        (name -> (lat_deg, lon_deg, alt_m AMSL), the finite ones)."""
        msg = scene_update(t_ns, positions, obstacles, no_fly, tracks, paths,
                           vehicle_radius_m)
        self._write_proto(TOPIC_SCENE, fm.SceneUpdate, msg.encode(), t_ns)
        for name, lla in (locations or {}).items():
            if len(lla) == 3 and all(math.isfinite(float(x)) for x in lla):
                fix = location_fix(t_ns, name, float(lla[0]), float(lla[1]), float(lla[2]))
                self._write_proto(f"{TOPIC_LOCATION}/{name}", fm.LocationFix, fix.encode(),
                                  t_ns)

    # -- internals -------------------------------------------------------------------------

    def _require_open(self) -> Writer:
        if self._flusher_error is not None:
            raise RuntimeError("the recorder's background flush failed") from self._flusher_error
        if self._writer is None:
            raise RuntimeError("recorder is not open; call open() first")
        return self._writer

    def _register_json_locked(self, topic: str, schema_name: str, schema: dict[str, Any],
                              metadata: dict[str, str] | None = None) -> int:
        w = self._require_open()
        sid = self._schemas.get(schema_name)
        if sid is None:
            sid = w.register_schema(name=schema_name, encoding="jsonschema",
                                    data=json.dumps(schema).encode())
            self._schemas[schema_name] = sid
        cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid,
                                 metadata=metadata or {})
        self._channels[topic] = cid
        return cid

    def _register_proto_locked(self, topic: str, cls: Any) -> int:
        w = self._require_open()
        name, encoding, data = schema_of(cls)
        sid = self._schemas.get(name)
        if sid is None:
            sid = w.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        cid = w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid,
                                 metadata={})
        self._channels[topic] = cid
        return cid

    def _write_proto(self, topic: str, cls: Any, data: bytes, t_ns: int) -> None:
        t_ns = int(t_ns)
        with self._lock:
            w = self._require_open()
            if topic not in self._channels:
                self._register_proto_locked(topic, cls)
            self._before_write_locked(w, t_ns)
            w.add_message(self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns)
            self._after_write_locked(t_ns)
        if self._live is not None:
            self._live.log(topic, cls, data, t_ns)

    def _write_json(self, topic: str, t_ns: int, payload: Any) -> None:
        data = _dumps(payload)
        t_ns = int(t_ns)
        with self._lock:
            w = self._require_open()
            self._before_write_locked(w, t_ns)
            w.add_message(self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns)
            self._after_write_locked(t_ns)

    def _before_write_locked(self, w: Writer, t_ns: int) -> None:
        """Write ``/tf`` with the first message and then once per second of log time."""
        if self._next_tf_ns is not None and t_ns < self._next_tf_ns:
            return
        self._next_tf_ns = t_ns + TF_PERIOD_NS
        data = frame_transforms(t_ns).encode()
        w.add_message(self._channels[TOPIC_TF], log_time=t_ns, data=data, publish_time=t_ns)
        if self._live is not None:
            self._live.log(TOPIC_TF, fm.FrameTransforms, data, t_ns)

    def _after_write_locked(self, t_ns: int) -> None:
        if self._flush_on_log_time:
            now = t_ns / 1e9
            if math.isnan(self._last_flush_s):  # the first message starts the interval
                self._last_flush_s = now
                return
        else:
            now = self._clock()
        if now - self._last_flush_s >= self.flush_interval_s:
            self._flush_locked(now)

    def _flush_locked(self, now_s: float) -> None:
        assert self._writer is not None and self._file is not None
        force_chunk_boundary(self._writer, self._file)
        self._last_flush_s = now_s
        self._n_flushes += 1

    def _flush_loop(self) -> None:
        """Flush while no one writes, so quiet periods are on disk within the interval."""
        while True:
            with self._lock:
                if self._writer is None:
                    return
                now = self._clock()
                remaining = self._last_flush_s + self.flush_interval_s - now
                if remaining <= 0.0:
                    try:
                        self._flush_locked(now)
                    except Exception as e:  # surfaced by the next write
                        self._flusher_error = e
                        return
                    remaining = self.flush_interval_s
            # An injected clock may not follow real time: re-check at least 4 times per
            # interval of real time.
            if self._stop.wait(min(remaining, self.flush_interval_s / 4.0)):
                return
