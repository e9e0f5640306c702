"""The flight recorder against the public log contract (DESIGN.md, "The log contract").

The contract is checked with the plain ``mcap`` reader and a plain pymavlink parser, not
with project code, since that is what users' tools do.
"""

from __future__ import annotations

import io
import json
import math
import shutil
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import Writer
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from offboard.recording.reader import decode_frames, read_flight
from offboard.recording.writer import (
    NED_IN_WORLD_XYZW,
    FlightRecorder,
    force_chunk_boundary,
)

MISSION = """# a mission with non-ASCII text: ü, °
name = "two-drone demo"
[[vehicles]]
name = "uav0"
"""
NAN = float("nan")
T0_NS = 1_700_000_000_000_000_000


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


def _packer(sysid: int, compid: int = 1) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _pack(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message,
          mavlink1: bool = False) -> bytes:
    buf = bytes(msg.pack(mav, force_mavlink1=mavlink1))
    mav.seq = (mav.seq + 1) % 256
    return buf


def _traffic() -> list[tuple[str, str, mavlink2.MAVLink_message, bytes]]:
    """(vehicle, direction, message as packed, wire bytes): both directions, two vehicles."""
    v0, v1, gcs = _packer(1), _packer(2), _packer(255, 190)
    signed = _packer(2)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    signed.signing.link_id = 3
    signed.signing.timestamp = 123456
    out: list[tuple[str, str, mavlink2.MAVLink_message, bytes]] = []

    def add(vehicle: str, direction: str, mav: mavlink2.MAVLink,
            msg: mavlink2.MAVLink_message, mavlink1: bool = False) -> None:
        out.append((vehicle, direction, msg, _pack(mav, msg, mavlink1)))

    m = mavlink2
    add("uav0", "rx", v0, m.MAVLink_heartbeat_message(
        m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 157, 393216, m.MAV_STATE_ACTIVE, 3))
    add("uav0", "tx", gcs, m.MAVLink_command_long_message(
        1, 1, m.MAV_CMD_NAV_TAKEOFF, 0, NAN, 0.0, 0.0, NAN, NAN, NAN, 2.5))
    add("uav0", "tx", gcs, m.MAVLink_set_position_target_local_ned_message(
        1234, 1, 1, m.MAV_FRAME_LOCAL_NED, 0x9C7, NAN, NAN, NAN, 1.5, -0.25, 0.0,
        NAN, NAN, NAN, 0.75, 0.0))
    add("uav0", "rx", v0, m.MAVLink_command_ack_message(  # MAVLink 2 extension fields
        m.MAV_CMD_NAV_TAKEOFF, m.MAV_RESULT_IN_PROGRESS, 42, -7, 255, 190))
    add("uav1", "rx", v1, m.MAVLink_attitude_quaternion_message(
        5000, 1.0, 0.0, 0.0, 0.0, 0.125, -0.5, 0.0, [0.5, 0.5, 0.5, 0.5]))
    add("uav1", "rx", v1, m.MAVLink_obstacle_distance_3d_message(
        5010, m.MAV_DISTANCE_SENSOR_LASER, m.MAV_FRAME_BODY_FRD, 65535, 4.0, -1.5, 0.25,
        0.2, 10.0))
    add("uav1", "rx", v1, m.MAVLink_statustext_message(m.MAV_SEVERITY_INFO, b"Takeoff detected",
                                                       7, 0))
    add("uav1", "rx", v1, m.MAVLink_heartbeat_message(  # a MAVLink 1 frame
        m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 29, 0, m.MAV_STATE_STANDBY, 3),
        mavlink1=True)
    add("uav1", "rx", signed, m.MAVLink_sys_status_message(  # a signed frame
        1, 2, 3, 500, 12000, -1, 77, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    add("uav1", "tx", gcs, m.MAVLink_heartbeat_message(
        m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE, 3))
    return out


def _same_value(got: Any, want: Any) -> bool:
    if isinstance(want, (list, tuple)):
        return len(got) == len(want) and all(_same_value(g, w) for g, w in zip(got, want))
    if isinstance(want, (str, bytes)):  # char arrays: pymavlink may give str or bytes
        def text(v: str | bytes) -> str:
            return (v.decode() if isinstance(v, bytes) else v).rstrip("\0")
        return text(got) == text(want)
    if isinstance(want, float):
        w32 = float(np.float32(want))
        return (math.isnan(got) and math.isnan(w32)) or got == w32
    return bool(got == want)


def _assert_same_message(got: mavlink2.MAVLink_message, want: mavlink2.MAVLink_message) -> None:
    assert got.get_type() == want.get_type()
    assert got.get_fieldnames() == want.get_fieldnames()
    for f in want.get_fieldnames():
        assert _same_value(getattr(got, f), getattr(want, f)), (want.get_type(), f)


def _record(path: Path, traffic: list[tuple[str, str, mavlink2.MAVLink_message, bytes]],
            **kw: Any) -> list[int]:
    times = []
    with FlightRecorder(path, MISSION, "0.1.0+test", mission_name="demo", **kw) as rec:
        rec.add_vehicle("uav0", 1, 1, "udp:127.0.0.1:14580")
        rec.add_vehicle("uav1", 2, 1, "udp:127.0.0.1:14581")
        for i, (vehicle, direction, _msg, buf) in enumerate(traffic):
            t_ns = T0_NS + i * 1_000_003
            rec.frame(vehicle, direction, buf, t_ns)
            times.append(t_ns)
    return times


def _json_messages(path: Path) -> list[tuple[str, Any, Any, Any]]:
    """(topic, schema, channel, message) of every JSON message, via the plain mcap reader."""
    with open(path, "rb") as f:
        return [(ch.topic, s, ch, m) for s, ch, m in make_reader(f).iter_messages()
                if ch.message_encoding == "json"]


def _strict_json(data: bytes) -> Any:
    def no_constants(name: str) -> Any:
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(data, parse_constant=no_constants)


# --- 1. frames decode with plain pymavlink -----------------------------------------------


def test_recorded_frames_decode_with_plain_pymavlink_into_the_packed_messages(
        tmp_path: Path) -> None:
    traffic = _traffic()
    path = tmp_path / "flight.mcap"
    times = _record(path, traffic)

    expected: dict[tuple[str, str], list[tuple[int, mavlink2.MAVLink_message, bytes]]] = {}
    for (vehicle, direction, msg, buf), t_ns in zip(traffic, times):
        expected.setdefault((vehicle, direction), []).append((t_ns, msg, buf))

    with open(path, "rb") as f:
        got: dict[tuple[str, str], list[tuple[int, int, bytes]]] = {}
        for _schema, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if ch.message_encoding == "mavlink":
                key = (ch.topic.split("/")[2], ch.topic.split("/")[3])
                got.setdefault(key, []).append((m.log_time, m.publish_time, m.data))
    assert set(got) == set(expected)
    for key, want in expected.items():
        assert [(t, t, buf) for t, _msg, buf in want] == got[key], key
        parser = mavlink2.MAVLink(None)  # plain pymavlink, nothing from this project
        for (_t, msg, _buf), (_lt, _pt, data) in zip(want, got[key]):
            decoded = parser.parse_buffer(bytearray(data))
            assert decoded is not None and len(decoded) == 1
            _assert_same_message(decoded[0], msg)
            assert (decoded[0].get_srcSystem(), decoded[0].get_srcComponent(),
                    decoded[0].get_seq()) == (msg.get_srcSystem(), msg.get_srcComponent(),
                                              msg.get_seq())

    # The project's reader returns the same frames and decodes them the same way.
    flight = read_flight(path)
    assert flight.complete
    for key, want in expected.items():
        assert flight.frames[key] == [(t, buf) for t, _msg, buf in want]
        for msg_got, (_t, msg, _buf) in zip(decode_frames(flight.frames[key]), want, strict=True):
            _assert_same_message(msg_got, msg)


def test_decode_frames_returns_bad_data_for_a_corrupted_frame_and_keeps_going() -> None:
    mav = _packer(1)
    good = _pack(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    bad = bytearray(good)
    bad[-1] ^= 0xFF  # break the CRC
    msgs = decode_frames([(0, bytes(bad)), (1, good[:5]), (2, good)])
    assert [m.get_type() for m in msgs] == ["BAD_DATA", "HEARTBEAT"]


# --- 2. channels and the decoded view ----------------------------------------------------


def test_channels_topics_encodings_and_metadata_follow_the_log_contract(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _record(path, _traffic())
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    by_topic = {ch.topic: ch for ch in summary.channels.values()}
    for name, sysid in (("uav0", 1), ("uav1", 2)):
        for direction in ("rx", "tx"):
            ch = by_topic[f"/mavlink/{name}/{direction}"]
            assert ch.message_encoding == "mavlink"
            assert ch.schema_id == 0
            assert ch.metadata == {"sysid": str(sysid), "compid": "1", "direction": direction,
                                   "remote": f"udp:127.0.0.1:{14579 + sysid}",
                                   "signing": "off"}
        dec = by_topic[f"/mavlink/{name}/decoded"]
        assert dec.message_encoding == "json"
        assert summary.schemas[dec.schema_id].encoding == "jsonschema"
    for topic, schema_name in (("/planner/setpoints", "offboard.Setpoints"),
                               ("/planner/phase", "offboard.Phase"),
                               ("/planner/tick", "offboard.Tick")):
        ch = by_topic[topic]
        assert ch.message_encoding == "json"
        schema = summary.schemas[ch.schema_id]
        assert (schema.name, schema.encoding) == (schema_name, "jsonschema")
        json.loads(schema.data)
    for topic, schema_name in (("/scene", "foxglove.SceneUpdate"),
                               ("/tf", "foxglove.FrameTransforms")):
        ch = by_topic[topic]  # the Foxglove SDK's own schemas: protobuf
        assert ch.message_encoding == "protobuf"
        schema = summary.schemas[ch.schema_id]
        assert (schema.name, schema.encoding) == (schema_name, "protobuf")


def test_decoded_view_matches_the_frames_field_by_field(tmp_path: Path) -> None:
    traffic = _traffic()
    path = tmp_path / "flight.mcap"
    times = _record(path, traffic)
    decoded = [(ch, m) for topic, _s, ch, m in _json_messages(path) if topic.endswith("/decoded")]
    assert len(decoded) == len(traffic)
    for (ch, m), (vehicle, direction, msg, buf), t_ns in zip(decoded, traffic, times):
        assert ch.topic == f"/mavlink/{vehicle}/decoded"
        assert m.log_time == m.publish_time == t_ns
        view = _strict_json(m.data)
        plain = mavlink2.MAVLink(None).parse_buffer(bytearray(buf))[0]
        assert view["direction"] == direction
        assert view["type"] == msg.get_type()
        assert (view["sysid"], view["seq"]) == (plain.get_srcSystem(), plain.get_seq())
        assert list(view["fields"]) == plain.get_fieldnames()
        for f in plain.get_fieldnames():
            want = plain.format_attr(f)
            if isinstance(want, float) and math.isnan(want):
                assert view["fields"][f] is None, f  # JSON has no NaN
            else:
                assert view["fields"][f] == want, f


def test_decoded_view_of_a_bad_frame_says_so_and_the_raw_bytes_are_kept(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    with FlightRecorder(path, MISSION, "0.1.0") as rec:
        rec.add_vehicle("uav0", 1, 1, "udp:127.0.0.1:14580")
        rec.frame("uav0", "rx", b"\xfd\x09garbage", T0_NS)
    views = [_strict_json(m.data) for t, _s, _c, m in _json_messages(path) if t.endswith("decoded")]
    assert views[0]["type"] == "BAD_DATA" and views[0]["fields"]["reason"]
    assert read_flight(path).frames[("uav0", "rx")] == [(T0_NS, b"\xfd\x09garbage")]


def test_every_json_message_is_strict_json_valid_against_its_channel_schema(
        tmp_path: Path) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    path = tmp_path / "flight.mcap"
    with FlightRecorder(path, MISSION, "0.1.0") as rec:
        rec.add_vehicle("uav0", 1, 1, "udp:127.0.0.1:14580")
        for _v, direction, _m, buf in _traffic():
            rec.frame("uav0", direction, buf, T0_NS)
        rec.setpoints(T0_NS, 1.0, ["uav0"], [[NAN, 0.0, 1.0]], [0.5])
        rec.phase(T0_NS, "takeoff")
        rec.tick(T0_NS, 0.002, "nsb")
        rec.json("/planner/tracks", T0_NS, {"tracks": [{"id": 1, "p": [1.0, NAN, 0.0]}]})
        rec.scene(T0_NS, {"uav0": (1.0, 2.0, -3.0)}, [(7, "cylinder", (5.0, 5.0, 0.0), 1.0, 4.0)])
    messages = _json_messages(path)
    assert {t for t, *_ in messages} >= {"/mavlink/uav0/decoded", "/planner/setpoints",
                                         "/planner/phase", "/planner/tick", "/planner/tracks"}
    for topic, schema, _ch, m in messages:
        assert schema is not None and schema.encoding == "jsonschema", topic
        jsonschema.validate(_strict_json(m.data), json.loads(schema.data))


# --- 3. mission and metadata -------------------------------------------------------------


def test_mission_text_round_trips_via_the_attachment_and_metadata_has_the_version(
        tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _record(path, _traffic())
    with open(path, "rb") as f:
        attachments = list(make_reader(f).iter_attachments())
    with open(path, "rb") as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert [(a.name, a.media_type) for a in attachments] == [("mission.toml", "application/toml")]
    assert attachments[0].data.decode() == MISSION
    md = metadata["offboard"]
    assert md["software_version"] == "0.1.0+test"
    assert md["mission_name"] == "demo"
    started = datetime.fromisoformat(md["started_utc"])
    assert started.tzinfo is not None and started.utcoffset() == timezone.utc.utcoffset(None)
    assert abs((datetime.now(timezone.utc) - started).total_seconds()) < 60

    flight = read_flight(path)
    assert flight.mission_text == MISSION
    assert flight.metadata == md
    assert flight.vehicles["uav1"].sysid == 2


# --- 4. crash safety ---------------------------------------------------------------------


def test_force_chunk_boundary_puts_a_small_open_chunk_on_disk(tmp_path: Path) -> None:
    """Guards the one place that depends on mcap's Writer internals (see the helper)."""
    path = tmp_path / "raw.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1 << 20)
        w.start()
        cid = w.register_channel("/x", "mavlink", 0)
        w.add_message(cid, log_time=1, data=b"abc", publish_time=1)
        before = path.read_bytes()
        force_chunk_boundary(w, f)
        after = path.read_bytes()
        assert len(after) > len(before)
        records = []
        try:
            for r in StreamReader(io.BytesIO(after)).records:
                records.append(r)
        except Exception:  # the file has no footer yet: the scan runs off its end
            pass
        assert [getattr(r, "data", None) for r in records if type(r).__name__ == "Message"] \
            == [b"abc"]
        w.finish()


def test_a_crash_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "flight.mcap"
    crashed = tmp_path / "crashed.mcap"
    mav = _packer(1)
    rec = FlightRecorder(path, MISSION, "0.1.0", flush_interval_s=1.0, clock=clock)
    assert not path.exists()  # no I/O in the constructor
    rec.open()
    rec.add_vehicle("uav0", 1, 1, "udp:127.0.0.1:14580")
    written: list[tuple[float, int, bytes]] = []
    for i in range(250):  # 2.5 s of fake wall time at 100 frames/s
        clock.t_s = i * 0.01
        buf = _pack(mav, mavlink2.MAVLink_timesync_message(i, i))
        t_ns = T0_NS + i * 10_000_000
        rec.frame("uav0", "rx", buf, t_ns)
        written.append((clock.t_s, t_ns, buf))
        if i % 20 == 0:
            rec.phase(t_ns, "mission", f"tick {i}")
    # The crash: the process dies without close(); what is on disk is all there is.
    shutil.copyfile(path, crashed)
    assert rec.flush_count >= 3  # at open, and at t = 1 s and t = 2 s

    flight = read_flight(crashed)
    assert not flight.complete
    assert flight.mission_text == MISSION
    assert flight.metadata["software_version"] == "0.1.0"
    got = flight.frames[("uav0", "rx")]
    assert got == [(t_ns, buf) for _c, t_ns, buf in written[:len(got)]]  # a prefix, exact
    crash_t_s = written[-1][0]
    lost = written[len(got):]
    assert all(c > crash_t_s - rec.flush_interval_s for c, _t, _b in lost)
    assert len(got) >= 200
    # Phase i is written right after frame i, so it is on disk if frame i + 1 is.
    phases = [int(p.detail.split()[1]) for p in flight.phases]
    assert phases == list(range(0, 20 * len(phases), 20))
    assert all(i < len(got) for i in phases)
    assert all(i in phases for i in range(0, len(got) - 1, 20))
    assert all(m.get_type() == "TIMESYNC" for m in decode_frames(got))

    rec.close()
    full = read_flight(path)
    assert full.complete and len(full.frames[("uav0", "rx")]) == 250


def test_a_quiet_recorder_is_still_flushed_within_the_interval(tmp_path: Path) -> None:
    path = tmp_path / "quiet.mcap"
    buf = _pack(_packer(1), mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    with FlightRecorder(path, MISSION, "0.1.0", flush_interval_s=0.05) as rec:
        rec.add_vehicle("uav0", 1, 1, "udp:127.0.0.1:14580")
        rec.frame("uav0", "rx", buf, T0_NS)  # then nothing more is written
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            if read_flight(path).frames.get(("uav0", "rx")) == [(T0_NS, buf)]:
                break
            time.sleep(0.01)
        else:
            pytest.fail("the background flush did not write the chunk")


# --- 5. Foxglove views -------------------------------------------------------------------


def _rotate(q_xyzw: tuple[float, float, float, float], v: np.ndarray) -> np.ndarray:
    x, y, z, w = q_xyzw
    u = np.array([x, y, z])
    return 2 * u.dot(v) * u + (w * w - u.dot(u)) * v + 2 * w * np.cross(u, v)


def _proto_messages(path: Path, topic: str) -> list[tuple[Any, Any]]:
    """(schema, message) of every message on ``topic``."""
    with open(path, "rb") as f:
        return [(sc, m) for sc, ch, m in make_reader(f).iter_messages(topics=[topic])]


def test_scene_updates_are_foxglove_scenes_in_the_ned_frame(tmp_path: Path) -> None:
    """Decoded with Foxglove's published schema package (protobuf)."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    path = tmp_path / "flight.mcap"
    cov = [[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.25]]
    with FlightRecorder(path, MISSION, "0.1.0") as rec:
        rec.scene(T0_NS, {"uav0": (1.0, 2.0, -3.0), "uav1": (NAN, 0.0, 0.0)},
                  [(3, "sphere", (10.0, 0.0, -2.0), 1.5, math.inf),
                   (4, "cylinder", (0.0, 10.0, -7.0), 2.0, math.inf),
                   (5, "cylinder", (0.0, 20.0, 0.0), 1.0, 6.0)],
                  no_fly=[(8, (30.0, 40.0), 5.0, 20.0)],
                  tracks=[(9, True, (7.0, 8.0, -2.0), cov, 0.5)],
                  paths={"uav0": [(1.0, 2.0, -3.0), (2.0, 2.0, -3.0), (3.0, 2.5, -3.0)]},
                  locations={"uav0": (47.4, 8.5, 500.0)})
        with pytest.raises(ValueError, match="kind"):
            rec.scene(T0_NS, {}, [(6, "cube", (0.0, 0.0, 0.0), 1.0, 1.0)])
    scenes = _proto_messages(path, "/scene")
    assert len(scenes) == 1
    schema, m = scenes[0]
    assert (schema.name, schema.encoding) == ("foxglove.SceneUpdate", "protobuf")
    scene = SceneUpdate.FromString(m.data)
    assert [(d.type, d.id, d.timestamp.seconds) for d in scene.deletions] == [
        (1, "", T0_NS // 10**9)]  # ALL: everything older goes
    ents = {e.id: e for e in scene.entities}
    assert set(ents) == {"vehicle/uav0", "obstacle/3", "obstacle/4", "obstacle/5",
                         "no_fly/8", "track/9", "path/uav0"}
    for e in ents.values():
        assert e.frame_id == "ned" and e.timestamp.seconds == T0_NS // 10**9
    v = ents["vehicle/uav0"]
    p = v.spheres[0].pose.position
    assert (p.x, p.y, p.z) == (1.0, 2.0, -3.0) and v.texts[0].text == "uav0"
    s3 = ents["obstacle/3"].spheres[0].size
    assert (s3.x, s3.y, s3.z) == (3.0, 3.0, 3.0) and not ents["obstacle/3"].cylinders
    cyl = ents["obstacle/5"].cylinders[0]  # stands on the ground, 6 m tall
    c = cyl.pose.position
    assert (c.x, c.y, c.z) == (0.0, 20.0, -3.0)
    assert (cyl.size.x, cyl.size.y, cyl.size.z) == (2.0, 2.0, 6.0)
    zone = ents["no_fly/8"].cylinders[0]
    assert (zone.pose.position.x, zone.pose.position.y, zone.size.z) == (30.0, 40.0, 20.0)
    radius, ellipsoid = ents["track/9"].spheres
    assert radius.size.x == 1.0
    # the 2-sigma ellipsoid of diag(4, 1, 0.25): axes 8, 4 and 2 m, in some order of
    # its principal axes, turned so that the 8 m one lies along north
    sizes = sorted((ellipsoid.size.x, ellipsoid.size.y, ellipsoid.size.z))
    assert sizes == pytest.approx([2.0, 4.0, 8.0])
    q = ellipsoid.pose.orientation
    axes = [_rotate((q.x, q.y, q.z, q.w), np.eye(3)[k]) for k in range(3)]
    long_axis = axes[int(np.argmax([ellipsoid.size.x, ellipsoid.size.y, ellipsoid.size.z]))]
    assert abs(long_axis[0]) == pytest.approx(1.0)
    line = ents["path/uav0"].lines[0]
    assert [(pt.x, pt.y) for pt in line.points] == [(1.0, 2.0), (2.0, 2.0), (3.0, 2.5)]


def test_location_fixes_are_foxglove_location_fixes(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

    path = tmp_path / "flight.mcap"
    with FlightRecorder(path, MISSION, "0.1.0") as rec:
        rec.scene(T0_NS, {"uav0": (1.0, 2.0, -3.0)},
                  locations={"uav0": (47.4, 8.5, 500.0), "uav1": (NAN, NAN, NAN)})
    got = _proto_messages(path, "/location/uav0")
    assert [sc.name for sc, _m in got] == ["foxglove.LocationFix"]
    fix = LocationFix.FromString(got[0][1].data)
    assert (fix.latitude, fix.longitude, fix.altitude) == (47.4, 8.5, 500.0)
    assert not _proto_messages(path, "/location/uav1")  # no fix yet: nothing


def test_tf_puts_ned_upright_in_the_world_at_start_and_once_a_second(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    path = tmp_path / "flight.mcap"
    with FlightRecorder(path, MISSION, "0.1.0") as rec:
        for i in range(36):  # 3.5 s of log time at 10 Hz
            rec.phase(T0_NS + i * 100_000_000, "mission")
    tfs = [(m.log_time, FrameTransforms.FromString(m.data))
           for _s, m in _proto_messages(path, "/tf")]
    assert [t for t, _ in tfs] == [T0_NS + k * 1_000_000_000 for k in range(4)]
    tf = tfs[0][1].transforms[0]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "ned")
    q = (tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w)
    assert q == pytest.approx(NED_IN_WORLD_XYZW)
    # North -> world y, east -> world x, down -> world -z: ENU, z up.
    np.testing.assert_allclose(_rotate(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(_rotate(q, np.array([0, 1.0, 0])), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(_rotate(q, np.array([0, 0, 1.0])), [0, 0, -1], atol=1e-12)


# --- planner channels, lifecycle, threads ------------------------------------------------


def test_planner_channels_round_trip_through_read_flight(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    vel = np.array([[1.0, 0.0, -0.5], [NAN, 2.0, 0.0]])
    with FlightRecorder(path, MISSION, "0.1.0") as rec:
        rec.setpoints(T0_NS, 12.5, ["uav0", "uav1"], vel, np.array([0.0, math.pi]))
        rec.phase(T0_NS + 1, "offboard", "all vehicles")
        rec.tick(T0_NS + 2, 0.0031, "dmpc")
        rec.json("/planner/solver", T0_NS + 3, {"status": "solved", "iterations": 12})
        with pytest.raises(ValueError, match=r"\(2, 3\)"):
            rec.setpoints(T0_NS, 12.5, ["uav0", "uav1"], vel[:1], np.zeros(2))
        with pytest.raises(ValueError, match="/mavlink/"):
            rec.json("/mavlink/uav0/rx", T0_NS, {})
    flight = read_flight(path)
    (sp,) = flight.setpoints
    assert (sp.t_ns, sp.vehicle_time_s, sp.names) == (T0_NS, 12.5, ("uav0", "uav1"))
    np.testing.assert_array_equal(sp.vel_ned_m_s, vel)  # NaN survives as null -> NaN
    np.testing.assert_array_equal(sp.yaw_rad, [0.0, math.pi])
    assert [(p.phase, p.detail) for p in flight.phases] == [("offboard", "all vehicles")]
    assert [(t.compute_s, t.planner) for t in flight.ticks] == [(0.0031, "dmpc")]
    assert flight.json_messages["/planner/solver"] == [
        (T0_NS + 3, {"status": "solved", "iterations": 12})]


def test_writes_before_open_or_to_unknown_vehicles_fail_clearly(tmp_path: Path) -> None:
    rec = FlightRecorder(tmp_path / "x.mcap", MISSION, "0.1.0")
    with pytest.raises(RuntimeError, match="not open"):
        rec.phase(T0_NS, "connect")
    with rec:
        with pytest.raises(ValueError, match="add_vehicle"):
            rec.frame("ghost", "rx", b"\xfd", T0_NS)
        rec.add_vehicle("uav0", 1, 1, "udp:127.0.0.1:14580")
        with pytest.raises(ValueError, match="direction"):
            rec.frame("uav0", "up", b"\xfd", T0_NS)
        with pytest.raises(ValueError, match="already"):
            rec.add_vehicle("uav0", 1, 1, "udp:127.0.0.1:14580")
    rec.close()  # a second close is harmless


def test_frames_from_several_threads_are_all_recorded_in_order_per_channel(
        tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    names = [f"uav{i}" for i in range(4)]
    per_thread = 300

    def worker(rec: FlightRecorder, name: str, sysid: int) -> None:
        mav = _packer(sysid)
        for k in range(per_thread):
            buf = _pack(mav, mavlink2.MAVLink_timesync_message(k, sysid))
            rec.frame(name, "rx", buf, T0_NS + k)

    with FlightRecorder(path, MISSION, "0.1.0", flush_interval_s=0.001,
                        chunk_size=4096) as rec:
        for i, name in enumerate(names):
            rec.add_vehicle(name, i + 1, 1, f"udp:127.0.0.1:{14580 + i}")
        threads = [threading.Thread(target=worker, args=(rec, n, i + 1))
                   for i, n in enumerate(names)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    flight = read_flight(path)
    for i, name in enumerate(names):
        msgs = decode_frames(flight.frames[(name, "rx")])
        assert [m.tc1 for m in msgs] == list(range(per_thread))
        assert {m.get_srcSystem() for m in msgs} == {i + 1}


def test_background_recorder_process_writes_the_same_log(tmp_path: Path) -> None:
    """The recorder process gets every call, in order, and finishes the file on close."""
    from offboard.recording.background import BackgroundRecorder
    from offboard.recording.reader import decode_frames, read_flight

    path = tmp_path / "bg.mcap"
    rec = BackgroundRecorder(path, mission_text="[mission]\nname = 'bg'\n",
                             software_version="9.9", mission_name="bg")
    rec.open()
    rec.add_vehicle("uav1", 1, 1, "udpin:127.0.0.1:14540")
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    sent = []
    for i in range(2000):  # several batches
        msg = mavlink2.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        frame = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        sent.append(frame)
        rec.frame("uav1", "rx", frame, 1_000_000 + i)
    rec.phase(5_000_000, "mission")
    rec.close()
    flight = read_flight(path)
    got = flight.frames[("uav1", "rx")]
    assert [d for _, d in got] == sent
    assert [t for t, _ in got] == [1_000_000 + i for i in range(2000)]
    assert [m.time_boot_ms for m in decode_frames(got)] == list(range(2000))
    assert [p.phase for p in flight.phases] == ["mission"]
    assert flight.mission_text.startswith("[mission]") and flight.complete


def test_background_recorder_keeps_every_frame_of_many_links_in_order_among_the_rest(
        tmp_path: Path) -> None:
    """Frames travel packed; those of two vehicles, both ways, interleaved with the
    tick's records, come out on their channels as they went in, bytes and times."""
    from offboard.recording.background import BackgroundRecorder
    from offboard.recording.reader import read_flight

    path = tmp_path / "many.mcap"
    rec = BackgroundRecorder(path, mission_text="", software_version="9.9")
    rec.open()
    rec.add_vehicle("uav1", 1, 1, "udpin:127.0.0.1:14540")
    rec.add_vehicle("uav2", 2, 1, "udpin:127.0.0.1:14541")
    mavs = {n: mavlink2.MAVLink(None, srcSystem=i + 1, srcComponent=1)
            for i, n in enumerate(("uav1", "uav2"))}
    sent: dict[tuple[str, str], list[tuple[int, bytes]]] = {}
    t = 1_000_000
    for i in range(3000):
        name, direction = ("uav1", "uav2")[i % 2], ("rx", "rx", "tx")[i % 3]
        msg = mavlink2.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        frame = bytes(msg.pack(mavs[name]))
        t += 1000
        sent.setdefault((name, direction), []).append((t, frame))
        rec.frame(name, direction, frame, t)
        if i % 40 == 39:  # a tick's records between runs of frames
            rec.setpoints(t, i / 40, ["uav1", "uav2"], np.zeros((2, 3)), np.zeros(2))
            rec.json("/planner/debug", t, {"i": i})
    rec.close()
    flight = read_flight(path)
    assert set(flight.frames) == set(sent)
    for key, frames in sent.items():
        assert flight.frames[key] == frames, key
    assert len(flight.setpoints) == 75 and flight.complete


def test_background_recorder_never_blocks_the_caller_on_a_stalled_recorder(
        tmp_path: Path) -> None:
    """With the recorder process stopped (SIGSTOP), the pipe fills; the fleet's calls
    still return (the batches wait in memory, in order) and nothing is lost after it
    resumes."""
    import os
    import signal

    from offboard.recording.background import BackgroundRecorder
    from offboard.recording.reader import read_flight

    path = tmp_path / "stall.mcap"
    rec = BackgroundRecorder(path, mission_text="", software_version="9.9")
    rec.open()
    rec.add_vehicle("uav1", 1, 1, "udpin:127.0.0.1:14540")
    assert rec._proc is not None and rec._proc.pid is not None
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    sent: list[bytes] = []
    os.kill(rec._proc.pid, signal.SIGSTOP)
    try:
        def fly() -> None:  # ~4 MB of frames: far more than a pipe buffer holds
            for i in range(40_000):
                msg = mavlink2.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
                frame = bytes(msg.pack(mav))
                mav.seq = (mav.seq + 1) % 256
                sent.append(frame)
                rec.frame("uav1", "rx", frame, 1_000_000 + i)
                if i % 100 == 99:  # a tick: the batch is handed over
                    rec.setpoints(1_000_000 + i, i / 100, ["uav1"], np.zeros((1, 3)),
                                  np.zeros(1))
        caller = threading.Thread(target=fly, daemon=True)
        caller.start()
        caller.join(timeout=30)
        assert not caller.is_alive(), "a stalled recorder blocked the caller"
        assert rec.backlog > 0  # the pipe is full; the rest waits in memory
    finally:
        os.kill(rec._proc.pid, signal.SIGCONT)
    rec.close()
    flight = read_flight(path)
    assert [d for _, d in flight.frames[("uav1", "rx")]] == sent
    assert len(flight.setpoints) == 400 and flight.complete


def test_background_recorder_reports_a_batch_that_cannot_be_handed_over(
        tmp_path: Path) -> None:
    """A batch that fails to go through the pipe (here: it will not pickle) is reported
    to the caller with its cause on the next hand-over, once (then recording is off, so
    a safe stop is not tripped by it), and close() says it again and still finishes the
    file with what arrived before, promptly."""
    from offboard.recording.background import BackgroundRecorder
    from offboard.recording.reader import read_flight

    path = tmp_path / "bad.mcap"
    rec = BackgroundRecorder(path, mission_text="", software_version="9.9")
    rec.open()
    rec.phase(1_000, "connect")  # handed over at once
    rec.json("/planner/debug", 2_000, threading.Lock())  # cannot be pickled
    rec.phase(3_000, "arm")  # hands over the bad batch
    with pytest.raises(RuntimeError, match="flight recorder failed: .*pickle"):
        for _ in range(1000):  # the sender thread fails shortly after (10 s at most)
            time.sleep(0.01)
            rec.phase(4_000, "takeoff")
    for _ in range(10):  # said once: after that recording is off and calls return
        rec.phase(5_000, "abort")
        rec.frame("uav1", "rx", b"\xfd", 6_000)
    with pytest.raises(RuntimeError, match="flight recorder failed"):
        rec.close()
    flight = read_flight(path)
    assert [p.phase for p in flight.phases][:1] == ["connect"]


def test_a_log_on_log_time_starts_on_the_callers_clock_and_repeats_byte_for_byte(
        tmp_path: Path) -> None:
    """A lockstep log: ``started_utc`` is the flight clock's start, and the crash-safety
    flushes follow log time, not the machine's clock (no background thread), so two
    recordings of one stream are the same file however long the writes took."""
    mav = _packer(1)
    frames = [_pack(mav, mavlink2.MAVLink_timesync_message(i, i)) for i in range(300)]

    def record(path: Path, stall_s: float) -> FlightRecorder:
        rec = FlightRecorder(path, MISSION, "0.1.0", flush_interval_s=0.05, started_ns=0,
                             flush_on_log_time=True)
        rec.open()
        assert [t.name for t in threading.enumerate()
                if t.name == "FlightRecorder-flush"] == []
        rec.add_vehicle("uav0", 1, 1, "udp:127.0.0.1:14580")
        for i, buf in enumerate(frames):  # 3 s of log time at 100 frames/s
            rec.frame("uav0", "rx", buf, i * 10_000_000)
            if i in (50, 51):
                time.sleep(stall_s)  # the machine's clock moves on; the log's does not
        rec.close()
        return rec

    a = record(tmp_path / "a.mcap", 0.0)
    record(tmp_path / "b.mcap", 0.12)
    assert 40 < a.flush_count <= 60  # at open, then about every 50 ms of log time
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()
    flight = read_flight(tmp_path / "a.mcap")
    assert flight.metadata["started_utc"] == "1970-01-01T00:00:00.000000+00:00"
    with open(tmp_path / "a.mcap", "rb") as f:
        attachment, = make_reader(f).iter_attachments()
    assert attachment.log_time == attachment.create_time == 0
