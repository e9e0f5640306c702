"""The messages agents exchange: schema version 1, little-endian binary.

Every message is one header and one body. The header::

    offset size  field
    0      4     magic b"OFAG"
    4      2     schema version (u16), 1
    6      1     kind (u8): 1 state, 2 prediction, 3 plan, 4 phase, 5 autopilot lost
    7      1     reserved, 0
    8      4     sequence number (u32): per sender and kind, +1 per message
    12     8     stamp (i64): nanoseconds since the Unix epoch on the sender's clock,
                 the instant the content describes
    20     1     length L of the sender's vehicle name (u8)
    21     L     the name, UTF-8

The bodies (``f8`` is an IEEE double, positions and velocities in the mission's world
NED frame, metres and m/s):

* **state** (kind 1): ``pos_ned_m`` 3 f8, ``vel_ned_m_s`` 3 f8, ``yaw_rad`` f8, then
  flags u8 (bit 0 armed, bit 1 in the air, bit 2 offboard).
* **prediction** (2) and **plan** (3): a trajectory sampled from the stamp: ``dt_s`` f8,
  sample count N (u16), then N positions (3 f8 each) and N velocities (3 f8 each). A
  prediction is what the sender expects to fly (an MPC's predicted states); a plan is
  what it has committed to fly, which its neighbours must keep clear of.
* **phase** (4): the sender's sequencing phase (u8 length + UTF-8, one of
  :data:`PHASES`) and ``t_start_ns`` (i64): the mission start it proposes or has agreed,
  0 when none.
* **autopilot lost** (5): a reason (u16 length + UTF-8). Sent by an agent whose link to
  its own autopilot is gone.

A receiver rejects a message whose magic, version, kind or length is wrong with a
:class:`MessageError` that names the cause; it never guesses. A newer schema gets a new
version number, and a version-1 reader refuses it.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

__all__ = ["SCHEMA_VERSION", "MAGIC", "Kind", "PHASES", "MessageError", "Header", "State",
           "Trajectory", "Phase", "AutopilotLost", "Message", "encode", "decode"]

Array = NDArray[np.float64]
MAGIC = b"OFAG"
SCHEMA_VERSION = 1
_HEAD = struct.Struct("<4sHBBIqB")
_STATE = struct.Struct("<7dB")
_TRAJ = struct.Struct("<dH")
_I64 = struct.Struct("<q")
_MAX_SAMPLES = 4096

#: the sequencing phases an agent announces, in order
PHASES = ("connecting", "ready", "armed", "airborne", "mission", "holding", "landing",
          "landed", "failed")


class Kind(IntEnum):
    STATE = 1
    PREDICTION = 2
    PLAN = 3
    PHASE = 4
    AUTOPILOT_LOST = 5


class MessageError(ValueError):
    """A message that cannot be read; the text names why."""


@dataclass(frozen=True)
class Header:
    kind: Kind
    seq: int
    stamp_ns: int
    vehicle: str


@dataclass(frozen=True)
class State:
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_rad: float = 0.0
    armed: bool = False
    in_air: bool = False
    offboard: bool = False


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Samples at ``stamp + k dt_s``, k = 0 .. N-1: positions and velocities (N, 3)."""

    dt_s: float
    pos_ned_m: Array = field(repr=False)
    vel_ned_m_s: Array = field(repr=False)

    def __post_init__(self) -> None:
        p = np.asarray(self.pos_ned_m, dtype=np.float64).reshape(-1, 3)
        v = np.asarray(self.vel_ned_m_s, dtype=np.float64).reshape(-1, 3)
        if p.shape != v.shape:
            raise MessageError(f"a trajectory of {len(p)} positions and {len(v)} velocities")
        if not (self.dt_s > 0.0 and np.isfinite(self.dt_s)):
            raise MessageError(f"a trajectory's sample interval must be positive, not "
                               f"{self.dt_s}")
        object.__setattr__(self, "pos_ned_m", p)
        object.__setattr__(self, "vel_ned_m_s", v)

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Trajectory) and self.dt_s == other.dt_s
                and np.array_equal(self.pos_ned_m, other.pos_ned_m)
                and np.array_equal(self.vel_ned_m_s, other.vel_ned_m_s))

    @property
    def horizon_s(self) -> float:
        return self.dt_s * max(len(self.pos_ned_m) - 1, 0)


@dataclass(frozen=True)
class Phase:
    phase: str
    t_start_ns: int = 0


@dataclass(frozen=True)
class AutopilotLost:
    reason: str


Body = State | Trajectory | Phase | AutopilotLost


@dataclass(frozen=True)
class Message:
    header: Header
    body: Body


def _kind_of(body: Body, plan: bool) -> Kind:
    if isinstance(body, State):
        return Kind.STATE
    if isinstance(body, Trajectory):
        return Kind.PLAN if plan else Kind.PREDICTION
    if isinstance(body, Phase):
        return Kind.PHASE
    return Kind.AUTOPILOT_LOST


def encode(vehicle: str, seq: int, stamp_ns: int, body: Body, plan: bool = False) -> bytes:
    """One message's bytes. A :class:`Trajectory` is a prediction unless ``plan``."""
    name = vehicle.encode()
    if not 0 < len(name) <= 255:
        raise MessageError(f"a vehicle name of {len(name)} bytes (1 to 255)")
    kind = _kind_of(body, plan)
    out = [_HEAD.pack(MAGIC, SCHEMA_VERSION, int(kind), 0, seq & 0xFFFFFFFF, stamp_ns,
                      len(name)), name]
    if isinstance(body, State):
        flags = (1 if body.armed else 0) | (2 if body.in_air else 0) | \
            (4 if body.offboard else 0)
        out.append(_STATE.pack(*body.pos_ned_m, *body.vel_ned_m_s, body.yaw_rad, flags))
    elif isinstance(body, Trajectory):
        n = len(body.pos_ned_m)
        if n > _MAX_SAMPLES:
            raise MessageError(f"a trajectory of {n} samples (at most {_MAX_SAMPLES})")
        out.append(_TRAJ.pack(body.dt_s, n))
        out.append(np.ascontiguousarray(body.pos_ned_m, dtype="<f8").tobytes())
        out.append(np.ascontiguousarray(body.vel_ned_m_s, dtype="<f8").tobytes())
    elif isinstance(body, Phase):
        if body.phase not in PHASES:
            raise MessageError(f"unknown phase {body.phase!r} (one of {', '.join(PHASES)})")
        ph = body.phase.encode()
        out += [bytes([len(ph)]), ph, _I64.pack(body.t_start_ns)]
    else:
        reason = body.reason.encode()[:65535]
        out += [struct.pack("<H", len(reason)), reason]
    return b"".join(out)


def decode(data: bytes) -> Message:
    """The message in ``data``; :class:`MessageError` naming the fault otherwise."""
    mv = memoryview(data)
    if len(mv) < _HEAD.size:
        raise MessageError(f"{len(mv)} bytes is shorter than a header ({_HEAD.size})")
    magic, version, kind_v, _res, seq, stamp, n = _HEAD.unpack_from(mv, 0)
    if magic != MAGIC:
        raise MessageError(f"not an agent message (magic {bytes(magic)!r})")
    if version != SCHEMA_VERSION:
        raise MessageError(f"schema version {version}; this reader knows version "
                           f"{SCHEMA_VERSION}")
    try:
        kind = Kind(kind_v)
    except ValueError:
        raise MessageError(f"unknown message kind {kind_v}") from None
    off = _HEAD.size
    if len(mv) < off + n:
        raise MessageError("the sender's name runs past the end of the message")
    try:
        vehicle = bytes(mv[off:off + n]).decode()
    except UnicodeDecodeError:
        raise MessageError("the sender's name is not UTF-8") from None
    off += n
    header = Header(kind, seq, stamp, vehicle)
    body: Body
    try:
        if kind == Kind.STATE:
            *vals, flags = _STATE.unpack_from(mv, off)
            off += _STATE.size
            if not all(map(math.isfinite, vals)):
                raise MessageError("a state with a value that is not finite")
            body = State((vals[0], vals[1], vals[2]), (vals[3], vals[4], vals[5]), vals[6],
                         bool(flags & 1), bool(flags & 2), bool(flags & 4))
        elif kind in (Kind.PREDICTION, Kind.PLAN):
            dt, count = _TRAJ.unpack_from(mv, off)
            off += _TRAJ.size
            size = count * 3 * 8
            if len(mv) < off + 2 * size:
                raise MessageError(f"a trajectory of {count} samples needs {2 * size} bytes,"
                                   f" {len(mv) - off} are left")
            pos = np.frombuffer(mv, dtype="<f8", count=3 * count, offset=off).reshape(-1, 3)
            vel = np.frombuffer(mv, dtype="<f8", count=3 * count,
                                offset=off + size).reshape(-1, 3)
            off += 2 * size
            if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
                raise MessageError("a trajectory with a sample that is not finite")
            body = Trajectory(dt, pos.astype(np.float64), vel.astype(np.float64))
        elif kind == Kind.PHASE:
            ln = mv[off]
            phase = bytes(mv[off + 1:off + 1 + ln]).decode()
            off += 1 + ln
            (t_start,) = _I64.unpack_from(mv, off)
            off += _I64.size
            if phase not in PHASES:
                raise MessageError(f"unknown phase {phase!r}")
            body = Phase(phase, t_start)
        else:
            (ln,) = struct.unpack_from("<H", mv, off)
            reason = bytes(mv[off + 2:off + 2 + ln]).decode(errors="replace")
            off += 2 + ln
            body = AutopilotLost(reason)
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise MessageError(f"a {kind.name.lower()} message cut short ({exc})") from None
    if off != len(mv):
        raise MessageError(f"{len(mv) - off} bytes after the end of a "
                           f"{kind.name.lower()} message")
    return Message(header, body)
