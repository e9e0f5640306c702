"""``offboard replay LOG``: the summary of a recorded lockstep flight against figures
computed here with the mcap library's own reader and plain pymavlink, and the same for
logs cut at random bytes and with a corrupt chunk: reported, and read around the damage."""

from __future__ import annotations

import io
import json
import random
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from offboard.recording.reader import read_log

REPO = Path(__file__).resolve().parents[2]

MISSION = """
[mission]
name = "replay_pair"
origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }
takeoff_alt_m = 2.0
time_limit_s = 30.0

[[vehicles]]
name = "uav1"
spawn_ned_m = [0.0, 0.0, 0.0]
[[vehicles]]
name = "uav2"
spawn_ned_m = [0.0, 4.0, 0.0]

[formation]
shape = "line"
size_m = 4.0

[goal]
point_ned_m = [8.0, 2.0, -2.0]
radius_m = 1.0
hold_s = 0.5

[planner]
kind = "nsb"
rate_hz = 25

[safety]
v_max_m_s = 3.0
d_safe_obstacle_m = 2.0
d_safe_vehicle_m = 2.0
min_separation_m = 1.0
"""


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("replay")
    (d / "m.toml").write_text(MISSION)
    log = d / "flight.mcap"
    flight = fly_lockstep(load_mission(d / "m.toml"), log)
    assert flight.result.success, flight.result.reason
    return log


def _reference(data: bytes) -> list[tuple[str, int, bytes]]:
    """(topic, log_time, data) of every message, in file order, by the mcap library."""
    channels: dict[int, str] = {}
    out = []
    for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message):
            out.append((channels[rec.channel_id], rec.log_time, bytes(rec.data)))
    return out


def _counts(ref: list[tuple[str, int, bytes]]) -> dict[tuple[str, str], Counter[str]]:
    """Per (vehicle, direction), the message types plain pymavlink reads in the frames."""
    out: dict[tuple[str, str], Counter[str]] = {}
    for topic, _t, data in ref:
        parts = topic.split("/")
        if len(parts) == 4 and parts[1] == "mavlink" and parts[3] in ("rx", "tx"):
            msgs = mavlink.MAVLink(None).parse_buffer(bytearray(data)) or []
            out.setdefault((parts[2], parts[3]), Counter()).update(m.get_type() for m in msgs)
    return out


def _check_against(summary_json: dict, ref: list[tuple[str, int, bytes]]) -> None:
    counts = _counts(ref)
    assert {v["name"] for v in summary_json["vehicles"]} == {"uav1", "uav2"}
    for v in summary_json["vehicles"]:
        rx = counts.get((v["name"], "rx"), Counter())
        tx = counts.get((v["name"], "tx"), Counter())
        assert v["rx_frames"] == sum(rx.values()) and v["tx_frames"] == sum(tx.values())
        assert v["rx_types"] == dict(rx) and v["tx_types"] == dict(tx)
        assert v["bad_frames"] == 0
        times = [t for topic, t, _ in ref if topic == f"/mavlink/{v['name']}/rx"]
        if len(times) > 1:
            assert v["rx_rate_hz"] == pytest.approx((len(times) - 1) / ((times[-1] - times[0]) / 1e9))
    phases = [json.loads(d)["phase"] for topic, _t, d in ref if topic == "/planner/phase"]
    assert [p["phase"] for p in summary_json["phases"]] == phases


def _replay_json(log: Path) -> tuple[int, dict, str]:
    r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(log), "--json"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    return r.returncode, json.loads(r.stdout), r.stderr


def test_the_summary_counts_what_the_frames_hold(flight_log: Path) -> None:
    rc, s, err = _replay_json(flight_log)
    assert rc == 0, err
    assert s["complete"] and s["damage"] == [] and s["mission_name"] == "replay_pair"
    assert s["planner"] == "nsb" and s["fallbacks"] == 0
    ref = _reference(flight_log.read_bytes())
    assert s["messages"] == len(ref)
    _check_against(s, ref)
    names = [p["phase"] for p in s["phases"]]
    assert names[0] == "connect" and "mission" in names and names[-1] == "done"
    # a lockstep flight: telemetry at the simulator's rates, no silence
    for v in s["vehicles"]:
        assert v["gaps"] == 0 and v["longest_gap_s"] < 0.1


def test_a_log_cut_at_a_random_byte_is_reported_and_read_up_to_the_cut(
        flight_log: Path, tmp_path: Path) -> None:
    data = flight_log.read_bytes()
    ref = _reference(data)
    rng = random.Random(12)
    for cut in sorted(rng.randrange(len(data) // 10, len(data)) for _ in range(3)):
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        rc, s, err = _replay_json(path)
        assert rc == 1 and f"cut at byte {cut}" in err, err
        assert not s["complete"] and any(f"cut at byte {cut}" in d for d in s["damage"])
        got = [(e.topic, e.log_time, e.data) for e in read_log(path).entries]
        # what was read is what the file held up to the cut, in order
        assert 0 < len(got) <= len(ref) and got == ref[:len(got)]
        _check_against(s, ref[:len(got)])


def test_a_corrupt_chunk_costs_its_own_messages_and_no_others(
        flight_log: Path, tmp_path: Path) -> None:
    data = bytearray(flight_log.read_bytes())
    ref = _reference(bytes(data))
    chunks, off = [], 8  # the chunk records, by the MCAP framing (opcode u8, length u64)
    while off + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, off)
        if opcode == 0x06:
            chunks.append((off, off + 9 + length))
        off += 9 + length
    assert len(chunks) >= 2
    # the first: it defines the channels (repeated in the summary section) and messages
    # follow it
    start, end = chunks[0]
    data[(start + end) // 2] ^= 0xFF  # in the middle of its compressed data
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    rc, s, err = _replay_json(path)
    assert rc == 1 and "corrupt chunk record" in err, err
    got = [(e.topic, e.log_time, e.data) for e in read_log(path).entries]
    # one run of messages is missing (the chunk's), everything before and after is kept
    a = next((i for i, (x, y) in enumerate(zip(got, ref)) if x != y), len(got))
    lost = len(ref) - len(got)
    # exactly the damaged chunk's messages, as the mcap library reads the intact chunk
    in_chunk = 0
    try:
        for r in StreamReader(io.BytesIO(flight_log.read_bytes()[start:end]),
                              skip_magic=True).records:
            in_chunk += isinstance(r, Message)
    except EndOfFile:  # the end of the one record
        pass
    assert lost == in_chunk > 0
    assert got == ref[:a] + ref[a + lost:] and a + lost < len(ref)


def test_a_file_that_is_not_a_log_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "not.mcap"
    path.write_bytes(b"hello")
    r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(path)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
