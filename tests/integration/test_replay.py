"""``offboard replay LOG``: the summary of a recorded lockstep flight against figures
computed here with the mcap library's own reader and plain pymavlink, and the same for
logs cut at random bytes and with a corrupt chunk: reported, and read around the damage.
``--check`` on lockstep flights (NSB; seed 004's geometric method with its tracks; the
DMPC and UDP flights are checked where they fly, in test_dmpc_live.py and
test_fly_seed002.py), its divergence on a changed parameter, and ``--planner``."""

from __future__ import annotations

import io
import json
import math
import random
import re
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import load_mission
from offboard.recording.reader import read_log
from tests.ports import next_ports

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
    flight = fly_lockstep(load_mission(d / "m.toml"), log, truth_path=d / "truth.mcap")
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_a_file_that_is_not_a_log_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "not.mcap"
    path.write_bytes(b"hello")
    r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(path)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def _replay(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "offboard", "replay", *args],
                          capture_output=True, text=True, timeout=300, cwd=REPO)


@pytest.mark.slow
def test_check_passes_on_a_lockstep_nsb_flight(flight_log: Path) -> None:
    r = _replay(str(flight_log), "--check")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical to the recording" in r.stdout


@pytest.mark.slow
def test_check_names_the_first_divergence_when_a_parameter_changes(flight_log: Path) -> None:
    r = _replay(str(flight_log), "--check", "--set", "lambda_f=3.0")
    assert r.returncode == 1, r.stdout + r.stderr
    m = re.search(r"first divergence at t = ([\d.]+) s \(tick (\d+), (uav\d)\): "
                  r"(vel_ned_m_s\[\d\]|yaw_rad) was (\S+), the replay gives (\S+)", r.stdout)
    assert m is not None, r.stdout
    # the recorded value is the one in the log at that tick, read here with mcap alone
    t_s, vehicle, field = float(m.group(1)), m.group(3), m.group(4)
    sent = [json.loads(d) for topic, _t, d in _reference(flight_log.read_bytes())
            if topic == "/planner/setpoints"]
    tick = next(s for s in sent if abs(s["vehicle_time_s"] - t_s) < 5e-4)
    v = next(v for v in tick["vehicles"] if v["name"] == vehicle)
    c = int(field[-2]) if field.startswith("vel") else None
    recorded = v["vel_ned_m_s"][c] if c is not None else v["yaw_rad"]
    assert float(m.group(5)) == pytest.approx(recorded, rel=1e-12, abs=1e-15)
    assert float(m.group(6)) != pytest.approx(recorded, rel=1e-9, abs=1e-12)
    # the mission phase began before, and the formation gain acts from the first tick
    assert t_s > 0.0


@pytest.mark.slow
def test_a_bad_set_is_bad_input(flight_log: Path) -> None:
    r = _replay(str(flight_log), "--check", "--set", "no_such_gain=1")
    assert r.returncode == 2 and "no_such_gain: unknown parameter" in r.stderr
    r = _replay(str(flight_log), "--check", "--json")
    assert r.returncode == 2 and "--json: goes with the summary only" in r.stderr


@pytest.mark.slow
def test_check_passes_on_a_seed004_flight_with_tracks(tmp_path: Path) -> None:
    """seed 004's head-on mission with the geometric method: the obstacle is known only
    by its Kalman track, so the replay runs the tracker as the flight did."""
    text = (REPO / "config" / "suites" / "seed004" / "b_head_on.toml").read_text()
    assert 'kind = "nsb"' in text
    (tmp_path / "m.toml").write_text(text.replace('kind = "nsb"', 'kind = "geometric"'))
    mission = load_mission(tmp_path / "m.toml")
    assert mission.planner.kind == "geometric" and mission.tracking is not None
    log = tmp_path / "f.mcap"
    flight = fly_lockstep(mission, log)
    assert flight.result.success, flight.result.reason
    assert any(e.topic == "/tracks" for e in read_log(log).entries)
    r = _replay(str(log), "--check")
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.slow
def test_another_planner_runs_open_loop_beside_the_recorded_one(
        flight_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "dmpc.mcap"
    r = _replay(str(flight_log), "--planner", "dmpc", "--set", "horizon_s=6.0", "-o", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    ref = _reference(out.read_bytes())
    mine = [json.loads(d) for topic, _t, d in ref if topic == "/planner/setpoints"]
    theirs = [json.loads(d) for topic, _t, d in ref if topic == "/recorded/planner/setpoints"]
    recorded = [json.loads(d) for topic, _t, d in _reference(flight_log.read_bytes())
                if topic == "/planner/setpoints"]
    assert theirs == recorded and len(mine) == len(recorded)
    assert [s["vehicle_time_s"] for s in mine] == [s["vehicle_time_s"] for s in recorded]
    moving = [s for s in mine if any(any(abs(x) > 0.1 for x in v["vel_ned_m_s"])
                                     for v in s["vehicles"])]
    assert moving and mine != recorded  # dmpc flew it, and not as NSB did
    text = read_log(out).mission_text
    assert text is not None and 'kind = "dmpc"' in text and "horizon_s = 6.0" in text


@pytest.mark.slow
def test_to_restreams_the_vehicle_frames_in_order_at_the_rate(flight_log: Path) -> None:
    """A pymavlink listener on loopback gets every frame the vehicles sent, in the
    recorded order, over the recorded span divided by --rate (timed by the kernel as
    each datagram arrives, not when this test gets to read it)."""
    import socket
    import time

    rx = [(t, d) for topic, t, d in _reference(flight_log.read_bytes())
          if topic.startswith("/mavlink/") and topic.endswith("/rx")]
    want = []
    for _t, d in rx:
        msgs = mavlink.MAVLink(None).parse_buffer(bytearray(d)) or []
        want += [(m.get_srcSystem(), m.get_msgId(), m.get_seq()) for m in msgs]
    span = (rx[-1][0] - rx[0][0]) / 1e9
    rate = 4.0
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    # the kernel's receive time of each datagram (SCM_TIMESTAMPNS; Linux's number, which
    # Python does not name); elsewhere, the time this test reads it
    so_timestampns = getattr(socket, "SO_TIMESTAMPNS", 35)
    kernel_times = sys.platform == "linux" and struct.calcsize("q") == 8
    if kernel_times:
        sock.setsockopt(socket.SOL_SOCKET, so_timestampns, 1)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    port = sock.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "offboard", "replay", str(flight_log),
                             "--to", f"udpout:127.0.0.1:{port}", "--rate", str(rate)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    got, times = [], []
    parser = mavlink.MAVLink(None)
    deadline = time.monotonic() + 60.0
    try:
        while time.monotonic() < deadline and (proc.poll() is None or len(got) < len(want)):
            try:
                data, anc, _flags, _addr = sock.recvmsg(65536, socket.CMSG_SPACE(16))
            except TimeoutError:
                if proc.poll() is not None:
                    break
                continue
            stamps = [struct.unpack("qq", d[:16]) for level, kind, d in anc
                      if level == socket.SOL_SOCKET and kind == so_timestampns]
            assert stamps or not kernel_times, anc
            times.append(stamps[0][0] + stamps[0][1] * 1e-9 if stamps else time.monotonic())
            for m in parser.parse_buffer(bytearray(data)) or []:
                got.append((m.get_srcSystem(), m.get_msgId(), m.get_seq()))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert proc.returncode == 0, out + err
    assert got == want
    assert times[-1] - times[0] == pytest.approx(span / rate, rel=0.1, abs=0.2)


# -------------------------------------------------------------------- offboard report
_A, _F = 6378137.0, 1.0 / 298.257223563  # WGS-84


def _ned(lat0: float, lon0: float, alt0: float, lat: float, lon: float, alt: float
         ) -> tuple[float, float, float]:
    """The tangent-plane NED of a fix (WGS-84 radii of curvature at the origin)."""
    e2 = _F * (2.0 - _F)
    s = math.sin(math.radians(lat0))
    w = 1.0 - e2 * s * s
    r_n, r_e = _A * (1.0 - e2) / w ** 1.5, _A / math.sqrt(w)
    return (math.radians(lat - lat0) * r_n,
            math.radians(lon - lon0) * r_e * math.cos(math.radians(lat0)), alt0 - alt)


def _png(path: Path) -> tuple[int, int]:
    """(width, height) of a valid PNG with something drawn in it."""
    import matplotlib.image

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", path
    w, h = struct.unpack(">II", data[16:24])
    img = matplotlib.image.imread(path)
    assert img.shape[:2] == (h, w) and float(img[..., :3].std()) > 0.01, path
    return w, h


@pytest.mark.slow
def test_report_writes_every_figure_and_a_summary_the_frames_agree_with(
        flight_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    truth = flight_log.parent / "truth.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "report", str(flight_log),
                        "--truth", str(truth), "-o", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    want = {"trajectory_3d", "top_view", "separation", "formation_error", "velocity",
            "attitude_thrust", "tick_latency"}
    assert {f.removesuffix(".png") for f in s["figures"]} == want
    index = (out / "index.html").read_text()
    for f in s["figures"]:
        w, h = _png(out / f)
        assert w >= 300 and h >= 200 and f'src="{f}"' in index

    # the same figures from the raw frames, decoded with plain pymavlink
    ref = _reference(flight_log.read_bytes())
    o = (47.397742, 8.545594, 488.0)
    latest: dict[int, tuple[float, float, float]] = {}
    in_mission, phases = False, []
    at_ticks = []
    rx = Counter()
    for topic, _t, d in ref:
        if topic.startswith("/mavlink/") and topic.endswith("/rx"):
            rx[topic.split("/")[2]] += 1
            for m in mavlink.MAVLink(None).parse_buffer(bytearray(d)) or []:
                if m.get_type() == "GLOBAL_POSITION_INT":
                    latest[m.get_srcSystem()] = _ned(*o, m.lat * 1e-7, m.lon * 1e-7,
                                                     m.alt * 1e-3)
        elif topic == "/planner/phase":
            ph = json.loads(d)["phase"]
            phases.append(ph)
            in_mission = ph == "mission" or (in_mission and ph not in ("hold", "abort"))
        elif topic == "/planner/setpoints" and in_mission and len(latest) == 2:
            at_ticks.append((latest[1], latest[2]))
    p = np.array(at_ticks)
    sep = np.linalg.norm(p[:, 0] - p[:, 1], axis=1)
    assert s["min_separation_m"]["value"] == pytest.approx(sep.min(), abs=1e-6)
    assert s["min_separation_m"]["pair"] == ["uav1", "uav2"]
    # a line of two, 4 m apart along east: each vehicle's slot about the centroid
    want_rel = np.array([[0.0, -2.0, 0.0], [0.0, 2.0, 0.0]])
    rel = p - p.mean(axis=1, keepdims=True)
    fe = np.linalg.norm(rel - want_rel[None], axis=2).max(axis=1)
    assert s["formation_error_m"]["max"] == pytest.approx(fe.max(), abs=1e-6)
    assert s["formation_error_m"]["final"] == pytest.approx(fe[-1], abs=1e-6)
    assert s["mission"]["result"] == "completed" and s["mission"]["phases"] == phases
    assert {k: v["rx_frames"] for k, v in s["link"].items()} == dict(rx)
    # and the truth's own: no collision, its least separation
    tr = [json.loads(d) for topic, _t, d in _reference(truth.read_bytes())
          if topic == "/truth/vehicles"]
    tp = np.array([[v["pos_ned_m"] for v in d["vehicles"]] for d in tr])
    assert s["truth"]["collisions"] == []
    assert s["truth"]["min_separation_m"]["value"] == pytest.approx(
        np.linalg.norm(tp[:, 0] - tp[:, 1], axis=1).min(), abs=1e-9)


@pytest.mark.slow
def test_report_overlays_a_planner_replay_on_the_recorded_one(
        flight_log: Path, tmp_path: Path) -> None:
    """``replay --planner dmpc`` on the NSB flight, then ``report`` on its output: the
    overlay and the DMPC's solver figure are there (and the output checks itself)."""
    replayed = tmp_path / "dmpc.mcap"
    r = _replay(str(flight_log), "--planner", "dmpc", "-o", str(replayed))
    assert r.returncode == 0, r.stdout + r.stderr
    r = _replay(str(replayed), "--check")
    assert r.returncode == 0, r.stdout + r.stderr
    out = tmp_path / "report"
    r = subprocess.run([sys.executable, "-m", "offboard", "report", str(replayed), "-o",
                        str(out)], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert "setpoint_compare.png" in s["figures"] and "dmpc.png" in s["figures"]
    for f in s["figures"]:
        _png(out / f)


@pytest.mark.slow
def test_every_mode_reads_a_cut_log_up_to_the_cut(flight_log: Path, tmp_path: Path) -> None:
    """A log cut at a random byte of its second half: each mode names the cut (stderr,
    exit 1) and does its work on what was written before it."""
    data = flight_log.read_bytes()
    cut = random.Random(7).randrange(len(data) // 2, len(data) - 64)
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[:cut])
    said = f"cut at byte {cut}"
    kept = read_log(path)
    assert kept.entries and any(e.topic == "/planner/setpoints" for e in kept.entries)

    r = _replay(str(path), "--check")
    assert r.returncode == 1 and said in r.stderr, r.stdout + r.stderr
    assert "identical to the recording up to its damage" in r.stdout

    out = tmp_path / "cut.dmpc.mcap"
    r = _replay(str(path), "--planner", "dmpc", "-o", str(out))
    assert r.returncode == 1 and said in r.stderr, r.stdout + r.stderr
    replayed = read_log(out)
    assert replayed.complete and not replayed.damage
    assert (sum(e.topic == "/planner/setpoints" for e in replayed.entries)
            == sum(e.topic == "/planner/setpoints" for e in kept.entries))

    r = subprocess.run([sys.executable, "-m", "offboard", "report", str(path), "-o",
                        str(tmp_path / "report")], capture_output=True, text=True,
                       timeout=300, cwd=REPO)
    assert r.returncode == 1 and said in r.stderr, r.stdout + r.stderr
    s = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert any(said in d for d in s["damage"]) and s["mission"]["result"] == "incomplete"
    for f in s["figures"]:
        _png(tmp_path / "report" / f)

    r = _replay(str(path), "--live", "--port", "0", "--rate", "50")
    assert r.returncode == 1 and said in r.stderr, r.stdout + r.stderr

    import socket
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    try:
        r = _replay(str(path), "--to", f"udpout:127.0.0.1:{sink.getsockname()[1]}",
                    "--rate", "50")
    finally:
        sink.close()
    assert r.returncode == 1 and said in r.stderr, r.stdout + r.stderr
    sent = int(re.search(r"(\d+) frames", r.stdout).group(1))  # type: ignore[union-attr]
    assert sent == sum(e.topic.endswith("/rx") for e in kept.entries)


@pytest.mark.realtime  # over UDP at --speed 4 or more: 50 ms of wall time is 0.5 s
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_check_passes_on_a_udp_flight_of_a_seed004_planner_with_tracks(tmp_path: Path) -> None:
    """seed 004's head-on mission with the geometric method, over UDP against the
    bundled simulator at --speed 5: the tracker's inputs come off the network, with its
    timing, and the replay still gives every setpoint."""
    text = (REPO / "config" / "suites" / "seed004" / "b_head_on.toml").read_text()
    text = text.replace('kind = "nsb"', 'kind = "geometric"').replace(
        "[mission]\n", f"[mission]\nclient_base_port = {next_ports().client_base}\n", 1)
    (tmp_path / "m.toml").write_text(text)
    log = tmp_path / "f.mcap"
    r = subprocess.run([sys.executable, "-m", "offboard", "fly", str(tmp_path / "m.toml"),
                        "--sitl", "--speed", "5", "--log", str(log), "--no-live"],
                       capture_output=True, text=True, timeout=240, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert sum(e.topic == "/tracks" for e in read_log(log).entries) > 100
    r = _replay(str(log), "--check")
    assert r.returncode == 0, r.stdout + r.stderr
