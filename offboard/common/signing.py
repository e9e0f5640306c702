"""MAVLink 2 message signing, both ends: keys from key files, signing what is sent,
and checking what comes in, as the MAVLink signing specification sets it.

A signed frame has bit 0 of ``incompat_flags`` set and 13 bytes after the checksum:
``link_id`` (1), ``timestamp`` (6, little-endian, units of 10 us since 2015-01-01 GMT)
and the first 6 bytes of SHA-256(key + frame up to and including the timestamp).

What is sent is signed by pymavlink's own code (``MAVLink.signing``), which
:func:`attach` configures, and by :func:`offboard.common.mavwire.encode_frame` the same
way. What comes in is checked here, by :class:`Verifier`, rather than by pymavlink's
parser: pymavlink moves a stream's timestamp before it checks the signature, so one
forged frame with a far-future timestamp would lock the true sender out.

A frame is accepted when it is signed, its signature matches the key, and its
timestamp is newer than the last accepted one of its stream (link id, system,
component). A stream not seen before must not be more than one minute behind the local
timestamp (the highest of this clock and every timestamp accepted).

The clock is always the caller's (unix seconds): the service passes its injected wall
clock, so that in lockstep the timestamps follow the simulated time and a flight's
signed frames repeat byte for byte; nothing here reads the machine's clock.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.common.config import ConfigError

__all__ = ["KEY_BYTES", "SIGNED_FLAG", "SIGNATURE_LEN", "load_key", "signing_timestamp",
           "attach", "catch_up", "sign_frame", "Verifier", "RejectCounts"]

KEY_BYTES = 32
SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED in incompat_flags
SIGNATURE_LEN = 13  # link id, timestamp (6), signature (6)
EPOCH_2015_S = 1420070400.0  # 2015-01-01T00:00:00Z
NEW_STREAM_MAX_AGE = 6_000_000  # one minute, in 10 us units


def signing_timestamp(now_s: float) -> int:
    """MAVLink signing's timestamp for the wall time ``now_s`` (unix seconds); negative
    before 2015 (a lockstep clock, which starts at 0: the stream's own count then rules,
    see :func:`sign_frame`)."""
    return int((now_s - EPOCH_2015_S) * 100_000)


def load_key(path: Path, what: str) -> bytes:
    """A 32-byte secret key from a key file: 64 hexadecimal digits (whitespace around
    them ignored), or exactly 32 raw bytes. ``what`` names the setting that named it."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), what, f"cannot read the key file: "
                                           f"{exc.strerror or exc}") from exc
    text = raw.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == KEY_BYTES:
        return raw
    raise ConfigError(str(path), what, f"a key file holds {KEY_BYTES} bytes: 64 hexadecimal "
                                       f"digits or {KEY_BYTES} raw bytes (this one has "
                                       f"{len(raw)} bytes)")


def attach(mav: Any, key: bytes, link_id: int, now_s: float) -> None:
    """Make pymavlink's ``MAVLink`` object ``mav`` sign everything it sends with ``key``,
    its timestamps starting at the wall time ``now_s`` (unix seconds)."""
    mav.signing.secret_key = key
    mav.signing.link_id = link_id & 0xFF
    mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp(now_s))
    mav.signing.sign_outgoing = True


_LINK_TS = struct.Struct("<BIH")  # link id, timestamp (48 bits: low 32, high 16)
_sha256 = hashlib.sha256


def catch_up(mav: Any, now_s: float) -> None:
    """Before a signed send: ``mav``'s timestamp is at least the wall time ``now_s``'s. pymavlink
    only adds one per frame, so at 100 frames a second it falls behind real time by
    about a second every second, and a receiver that starts a minute later would take
    the stream for a stale one."""
    now = signing_timestamp(now_s)
    if mav.signing.timestamp < now:
        mav.signing.timestamp = now


def sign_frame(mav: Any, unsigned_with_flag: bytes, now_s: float) -> bytes:
    """Append the signature block to a frame whose header already has the signed flag
    and whose checksum covers it: timestamp that of the wall time ``now_s`` or one more
    than the last, advanced (as pymavlink does)."""
    s = mav.signing
    ts = max(s.timestamp, signing_timestamp(now_s))
    head = unsigned_with_flag + _LINK_TS.pack(s.link_id, ts & 0xFFFFFFFF, ts >> 32)
    s.timestamp = ts + 1
    return head + _sha256(s.secret_key + head).digest()[:6]


@dataclass
class RejectCounts:
    """Frames refused, by cause."""

    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0  # not newer than its stream's last accepted frame
    stale: int = 0  # a new stream more than a minute behind

    def __add__(self, other: RejectCounts) -> RejectCounts:
        return RejectCounts(self.unsigned + other.unsigned,
                            self.bad_signature + other.bad_signature,
                            self.replayed + other.replayed, self.stale + other.stale)

    @property
    def total(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.stale

    def summary(self) -> str:
        return (f"unsigned {self.unsigned}, bad signature {self.bad_signature}, replayed "
                f"{self.replayed}, stale {self.stale}")


@dataclass
class Verifier:
    """Checks the signature of incoming frames with one key (see the module's rules)."""

    key: bytes = field(repr=False)
    now: Callable[[], float]  # the wall clock (unix seconds) a new stream's age is judged on
    rejected: RejectCounts = field(default_factory=RejectCounts)
    accepted: int = 0
    _streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    _highest: int = 0

    def verdict(self, frame: bytes) -> str:
        """"" if ``frame`` (one whole MAVLink 2 frame) is accepted, else why not: the name
        of a :class:`RejectCounts` field. An accepted frame moves its stream on."""
        if len(frame) < 12 + SIGNATURE_LEN or frame[0] != 0xFD or not frame[2] & SIGNED_FLAG:
            return "unsigned"
        want = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(want, frame[-6:]):
            return "bad_signature"
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])
        last = self._streams.get(stream)
        if last is not None:
            if ts <= last:
                return "replayed"
        elif ts + NEW_STREAM_MAX_AGE < max(self._highest, signing_timestamp(self.now())):
            return "stale"
        self._streams[stream] = ts
        self._highest = max(self._highest, ts)
        self.accepted += 1
        return ""

    def check(self, frame: bytes) -> bool:
        """True if ``frame`` is accepted; a refusal is counted in :attr:`rejected`."""
        why = self.verdict(frame)
        if why:
            setattr(self.rejected, why, getattr(self.rejected, why) + 1)
        return not why
