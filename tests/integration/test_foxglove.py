"""The Foxglove views: the recorded channels decode into Foxglove's well-known types with
Foxglove's published schema package (foxglove-schemas-protobuf), and the live server
(``offboard replay --live``, ``offboard fly --live``) gives a WebSocket client a scene."""

from __future__ import annotations

import json
import math
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from websockets.sync.client import connect

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from offboard.recording.reader import read_log
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
SEED004 = REPO / "config" / "suites" / "seed004" / "b_head_on.toml"
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"


@pytest.fixture(scope="module")
def tracked_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """seed 004's head-on mission, with a no-fly zone added: tracks and a zone in view."""
    d = tmp_path_factory.mktemp("foxglove")
    text = SEED004.read_text() + (
        "\n[[world.no_fly_zones]]\ncenter_ne_m = [60.0, 30.0]\nradius_m = 5.0\n")
    (d / "m.toml").write_text(text)
    log = d / "f.mcap"
    flight = fly_lockstep(load_mission(d / "m.toml"), log)
    assert flight.result.success, flight.result.reason
    return log


@pytest.mark.slow
def test_the_views_decode_into_foxglove_types_with_its_schema_package(
        tracked_log: Path) -> None:
    log = read_log(tracked_log)
    by_topic = {ch.topic: ch for ch in log.channels.values()}
    for topic, name in (("/scene", "foxglove.SceneUpdate"), ("/tf", "foxglove.FrameTransforms"),
                        ("/location/uav1", "foxglove.LocationFix")):
        ch = by_topic[topic]
        sc = log.schemas[ch.schema_id]
        assert (ch.message_encoding, sc.name, sc.encoding) == ("protobuf", name, "protobuf")
    scenes = [SceneUpdate.FromString(e.data) for e in log.entries if e.topic == "/scene"]
    assert len(scenes) > 100
    ids = set().union(*({en.id for en in s.entities} for s in scenes))
    assert "vehicle/uav1" in ids and "no_fly/1" in ids
    assert any(i.startswith("track/") for i in ids)  # the head-on obstacle, tracked
    for s in scenes:
        assert [d.type for d in s.deletions] == [1]  # ALL: each update replaces the scene
        for en in s.entities:
            assert en.frame_id == "ned"
            if en.id.startswith("track/"):
                # the track's radius and its 2-sigma covariance ellipsoid
                assert len(en.spheres) == 2 and all(x.size.x > 0 for x in en.spheres)
    tf = FrameTransforms.FromString(next(e.data for e in log.entries if e.topic == "/tf"))
    t = tf.transforms[0]
    assert (t.parent_frame_id, t.child_frame_id) == ("world", "ned")
    assert (t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w) == pytest.approx(
        (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))
    fixes = [LocationFix.FromString(e.data) for e in log.entries
             if e.topic == "/location/uav1"]
    # the mission's origin is 47.397742, 8.545594; the vehicle flies 120 m north
    assert all(abs(f.latitude - 47.397742) < 0.002 and abs(f.longitude - 8.545594) < 0.001
               for f in fixes)
    assert max(f.latitude for f in fixes) > 47.397742 + 100 / 111_000


def _subscribe_and_get_scene(port: int, deadline_s: float) -> SceneUpdate:
    """Connect as a Foxglove client, subscribe to /scene, return the first message."""
    end = time.monotonic() + deadline_s
    while True:
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                         open_timeout=5)
            break
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.05)
    with ws:
        channels: dict[str, int] = {}
        subscribed = False
        while time.monotonic() < end:
            msg = ws.recv(timeout=max(0.1, end - time.monotonic()))
            if isinstance(msg, str):
                d = json.loads(msg)
                if d.get("op") == "advertise":
                    for ch in d["channels"]:
                        channels[ch["topic"]] = ch["id"]
                        if ch["topic"] == "/scene":
                            assert ch["schemaName"] == "foxglove.SceneUpdate"
                            assert ch["encoding"] == "protobuf"
                if "/scene" in channels and not subscribed:
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": 1, "channelId": channels["/scene"]}]}))
                    subscribed = True
            elif msg[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sub, _t = struct.unpack_from("<IQ", msg, 1)
                assert sub == 1
                return SceneUpdate.FromString(bytes(msg[13:]))
    raise AssertionError(f"no scene within {deadline_s} s (channels: {channels})")


@pytest.mark.slow
def test_replay_live_serves_a_recorded_flight_to_a_websocket_client(tracked_log: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "offboard", "replay", str(tracked_log),
                             "--live", "--port", "0", "--wait", "1.0", "--rate", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        m = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
        assert m is not None, line + (proc.stderr.read() if proc.stderr else "")
        scene = _subscribe_and_get_scene(int(m.group(1)), 30.0)
        assert "vehicle/uav1" in {e.id for e in scene.entities}
    finally:
        try:
            out, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, out + err


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_fly_live_serves_the_flight_while_it_flies(tmp_path: Path) -> None:
    """``offboard fly --live`` against the bundled simulator: a client that connects while
    the fleet flies gets a scene with the vehicles in it. (Over UDP at twice real time:
    in lockstep the demo is flown in about a second, which a loaded machine can spend
    before the client has subscribed.)"""
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    mission = tmp_path / "demo.toml"
    mission.write_text(DEMO.read_text().replace(
        "[mission]\n", f"[mission]\nclient_base_port = {next_ports().client_base}\n", 1))
    proc = subprocess.Popen([sys.executable, "-m", "offboard", "fly", str(mission),
                             "--sitl", "--speed", "2", "--no-live", "--live",
                             "--live-port", str(port), "--log", str(tmp_path / "f.mcap")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        scene = _subscribe_and_get_scene(port, 60.0)
        assert "vehicle/uav1" in {e.id for e in scene.entities}
    finally:
        try:
            out, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, out + err


@pytest.mark.slow
def test_the_shipped_layout_is_the_generators_and_names_recorded_topics(
        tracked_log: Path) -> None:
    sys.path.insert(0, str(REPO / "tools"))
    try:
        import foxglove_layout
    finally:
        sys.path.pop(0)
    shipped = (REPO / "tools" / "foxglove_layout.json").read_text()
    assert shipped == foxglove_layout.layout(3).to_json() + "\n"
    topics = {ch.topic for ch in read_log(tracked_log).channels.values()}
    for t in ("/location/uav1", "/planner/setpoints", "/planner/tick", "/planner/phase"):
        assert t in shipped and t in topics, t
